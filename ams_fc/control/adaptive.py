"""The paper's controller behind the same two-stage interface as the baseline.

AdaptivePositionController.update(state, setpoint, dt) -> AttitudeSetpoint     100 Hz
    MRAC (eqs. (19)–(33)) → desired attitude → command filter (errata 9), whose output —
    the shaped attitude command with its first two derivatives — *is* the outer loop's
    command: the inner loop tracks it and the scoring compares against it.
AdaptiveAttitudeController.update(state, att_sp, setpoint, dt) -> WrenchSetpoint  500 Hz
    nonlinear adaptive 5-DOF law (eqs. (34)–(40)) → eq. (18) corrected (errata 4).
"""

from __future__ import annotations

import numpy as np

from ams_common.vehicle import VehicleParams
from ams_fc.control.command_filter import CommandFilter, CommandFilterConfig
from ams_fc.control.inner_adaptive import InnerLoopConfig, NonlinearAdaptiveController
from ams_fc.control.input_transform import body_moments, collective_thrust
from ams_fc.control.mrac import MracConfig, MracController
from ams_fc.topics import AttitudeSetpoint, TrajectorySetpoint, VehicleState, WrenchSetpoint

__all__ = ["AdaptiveAttitudeController", "AdaptivePositionController"]


class AdaptivePositionController:
    def __init__(
        self,
        vehicle: VehicleParams,
        dt: float,
        mrac: MracConfig | None = None,
        command_filter: CommandFilterConfig | None = None,
    ) -> None:
        self.mrac = MracController(vehicle.total_mass, vehicle.g, dt, mrac)
        self.filter = CommandFilter(3, dt, command_filter)
        self._min_cos_tilt = np.cos(np.deg2rad(self.mrac.config.max_tilt_deg))

    def reset(self) -> None:
        self.mrac.reset()
        self.filter.reset()

    def update(
        self, state: VehicleState, sp: TrajectorySetpoint, dt: float, hold: bool = False
    ) -> AttitudeSetpoint:
        """``hold``: the vehicle is on the ground — the adaptive laws pause and the command is
        level: with the feet carrying the weight the force u shrinks toward zero, and the
        direction of a small u (the attitude it asks for) is noise that would rock the
        vehicle and throw the arm (PX4 zeroes the horizontal thrust at ground contact)."""
        sp = sp.at(state.t_us)
        X = np.concatenate([state.position, state.velocity])
        r = np.concatenate([sp.position, sp.velocity, sp.acceleration])
        ahead = sp.at(state.t_us + round(self.mrac.dt * 1e6))  # one reference-model step
        r_next = np.concatenate([ahead.position, ahead.velocity, ahead.acceleration])
        out = self.mrac.update(
            X, r, sp.yaw, yaw_now=float(state.euler[2]), adapt=not hold, r_next=r_next
        )
        force, euler_d = out.force, out.euler_d
        if hold:
            force = np.array([0.0, 0.0, max(float(force[2]), 0.0)])
            euler_d = np.array([0.0, 0.0, euler_d[2]])
        euler, rates, accels = self.filter.update(euler_d)
        return AttitudeSetpoint(
            t_us=state.t_us,
            euler=euler,
            force_world=force,
            thrust=collective_thrust(force, state.euler, self._min_cos_tilt),
            acceleration=out.accel_ref,
            euler_rates=rates,
            euler_accelerations=accels,
        )


class AdaptiveAttitudeController:
    def __init__(self, vehicle: VehicleParams, config: InnerLoopConfig | None = None) -> None:
        self.law = NonlinearAdaptiveController(vehicle, config)
        self._joint_limit = vehicle.joint_torque_limit
        self._min_cos_tilt = np.cos(np.deg2rad(60.0))

    def reset(self) -> None:
        self.law.reset()

    def update(
        self,
        state: VehicleState,
        att_sp: AttitudeSetpoint,
        sp: TrajectorySetpoint,
        dt: float,
        hold: bool = False,
    ) -> WrenchSetpoint:
        """``hold``: adaptation pauses — the mixer could not deliver the last command, or the
        vehicle is on the ground (the errors then measure the ground, not the model)."""
        sp = sp.at(state.t_us)
        euler_d, rates_d, accels_d = att_sp.euler_at(state.t_us)
        alpha = np.concatenate([state.euler, state.joint_angles])
        alpha_dot = np.concatenate([state.euler_rates, state.joint_rates])
        out = self.law.update(
            alpha,
            alpha_dot,
            np.concatenate([euler_d, sp.joint_angles]),
            np.concatenate([rates_d, sp.joint_rates]),
            np.concatenate([accels_d, sp.joint_accelerations]),
            att_sp.acceleration,
            dt,
            adapt=not hold,
        )
        return WrenchSetpoint(
            t_us=state.t_us,
            thrust=collective_thrust(att_sp.force_world, state.euler, self._min_cos_tilt),
            moments=body_moments(out.tau[0:3], state.euler),
            joint_torques=out.tau[3:5],
        )
