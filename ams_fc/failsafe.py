"""Failure detection for the commander's failsafes (PX4's failsafe checks, pure logic).

The commander asks :meth:`FailsafeMonitor.check` at its rate while armed and in the air;
the monitor answers with the first failure it sees that was not there before — or None.
Each failure has a threshold and an action parameter (group ``FS``):

==================  =========================================================  ==============
failure             declared when                                              action
==================  =========================================================  ==============
``sensors stale``   a sensor flag of the estimate (``no_imu``, ``no_aiding``)   FS_SENS_ACT:
                    persists FS_SENS_TO (0.2 s) — on top of                    land (on the
                    the estimator's own time-outs (EKF_HL_TO 0.05 s, ...)      estimate) or
                                                                               terminate;
                                                                               no IMU: always
                                                                               terminate
``estimator``       any other flag (``rejecting:*``, ``covariance``,           FS_EST_ACT:
                    ``not_converged``) persists FS_EST_TO (0.5 s)              land
``geofence``        the estimate leaves the cylinder FS_GEOF_RAD around the    FS_GEOF_ACT:
                    origin or climbs above FS_GEOF_ALT (0 = no fence, PX4's    hold
                    GF_MAX_HOR_DIST / GF_MAX_VER_DIST)
``divergence``      the estimate is FS_DIV_POS (3 m) from a trajectory         FS_DIV_ACT:
                    setpoint (not a bare position step, which is far by        land
                    design while it is flown), or tilted beyond FS_DIV_TILT
                    (60°), for FS_DIV_T (0.3 s); or it is not finite
==================  =========================================================  ==============

A firmware task that keeps raising (every run for FS_TASK_TO, 0.1 s) is a failure of its
own, checked by :class:`TaskHealthMonitor` outside the commander's task (which may be the
one failing), with the action that fits what the task leaves working (:data:`TASK_ACTIONS`,
PX4's module health; docs/faults.md has the table and the reasons).

The arm's encoders (``no_encoders``, ``rejecting:encoders``) are no failure of the vehicle:
they stay in the estimate's health and in the pre-arm check, but ground no flight.

A failure is reported once when it starts; it can be reported again only after it has
cleared (the geofence after the vehicle is back inside), so an operator who takes over
after a failsafe is not overridden every tick.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from ams_common.typed_config import all_finite, require_positive
from ams_fc.params import param
from ams_fc.scheduler import Task
from ams_fc.topics import TrajectorySetpoint, VehicleState

__all__ = ["TASK_ACTIONS", "FailsafeConfig", "FailsafeMonitor", "Failure", "TaskHealthMonitor"]

Action = Literal["land", "hold", "terminate"]
SENSOR_FLAGS = frozenset({"no_imu", "no_aiding"})
# The arm's own sensor: without it the arm is blind, the vehicle is not — its flags stay in
# the estimate's health (and the pre-arm check) but ground no flight.
ARM_FLAGS = frozenset({"no_encoders", "rejecting:encoders"})


@dataclass(frozen=True)
class FailsafeConfig:
    sensor_timeout: float = param(  # a sensor flag may persist [FS_SENS_TO]
        0.2, "Sensor failure persistence before the failsafe", "s", min=0.01, max=10.0
    )
    sensor_action: Literal["land", "terminate"] = param("land", "Sensor failure action")
    estimator_timeout: float = param(  # another health flag may persist [FS_EST_TO]
        0.5, "Estimator failure persistence before the failsafe", "s", min=0.01, max=10.0
    )
    estimator_action: Literal["land", "hold", "terminate"] = param(
        "land", "Estimator failure action"
    )
    geofence_radius: float = param(  # horizontal from the origin; 0 = no fence
        0.0, "Geofence radius (0: none)", "m", min=0.0, max=10000.0
    )
    geofence_altitude: float = param(  # above the origin; 0 = no ceiling
        0.0, "Geofence ceiling (0: none)", "m", min=0.0, max=10000.0
    )
    geofence_action: Literal["hold", "land"] = param("hold", "Geofence breach action")
    div_pos: float = param(  # from the setpoint that counts as diverged
        3.0, "Divergence: position error", "m", min=0.1, max=100.0
    )
    div_tilt_deg: float = param(60.0, "Divergence: tilt", "deg", min=5.0, max=180.0)
    div_time: float = param(  # either may last before the failsafe (PX4 FD_FAIL_R_TTRI)
        0.3, "Divergence persistence before the failsafe", "s", min=0.01, max=10.0
    )
    div_action: Literal["land", "terminate"] = param("land", "Divergence action")
    # The attitude and arm loops' delay margin: 5 ms of added loop delay flies within 2×,
    # 6 ms about at it (tools/delay_tolerance.py, docs/network_faults.md). Above it (the
    # median of the last second) the FC warns, and reports CRITICAL if it lasts
    # (ams_fc/link_latency.py).
    link_latency_max: float = param(
        0.005, "Plant link latency that exceeds the loops' delay margin", "s",
        min=0.0005, max=1.0,
    )  # fmt: skip
    task_timeout: float = param(  # a control task may keep raising [FS_TASK_TO]
        0.1, "Control task failure persistence before the failsafe", "s", min=0.01, max=10.0
    )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float):
                zero_ok = f.name.startswith("geofence")
                require_positive(value, f.name, allow_zero=zero_ok)


@dataclass(frozen=True)
class Failure:
    kind: Literal["sensors", "estimator", "geofence", "divergence", "task"]
    action: Action
    text: str  # for STATUSTEXT: what failed and what the vehicle does about it
    task: str = ""  # kind "task": the firmware task that keeps raising


class _Persistence:
    """How long a condition has held (µs clock); reset when it clears."""

    def __init__(self) -> None:
        self.since_us: int | None = None

    def lasted(self, condition: bool, now_us: int, seconds: float) -> bool:
        """Has ``condition`` held for ``seconds`` (to the µs) by ``now_us``?"""
        if not condition:
            self.since_us = None
            return False
        if self.since_us is None:
            self.since_us = now_us
        return now_us - self.since_us >= round(seconds * 1e6)


class FailsafeMonitor:
    def __init__(self, config: FailsafeConfig | None = None) -> None:
        self.config = config or FailsafeConfig()
        self.reset()

    def reset(self) -> None:
        self._sensors, self._estimator, self._divergence = (_Persistence() for _ in range(3))
        self._active: set[str] = set()  # failures reported and not cleared since

    def check(
        self, now_us: int, state: VehicleState, setpoint: TrajectorySetpoint | None
    ) -> Failure | None:
        """The first new failure at ``now_us``, or None."""
        c = self.config
        sensor_flags = sorted(state.flags & SENSOR_FLAGS)
        other_flags = sorted(state.flags - SENSOR_FLAGS - ARM_FLAGS)
        candidates = (
            (
                "sensors",
                self._sensors.lasted(bool(sensor_flags), now_us, c.sensor_timeout),
                # Landing on the estimate needs inertial data to propagate it; without the
                # IMU nothing can be flown, and the motors stop (PX4's flight termination).
                "terminate" if "no_imu" in sensor_flags else c.sensor_action,
                f"sensor data stale ({', '.join(sensor_flags)})",
            ),
            (
                "estimator",
                self._estimator.lasted(bool(other_flags), now_us, c.estimator_timeout),
                c.estimator_action,
                f"estimator unhealthy ({', '.join(other_flags)})",
            ),
            ("geofence", self._outside_fence(state), c.geofence_action, "geofence breached"),
            (
                "divergence",
                self._diverged(now_us, state, setpoint),
                c.div_action,
                "control diverged (far from the setpoint, tilted or not finite)",
            ),
        )
        for kind, failed, action, what in candidates:
            if not failed:
                self._active.discard(kind)
            elif kind not in self._active:
                self._active.add(kind)
                text = f"Failsafe: {what}: {_ACTION_WORDS[action]}"
                return Failure(kind, action, text)  # type: ignore[arg-type]
        return None

    def _outside_fence(self, state: VehicleState) -> bool:
        c = self.config
        p = state.position
        outside = c.geofence_radius > 0.0 and math.hypot(p[0], p[1]) > c.geofence_radius
        return outside or (c.geofence_altitude > 0.0 and p[2] > c.geofence_altitude)

    def _diverged(
        self, now_us: int, state: VehicleState, setpoint: TrajectorySetpoint | None
    ) -> bool:
        if not (all_finite(state.position) and all_finite(state.euler)):
            return True
        c = self.config
        cos_tilt = math.cos(state.euler[0]) * math.cos(state.euler[1])
        tilted = math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))) > c.div_tilt_deg
        # A bare position step is far by design while it is flown (shaped): only a
        # trajectory setpoint (with its derivatives) says where the vehicle should be now.
        far = (
            setpoint is not None
            and not setpoint.position_only
            and float(np.linalg.norm(setpoint.at(now_us).position - state.position)) > c.div_pos
        )
        return self._divergence.lasted(far or tilted, now_us, c.div_time)


#: The failsafe for a control task that keeps raising, by what it leaves working:
#: the estimator propagates the state every other task flies on, so without it nothing can
#: be flown, not even a landing (PX4 terminates without an attitude estimate); without the
#: position loop the estimate and the attitude loop still work, so the firmware descends
#: level on the estimated vertical speed (PX4's Descend); without the attitude loop or the
#: mixer no rotor command is right any more: motors off. The commander is no control task:
#: it is the one that acts on failures, its errors are counted and announced only.
TASK_ACTIONS: dict[str, Action] = {
    "estimator": "terminate",
    "outer": "land",
    "inner": "terminate",
    "mixer": "terminate",
}


class TaskHealthMonitor:
    """Control tasks whose every run has raised for ``timeout`` s (PX4's module health)."""

    def __init__(self, timeout: float) -> None:
        require_positive(timeout, "task_timeout")
        self.timeout_us = round(timeout * 1e6)
        self._active: set[str] = set()  # reported, and failing since

    def check(self, now_us: int, tasks: Iterable[Task]) -> list[Failure]:
        """The control tasks newly found failing at ``now_us`` (each once per streak)."""
        found = []
        for task in tasks:
            action = TASK_ACTIONS.get(task.name)
            since = task.stats.failing_since_us
            if action is None or since is None:
                self._active.discard(task.name)
                continue
            if now_us - since < self.timeout_us or task.name in self._active:
                continue
            self._active.add(task.name)
            what = f"{task.name} task failing ({task.stats.last_error})"
            text = f"Failsafe: {what}: {_ACTION_WORDS[action]}"
            found.append(Failure("task", action, text, task=task.name))
        return found


_ACTION_WORDS = {"land": "landing", "hold": "holding", "terminate": "terminating (motors off)"}
