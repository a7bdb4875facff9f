"""Scenarios as data: `tools/scenarios/<NAME>.toml`, loaded by name (docs/conventions.md).

A scenario gives the reference (position, joints, yaw and their derivatives) as a function
of time, the scoring window, the initial state and its disturbance. Two kinds exist:
``vehicle_circle`` (scenario I: climb, then a circle by the vehicle, arm fixed) and
``ee_circle`` (scenario II: hover, the end effector draws a circle).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal

import numpy as np

from ams_common.typed_config import from_mapping, require, require_positive, to_mapping
from ams_common.vehicle import VehicleParams
from sim_plant.wind import DisturbanceConfig
from tools.trajectory import (
    CircleTiming,
    Reference,
    ee_circle_joint_reference,
    quintic,
    ramped_phase,
)

__all__ = ["PaperTable", "Scenario", "load_scenario", "scenario_names"]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
CELLS = ("X", "Y", "Z", "Xe", "Ye", "Ze", "phi", "theta", "psi", "zeta1", "zeta2")
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PaperTable:
    """The paper's RMS and max cells for the scenario (m and deg), for side-by-side tables."""

    rms: dict[str, float] = field(default_factory=dict)
    max: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class _CircleScenario:
    """What both kinds share: a circle's timing, the hold after it, yaw, disturbance,
    the paper's table and an optional payload event."""

    name: str
    description: str
    period: float
    laps: int
    ramp: float
    hold_after: float
    yaw: float
    disturbance: DisturbanceConfig
    paper: PaperTable | None = None
    payload_mass: float = 0.0  # kg taken by the gripper at payload_time (unknown to the FC)
    payload_time: float = 0.0  # s

    def __post_init__(self) -> None:
        require_positive(self.period, "period")
        require_positive(self.ramp, "ramp")
        require_positive(self.hold_after, "hold_after", allow_zero=True)
        require(self.laps >= 1, "laps", "must be at least 1")
        require_positive(self.payload_mass, "payload_mass", allow_zero=True)
        require_positive(self.payload_time, "payload_time", allow_zero=True)

    @cached_property  # the reference is evaluated every physics step for the scoring
    def timing(self) -> CircleTiming:
        return CircleTiming(self.period, self.laps, self.ramp)


@dataclass(frozen=True, kw_only=True)
class VehicleCircle(_CircleScenario):
    kind: Literal["vehicle_circle"]
    start_position: Vec3
    joints_deg: tuple[float, float]
    climb_to: Vec3
    climb_duration: float
    circle_centre: Vec3
    circle_radius: float

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive(self.climb_duration, "climb_duration")
        require_positive(self.circle_radius, "circle_radius")
        lowest = np.array(self.circle_centre) - [0.0, 0.0, self.circle_radius]
        require(np.allclose(lowest, self.climb_to), "climb_to", "must be the circle's lowest point")

    @property
    def score_start(self) -> float:
        return self.climb_duration

    @property
    def duration(self) -> float:
        return self.climb_duration + self.timing.duration + self.hold_after

    def initial_joints(self, vehicle: VehicleParams) -> np.ndarray:
        return np.deg2rad(self.joints_deg)

    def initial_position(self) -> np.ndarray:
        return np.array(self.start_position)

    @cached_property
    def _constant_arrays(self) -> tuple[np.ndarray, ...]:
        """(ζ_d, 0 (2,), start, climb − start): what every reference shares, built once
        (the reference runs every physics step) and read-only, since references are values
        that their users keep."""
        arrays = (
            np.deg2rad(self.joints_deg),
            np.zeros(2),
            np.array(self.start_position),
            np.array(self.climb_to) - np.array(self.start_position),
        )
        for a in arrays:
            a.setflags(write=False)
        return arrays

    def reference(self, t: float, vehicle: VehicleParams) -> Reference:
        joints, zero2, a, b_minus_a = self._constant_arrays
        if t < self.climb_duration:
            s, ds, dds = quintic(t, self.climb_duration)
            return Reference(
                a + s * b_minus_a, ds * b_minus_a, dds * b_minus_a, joints, zero2, zero2, self.yaw
            )
        phi, dphi, ddphi = ramped_phase(t - self.climb_duration, self.timing)
        # Start at the lowest point, moving towards +X: p = c + R (sin φ, 0, −cos φ).
        R, (cx, cy, cz) = self.circle_radius, self.circle_centre
        s, co = np.sin(phi), np.cos(phi)
        dphi2 = dphi**2
        # c + R (s, 0, −co) and its derivatives R (co, 0, s) φ̇ and R ((−s, 0, co) φ̇² +
        # (co, 0, s) φ̈), written per component: on 3-vectors numpy's per-operation cost
        # was most of this, and it runs every physics step. Same operations, same values.
        pos = np.array([cx + R * s, cy + R * 0.0, cz + R * -co])
        vel = np.array([R * co * dphi, R * 0.0 * dphi, R * s * dphi])
        acc = np.array([
            R * (-s * dphi2 + co * ddphi), R * (0.0 * dphi2 + 0.0 * ddphi),
            R * (co * dphi2 + s * ddphi),
        ])  # fmt: skip
        return Reference(pos, vel, acc, joints, zero2, zero2, self.yaw)


