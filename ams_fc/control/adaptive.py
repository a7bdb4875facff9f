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
from numba import njit

from ams_common.vehicle import VehicleParams
from ams_fc.control.command_filter import CommandFilter, CommandFilterConfig
from ams_fc.control.inner_adaptive import InnerLoopConfig, NonlinearAdaptiveController, law_step
from ams_fc.control.input_transform import body_moments, collective_thrust
from ams_fc.control.mrac import MracConfig, MracController
from ams_fc.topics import (
    AttitudeSetpoint,
    TrajectorySetpoint,
    VehicleState,
    WrenchSetpoint,
    carry_forward,
)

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
        # r now and one reference-model step ahead
        r, r_next = sp.translation_references(state.t_us, round(self.mrac.dt * 1e6))
        X = np.concatenate([state.position, state.velocity])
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
        law, t = self.law, state.t_us
        thrust, moments, joint_torques, law.theta_hat, law.d_hat = _wrench_step(
            state.euler, state.euler_rates, state.joint_angles, state.joint_rates,
            att_sp.euler, att_sp.euler_rates, att_sp.euler_accelerations,
            (t - att_sp.t_us) * 1e-6, att_sp.force_world, att_sp.acceleration,
            sp.joint_angles, sp.joint_rates, sp.joint_accelerations, (t - sp.t_us) * 1e-6,
            float(dt), not hold, law.theta_hat, law.d_hat, law.constants, self._min_cos_tilt,
        )  # fmt: skip
        return WrenchSetpoint(t, thrust, moments, joint_torques)


@njit(cache=True)
def _wrench_step(euler, euler_rates, joint_angles, joint_rates,
                 euler_sp, euler_rates_sp, euler_accels_sp, att_age, force_world, p_ddot,
                 joints_sp, joint_rates_sp, joint_accels_sp, sp_age,
                 dt, adapt, theta_hat, d_hat, law, min_cos_tilt):  # fmt: skip
    """The inner loop from the estimate to the wrench, compiled as one call (it runs at
    500 Hz, and as Python around the law its array glue cost as much as the law itself):

    - the attitude command carried to the estimate's time along its own derivatives
      (``AttitudeSetpoint.euler_at``), the joints' setpoint likewise
      (``TrajectorySetpoint.at``: at age 0 the setpoint itself, not carried);
    - α = [Φ ζ], α_d = [Φ_d ζ_d] and their derivatives → the law, eqs. (36)–(40)
      (:func:`~ams_fc.control.inner_adaptive.law_step`);
    - τ → U₁ = u_z / R₃₃ and [U₂ U₃ U₄] = W⁻ᵀ τ_Φ, eq. (18) with errata 4.

    ``att_age``, ``sp_age``: seconds from each setpoint's stamp to the estimate's. Returns
    (U₁, moments (3,), joint torques (2,), θ̂⁺, d̂⁺).
    """
    euler_d, rates_d = carry_forward(euler_sp, euler_rates_sp, euler_accels_sp, att_age)
    # copies first, so that either branch gives the same (writable) array type
    joints_d, joint_rates_d = joints_sp.copy(), joint_rates_sp.copy()
    if sp_age != 0.0:
        joints_d, joint_rates_d = carry_forward(joints_d, joint_rates_d, joint_accels_sp, sp_age)
    tau, _, _, theta_hat, d_hat = law_step(
        np.concatenate((euler, joint_angles)),
        np.concatenate((euler_rates, joint_rates)),
        np.concatenate((euler_d, joints_d)),
        np.concatenate((rates_d, joint_rates_d)),
        np.concatenate((euler_accels_sp, joint_accels_sp)),
        p_ddot, dt, adapt, theta_hat, d_hat, law,
    )  # fmt: skip
    thrust = collective_thrust(force_world, euler, min_cos_tilt)
    return thrust, body_moments(tau[0:3], euler), tau[3:5], theta_hat, d_hat
