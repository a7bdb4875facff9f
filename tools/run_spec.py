"""What a scored run is (:class:`RunSpec`) and what it reports (:func:`run_metrics`), shared
by the in-process runner and the three-process one so that their metrics.json agree key
for key."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ams_common.typed_config import with_overrides
from ams_common.vehicle import VehicleParams, moment_authority
from sim_plant.config import PlantConfig
from sim_plant.wind import DisturbanceConfig
from tools.goals import Outcome, goals, meets
from tools.metrics import ErrorLog
from tools.scenario import CELLS, Scenario

__all__ = ["AUTHORITY_FRACTION", "RunSpec", "plant_config", "run_metrics", "scored_disturbance"]

# At `firmware` fidelity each body axis's scored torque range is capped at this fraction of
# the rotors' moment authority at hover (docs/conventions.md, "Disturbances the rotors can answer"):
# the paper's ranges are generalized forces that no quad-X of this size can oppose (±4 N m of
# yaw against 0.47 N m of yaw authority), and a third leaves the controller the rest to fly.
AUTHORITY_FRACTION = 1.0 / 3.0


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
    # What limits a cell (docs/results.md): the same run with one part made ideal. ``state``
    # "truth": the controller is fed the true state plus the noise profile (as at `paper`
    # fidelity) instead of the EKF's estimate; ``motor_lag`` False: the rotors' time
    # constant is one physics step (1 ms; an RK4 step needs τ ≳ Δt/2.8) instead of 20 ms.
    state: str = "estimate"  # "estimate" | "truth"
    motor_lag: bool = True

    def __post_init__(self) -> None:
        if self.state not in ("estimate", "truth"):
            raise ValueError(f"state: must be 'estimate' or 'truth', got {self.state!r}")

    @property
    def ablated(self) -> bool:
        return self.state != "estimate" or not self.motor_lag

    @property
    def label(self) -> str:
        d = f"d{self.mass_error:+.2f}"
        ideal = ("_truth" if self.state == "truth" else "") + ("" if self.motor_lag else "_nolag")
        return f"{self.scenario}_{self.fidelity}_{self.controller}_{d}_s{self.seed}{ideal}"


def scored_disturbance(
    scenario: Scenario, fidelity: str, vehicle: VehicleParams
) -> DisturbanceConfig:
    """The scenario's disturbance as scored at ``fidelity``.

    `paper`: the scenario's ranges as written. `firmware`: the torque range of each body axis
    becomes min(the scenario's range, ± AUTHORITY_FRACTION · the rotors' moment authority
    about that axis at hover), derived from ``vehicle`` (:func:`moment_authority`); the
    forces stay as written, and so do the Dryden shapes and the seed.
    """
    d = scenario.disturbance
    if fidelity != "firmware":
        return d
    cap = AUTHORITY_FRACTION * moment_authority(vehicle)
    return dataclasses.replace(
        d,
        torque_min=tuple(max(lo, -c) for lo, c in zip(d.torque_min, cap, strict=True)),
        torque_max=tuple(min(hi, c) for hi, c in zip(d.torque_max, cap, strict=True)),
    )


def plant_config(scenario: Scenario, spec: RunSpec) -> PlantConfig:
    """The default plant with the scenario's disturbance as scored at the run's fidelity
    (:func:`scored_disturbance`; its ranges then scaled by ``spec.wind_scale``, about zero:
    the ranges are not all symmetric) and the run's seed."""
    wind_scale = spec.wind_scale
    if not wind_scale >= 0.0:
        raise ValueError(f"wind_scale: must be non-negative, got {wind_scale!r}")
    base = PlantConfig()
    d = scored_disturbance(scenario, spec.fidelity, base.vehicle)
    if wind_scale == 0.0:
        d = dataclasses.replace(d, enabled=False)
    elif wind_scale != 1.0:
        d = dataclasses.replace(d, **{
            name: tuple(wind_scale * v for v in getattr(d, name))
            for name in ("force_min", "force_max", "torque_min", "torque_max")
        })  # fmt: skip
    config = dataclasses.replace(base, disturbance=d)
    overrides = {"sim.seed": spec.seed}
    if not spec.motor_lag:
        overrides["vehicle.rotors.tau_motor"] = config.sim.dt
    return with_overrides(config, overrides)


def disturbance_record(config: PlantConfig, fidelity: str) -> dict:
    """metrics.json ``disturbance``: the ranges flown and the authority they came from."""
    d = config.disturbance
    record = {
        "enabled": d.enabled,
        "force_min_N": list(d.force_min),
        "force_max_N": list(d.force_max),
        "torque_min_Nm": list(d.torque_min),
        "torque_max_Nm": list(d.torque_max),
    }
    if fidelity == "firmware":
        record["moment_authority_Nm"] = moment_authority(config.vehicle).tolist()
        record["authority_fraction"] = AUTHORITY_FRACTION
    return record


def run_metrics(
    spec: RunSpec,
    scenario: Scenario,
    config: PlantConfig,
    log: ErrorLog,
    outcome: Outcome,
    timing: tuple[float, float],
    extra: dict,
) -> dict:
    """metrics.json: the docs/conventions.md schema first, then this project's extras.

    ``timing`` is (simulated s, wall s). A run that was not flown to the end has no cells
    (null: the errors of a vehicle landing on a failsafe or tumbling measure the failure, not
    tracking); what it flew is kept under ``as_flown`` for diagnosis, never in a table. A
    vehicle whose true attitude turned upside down (:meth:`ErrorLog.upside_down_at`) was
    lost, even where the plant could integrate on and no failsafe was announced.
    """
    duration, wall = timing
    flipped_at = log.upside_down_at()
    if outcome.lost is None and flipped_at is not None:
        lost = f"the vehicle turned upside down at t = {flipped_at:.3f} s (true tilt past 90°)"
        outcome = dataclasses.replace(outcome, lost=lost, lost_at_s=flipped_at)
    flown = log.metrics()
    cells = flown
    if outcome.kind != "flown":
        cells = {kind: dict.fromkeys(CELLS) for kind in ("rms", "max")}
    goal = goals(scenario.paper, spec.fidelity)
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
        **outcome.record(),
        "as_flown": None if outcome.kind == "flown" else flown,
        "paper_table": dataclasses.asdict(scenario.paper) if scenario.paper else None,
        "goal": goal,
        "meets_goal": meets(cells, goal),
        "at_or_below_paper": (
            meets(cells, goals(scenario.paper, "paper")) if scenario.paper else {}
        ),
        "disturbance": disturbance_record(config, spec.fidelity),
        **extra,
    }
