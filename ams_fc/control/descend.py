"""Descend without the position loop: the attitude setpoint of PX4's Descend failsafe.

When the outer (position) task keeps failing, the estimate and the attitude loop still work
(:data:`ams_fc.failsafe.TASK_ACTIONS`), so the firmware lands on them alone: level attitude
at the current yaw, and a collective thrust that holds the descent speed on the estimated
vertical velocity,

    U₁ = m (g + k_v (−v_land − ż)) / (cos φ cos θ),

a proportional vertical-speed loop with the tilt compensated (the thrust's vertical share
is U₁ cos φ cos θ). Nothing holds the horizontal position: the vehicle drifts with the wind
as PX4's Descend does. On the ground ż = 0 gives U₁ = m (g − k_v v_land) < m g, so the
vehicle stays down and the commander's land detector disarms it.
"""

from __future__ import annotations

import numpy as np

from ams_fc.control.input_transform import collective_thrust
from ams_fc.topics import AttitudeSetpoint, VehicleState

__all__ = ["DESCENT_SPEED_GAIN", "descent_setpoint"]

#: k_v, 1/s: a 0.5 m/s speed error asks for 0.1 g, settling in ≈ 0.5 s — gentle on an
#: attitude loop that may be carrying a swinging arm.
DESCENT_SPEED_GAIN = 2.0
_MIN_COS_TILT = 0.5  # beyond 60° of tilt the compensation would ask for more than 2 m g


def descent_setpoint(
    state: VehicleState, mass: float, g: float, land_speed: float, now_us: int
) -> AttitudeSetpoint:
    """Level at the estimated yaw, descending at ``land_speed`` (m/s) on the estimate."""
    vertical = mass * (g + DESCENT_SPEED_GAIN * (-land_speed - float(state.velocity[2])))
    # u_MRAC's role: the world force wanted, vertical only (the adaptive inner loop derives
    # U₁ from it itself; the baseline passes ``thrust`` through).
    force_world = np.array([0.0, 0.0, max(vertical, 0.0)])
    return AttitudeSetpoint(
        t_us=now_us,
        euler=np.array([0.0, 0.0, float(state.euler[2])]),
        force_world=force_world,
        thrust=collective_thrust(force_world, state.euler, _MIN_COS_TILT),
    )