@dataclass(frozen=True, kw_only=True)
class EndEffectorCircle(_CircleScenario):
    kind: Literal["ee_circle"]
    hover_position: Vec3
    ee_centre_from_base: tuple[float, float]  # (x, z) in B, from the arm base
    ee_radius: float
    hold_before: float

    def __post_init__(self) -> None:
        super().__post_init__()
        require_positive(self.ee_radius, "ee_radius")
        require_positive(self.hold_before, "hold_before", allow_zero=True)

    @property
    def score_start(self) -> float:
        return self.hold_before

    @property
    def duration(self) -> float:
        return self.hold_before + self.timing.duration + self.hold_after

    def initial_position(self) -> np.ndarray:
        return np.array(self.hover_position)

    def _joints(self, t: float, vehicle: VehicleParams):
        phase = ramped_phase(t - self.hold_before, self.timing)
        return ee_circle_joint_reference(
            self.ee_centre_from_base, self.ee_radius, phase, vehicle.L1, vehicle.L2
        )

    def initial_joints(self, vehicle: VehicleParams) -> np.ndarray:
        return self._joints(0.0, vehicle)[0]

    def reference(self, t: float, vehicle: VehicleParams) -> Reference:
        zeta, zeta_dot, zeta_ddot = self._joints(t, vehicle)
        zero3 = np.zeros(3)
        return Reference(
            np.array(self.hover_position), zero3, zero3, zeta, zeta_dot, zeta_ddot, self.yaw
        )


Scenario = VehicleCircle | EndEffectorCircle
_KINDS = {"vehicle_circle": VehicleCircle, "ee_circle": EndEffectorCircle}


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A scenario by name (``I``, ``II``, …) or by the path of a TOML file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise ValueError(
            f"scenario: unknown scenario {name_or_path!r} (known: {', '.join(scenario_names())})"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: not valid TOML: {err}") from None
    kind = data.get("kind")
    if kind not in _KINDS:
        raise ValueError(f"kind: must be one of {sorted(_KINDS)}, got {kind!r}")
    # The paper's table is free-form cells, checked by name; the disturbance may name only
    # what differs from the defaults; everything else must be complete.
    paper = data.pop("paper", None)
    data["disturbance"] = {**to_mapping(DisturbanceConfig()), **data.get("disturbance", {})}
    data = {"payload_mass": 0.0, "payload_time": 0.0, **data}  # most scenarios carry none
    scenario = from_mapping(_KINDS[kind], data)
    if paper is None:
        return scenario
    for table in ("rms", "max"):
        unknown = set(paper.get(table, {})) - set(CELLS)
        require(not unknown, f"paper.{table}", f"unknown cells {sorted(unknown)}")
    table = PaperTable(rms=dict(paper.get("rms", {})), max=dict(paper.get("max", {})))
    return dataclasses.replace(scenario, paper=table)
