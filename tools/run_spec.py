"""What a scored run is (:class:`RunSpec`) and what it reports (:func:`run_metrics`), shared
by the in-process runner and the three-process one so that their metrics.json agree key
for key."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ams_common.typed_config import with_overrides
from sim_plant.config import PlantConfig
from tools.metrics import ErrorLog, summary
from tools.scenario import Scenario

__all__ = ["RunSpec", "plant_config", "run_metrics"]


@dataclass(frozen=True)
class RunSpec:
    scenario: str
    fidelity: str = "firmware"  # "paper" | "firmware"
    mass_error: float = -0.2
    seed: int = 0
    controller: str = "adaptive"
    duration: float | None = None  # default: the scenario's
    # Campaigns vary these; a scored run keeps the defaults (the scenario as written).
    wind_scale: float = 1.0  # the scenario's disturbance ranges × this; 0: no disturbance
    params: tuple[tuple[str, float], ...] = ()  # firmware parameters (NAME, value), set last

    @property
    def label(self) -> str:
        d = f"d{self.mass_error:+.2f}"
        return f"{self.scenario}_{self.fidelity}_{self.controller}_{d}_s{self.seed}"


def plant_config(scenario: Scenario, seed: int, wind_scale: float = 1.0) -> PlantConfig:
    """The default plant with the scenario's disturbance (its ranges scaled by
    ``wind_scale``, about zero: the ranges are not all symmetric) and the run's seed."""
    if not wind_scale >= 0.0:
        raise ValueError(f"wind_scale: must be non-negative, got {wind_scale!r}")
    d = scenario.disturbance
    if wind_scale == 0.0:
        d = dataclasses.replace(d, enabled=False)
    elif wind_scale != 1.0:
        d = dataclasses.replace(d, **{
            name: tuple(wind_scale * v for v in getattr(d, name))
            for name in ("force_min", "force_max", "torque_min", "torque_max")
        })  # fmt: skip
    config = dataclasses.replace(PlantConfig(), disturbance=d)
    return with_overrides(config, {"sim.seed": seed})


def run_metrics(
    spec: RunSpec, scenario: Scenario, log: ErrorLog, duration: float, wall: float, extra: dict
) -> dict:
    """metrics.json: the docs/conventions.md schema first, then this project's extras."""
    cells = log.metrics()
    return {
        "scenario": scenario.name,
        "fidelity": spec.fidelity,
        "mass_error": spec.mass_error,
        "seed": spec.seed,
        **cells,
        "sim_time_s": duration,
        "wall_time_s": wall,
        "real_time_factor": duration / wall,
        "controller": spec.controller,
        "paper_table": dataclasses.asdict(scenario.paper) if scenario.paper else None,
        "at_or_below_paper": summary(cells, scenario.paper),
        **extra,
    }
