"""The plant's configuration: one typed tree, loadable from TOML, validated on load.

    [vehicle]          the truth (Table I + docs/conventions.md), ams_common.vehicle.VehicleParams
    [vehicle.rotors]
    [nominal]          the controller's copy: mass_error δ (nominal = truth × (1 + δ))
    [sim]              step, seed
    [disturbance]      the scored force/torque disturbance (docs/conventions.md)
    [wind], [aero]     the physical Dryden wind field and the drag it acts through
    [contact]          ground contact at the landing gear
    [sensors.*]        the sensor profile (lab or outdoor values)

The truth and the nominal model are different objects: `PlantConfig.vehicle` is what the
physics integrates, `PlantConfig.nominal_vehicle()` is what a controller is handed.
A complete file is required by default (every key present; `config/default.toml` is one);
`load_config(path, partial=True)` fills absent keys with defaults. Unknown keys, wrong
types and non-physical values raise ``ValueError`` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from ams_common.typed_config import from_mapping, load_toml, require, require_positive, to_mapping
from ams_common.vehicle import VehicleParams
from sim_plant.contact import ContactConfig
from sim_plant.integrator import AeroConfig
from sim_plant.sensors import PROFILES, SensorProfile
from sim_plant.wind import DisturbanceConfig, DrydenConfig

__all__ = ["NominalConfig", "PlantConfig", "SimConfig", "dump_config", "load_config"]


@dataclass(frozen=True)
class SimConfig:
    dt: float = 0.001  # s, physics step (RK4)
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self.dt, "dt")
        require(
            self.dt <= 0.01, "dt", f"{self.dt} s is too coarse for the motor and contact dynamics"
        )
        require(
            round(self.dt * 1e6) == self.dt * 1e6, "dt", "must be a whole number of microseconds"
        )
        require(self.seed >= 0, "seed", "must be non-negative")

    @property
    def dt_us(self) -> int:
        return round(self.dt * 1e6)


@dataclass(frozen=True)
class NominalConfig:
    mass_error: float = 0.0  # δ: nominal masses = true masses × (1 + δ)

    def __post_init__(self) -> None:
        require(
            -1.0 < self.mass_error < 10.0,
            "mass_error",
            f"must be in (-1, 10), got {self.mass_error}",
        )


@dataclass(frozen=True)
class PlantConfig:
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    wind: DrydenConfig = field(default_factory=DrydenConfig)
    aero: AeroConfig = field(default_factory=AeroConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    sensors: SensorProfile = field(default_factory=lambda: PROFILES["lab"])

    def nominal_vehicle(self) -> VehicleParams:
        """The controller's model of the vehicle — a copy, never the truth itself."""
        return self.vehicle.with_mass_error(self.nominal.mass_error)

    @classmethod
    def from_mapping(cls, data: dict, *, partial: bool = False) -> PlantConfig:
        return from_mapping(cls, data, partial=partial)

    def to_mapping(self) -> dict:
        return to_mapping(self)


def load_config(path: str | Path, *, partial: bool = False) -> PlantConfig:
    return load_toml(PlantConfig, path, partial=partial)


def dump_config(config: PlantConfig) -> str:
    """TOML text of a complete configuration (what `config/default.toml` holds)."""
    return tomli_w.dumps(_drop_none(config.to_mapping()))


def _drop_none(tree: dict) -> dict:
    # TOML has no null: an absent optional table (e.g. no GPS in the lab profile) is omitted
    # and reads back as None.
    return {
        k: _drop_none(v) if isinstance(v, dict) else v for k, v in tree.items() if v is not None
    }
