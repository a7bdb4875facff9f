"""Position-step shaping: a velocity- and acceleration-limited reference for setpoints that
carry no feed-forward (PX4's ``MPC_XY_VEL_MAX`` / ``MPC_ACC_HOR`` constraints, in the form
of a reference generator ahead of the outer loop).

A ground script that sends only a position (SET_POSITION_TARGET_LOCAL_NED with velocity and
acceleration ignored, PX4's usual offboard use) or the commander's hold point asks for a
*step*. The MRAC reference model would fly that step as fast as its LQR design allows —
metres per second and tens of degrees of tilt for a 1 m step — and the hanging arm swings
with it. PX4 bounds the same step by the velocity limit of its position loop and the tilt
limit of its acceleration; here the step becomes a trajectory r(t) = [p, ṗ, p̈] that the
outer loop's reference model follows exactly (:mod:`ams_fc.control.mrac`, generalized r).

The generator is a second-order tracker of the target p* with limits. Per step Δt

    e = p* − p,   v* = min(v_max, s(‖e‖)) e/‖e‖,   a = sat_{a_max}((v* − v)/τ),
    p ← p + v Δt + ½ a Δt²,   v ← v + a Δt

with the horizontal pair limited as a vector (straight lines, the same limit in every
direction) and the vertical axis on its own (separate up/down limits, as PX4's). The speed
profile s(d) = a_max (−T + √(T² + 2 d / a_max)), T = 4τ, is the speed from which the
tracker stops within d: braking at a_max after a lag T (the root of d = v T + v²/(2 a_max)).
Near the target it is linear, s ≈ d/T, and with T = 4τ the small-error dynamics
s² + s/τ + 1/(4τ²) are critically damped: the reference arrives without overshoot.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ams_common.typed_config import require_positive
from ams_fc.params import param
from ams_fc.topics import TrajectorySetpoint, VehicleState

__all__ = ["SetpointShaper", "ShapingConfig"]


@dataclass(frozen=True)
class ShapingConfig:
    """Limits of the shaped reference (parameter group ``MPC``, PX4's position control).

    The defaults are gentler than PX4's multicopter ones (12 m/s, 3 m/s²): 1 m/s² is 5.8° of
    tilt, which keeps the hanging arm's swing within a few degrees.
    """

    xy_vel_max: float = param(1.0, "Shaped step: horizontal speed", "m/s", min=0.05, max=20.0)
    z_vel_max_up: float = param(1.0, "Shaped step: climb speed", "m/s", min=0.05, max=10.0)
    z_vel_max_dn: float = param(0.5, "Shaped step: descent speed", "m/s", min=0.05, max=5.0)
    acc_hor: float = param(1.0, "Shaped step: horizontal acceleration", "m/s^2", min=0.05, max=20.0)
    acc_vert: float = param(1.0, "Shaped step: vertical acceleration", "m/s^2", min=0.05, max=20.0)
    vel_tau: float = param(  # τ of the velocity tracking (the profile's lag is 4τ)
        0.1, "Shaped step: velocity tracking time constant", "s", min=0.01, max=2.0
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            require_positive(getattr(self, f.name), f.name)


def _stopping_speed(distance: float, acc_max: float, lag: float) -> float:
    """The speed from which one stops within ``distance``: lag, then braking at acc_max."""
    return acc_max * (math.sqrt(lag * lag + 2.0 * distance / acc_max) - lag)


class SetpointShaper:
    """Turns position-only setpoints into a limited trajectory; state p, v (3,) m, m/s NWU.

    ``shape`` starts from the vehicle's estimate (position and velocity) on its first call
    after :meth:`reset`, as PX4's smoothing starts from the current state, so engaging it
    while flying never asks for a jump.
    """

    def __init__(self, config: ShapingConfig | None = None) -> None:
        self.config = config or ShapingConfig()
        self.reset()

    def reset(self) -> None:
        self._p: np.ndarray | None = None
        self._v = np.zeros(3)

    @property
    def engaged(self) -> bool:
        return self._p is not None

    def shape(
        self, setpoint: TrajectorySetpoint, state: VehicleState, now_us: int, dt: float
    ) -> TrajectorySetpoint:
        """The reference [p, ṗ, p̈] at ``now_us`` toward ``setpoint.position``; the next call
        is expected ``dt`` s later (the generator advances by that much)."""
        c = self.config
        if self._p is None:
            self._p, self._v = state.position.copy(), state.velocity.copy()
        p, v = self._p, self._v
        lag = 4.0 * c.vel_tau
        e = setpoint.position - p
        v_target = np.zeros(3)
        d_xy = math.hypot(e[0], e[1])
        if d_xy > 0.0:
            speed = min(c.xy_vel_max, _stopping_speed(d_xy, c.acc_hor, lag))
            v_target[0:2] = e[0:2] * (speed / d_xy)
        if e[2] != 0.0:
            v_max = c.z_vel_max_up if e[2] > 0.0 else c.z_vel_max_dn
            speed = min(v_max, _stopping_speed(abs(e[2]), c.acc_vert, lag))
            v_target[2] = math.copysign(speed, e[2])
        a = (v_target - v) / c.vel_tau
        a_xy = math.hypot(a[0], a[1])
        if a_xy > c.acc_hor:
            a[0:2] *= c.acc_hor / a_xy
        a[2] = min(max(a[2], -c.acc_vert), c.acc_vert)
        self._p = p + v * dt + 0.5 * a * dt * dt
        self._v = v + a * dt
        return dataclasses.replace(setpoint, t_us=now_us, position=p, velocity=v, acceleration=a)
