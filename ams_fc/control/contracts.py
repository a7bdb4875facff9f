"""The two interfaces the firmware flies any controller through (PX4's split: a position
controller publishes an attitude setpoint, an attitude controller turns it into a wrench).

The paper's stack (:mod:`ams_fc.control.adaptive`) and the PX4-style baseline
(:mod:`ams_fc.control.baseline`) both satisfy them; a user's own controller does if it
has these methods, and ``SYS_CTRL`` (or ``Firmware._build``) is where it is chosen. The
calls come from fixed-rate tasks: the position controller at the outer rate
(``SYS_RATE_OUT``, 100 Hz by default), the attitude controller at the inner rate
(``SYS_RATE_INN``, 500 Hz), each with the period it is run at.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ams_fc.topics import AttitudeSetpoint, TrajectorySetpoint, VehicleState, WrenchSetpoint

__all__ = ["AttitudeController", "PositionController"]


@runtime_checkable
class PositionController(Protocol):
    """Trajectory setpoint + estimated state → attitude setpoint (the outer loop)."""

    def reset(self) -> None:
        """Forget every integrator and estimate: a new flight starts (arming)."""

    def update(
        self, state: VehicleState, sp: TrajectorySetpoint, dt: float, hold: bool = False
    ) -> AttitudeSetpoint:
        """One step of ``dt`` s at ``state.t_us``. ``hold``: the vehicle is on the ground —
        integrators and adaptation pause and the command is level (PX4 zeroes the
        horizontal thrust at ground contact)."""
        ...


@runtime_checkable
class AttitudeController(Protocol):
    """Attitude setpoint (and the trajectory's joint references) → U₁…U₄ and the joint
    torques (the inner loop)."""

    def reset(self) -> None:
        """Forget every integrator and estimate: a new flight starts (arming)."""

    def update(
        self,
        state: VehicleState,
        att_sp: AttitudeSetpoint,
        sp: TrajectorySetpoint,
        dt: float,
        hold: bool = False,
    ) -> WrenchSetpoint:
        """One step of ``dt`` s at ``state.t_us``. ``hold``: the mixer could not deliver the
        last command, or the vehicle is on the ground — integrators and adaptation hold."""
        ...
