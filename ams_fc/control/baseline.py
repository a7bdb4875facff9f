"""Baseline controller: PX4's cascaded PID, as the comparison for the paper's adaptive laws.

The structure is PX4's multicopter stack (``mc_pos_control`` → ``mc_att_control`` →
``mc_rate_control``), with the arm joints added:

    position P ──► velocity PID ──► force f = m̂ (a + g e₃) ──► attitude (φ_d, θ_d) for ψ*, U₁
      100 Hz          (+ a_ff)          tilt-limited                 (BaselinePositionController)

    attitude P ──► body-rate PID ──► moments M = Î α + ω × Î ω       (BaselineAttitudeController,
      on the quaternion error   (D on the gyro)                        500 Hz, with the joints)

    joints: τ = M̂_ζζ(ζ) (ζ̈_d + K_p (ζ_d − ζ) + K_d (ζ̇_d − ζ̇)) + G_ζ(q)
            (PD in acceleration units on the nominal arm's inertia, + its gravity)

Every physical number comes from the controller's *nominal* vehicle (m̂, Î, the arm), never
from the plant. Î is the nominal inertia about the body's centre of mass with the arm locked
at its current angles, read off the nominal mass matrix: the hanging arm adds ~80 % to the
roll and pitch inertia of the bare body. The joints are treated the same way, as the body
is: the PD asks for a joint acceleration (a bandwidth and a damping ratio) and the nominal
arm's joint-space inertia M̂_ζζ(ζ) turns it into torques. A PD on each joint's own inertia
(M̂₆₆, M̂₇₇) ignores that the arm's inertia is nearly singular — with joint 1 free the
elbow's effective inertia is a fifth of M̂₇₇ — and put the arm's fast mode past 300 rad/s,
where the filtered encoders and the 2 ms period made it diverge (scenario I's joints swung
47–101° RMS).

Default gains follow from bandwidth targets (docs/mixer_baseline.md): position ~1 Hz
(critically damped position/velocity cascade), attitude ~5 Hz, body rates ~20 Hz, joints
5 Hz critically damped. Sign conventions are the project's (world NWU, body FLU): a
position error to the north asks for a force to the north, which is a *positive* pitch θ_d
(rotating about +y_B, the left axis, tips the nose down and the thrust forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ams_common import rigid_body as rb
from ams_common.rotations import quat_from_euler, rotation
from ams_common.typed_config import require, require_positive
from ams_common.vehicle import VehicleParams
from ams_fc.control.input_transform import limit_force
from ams_fc.params import param
from ams_fc.topics import AttitudeSetpoint, TrajectorySetpoint, VehicleState, WrenchSetpoint

__all__ = [
    "AttitudeLoopConfig",
    "BaselineAttitudeController",
    "BaselineConfig",
    "BaselinePositionController",
    "JointLoopConfig",
    "PidGains",
    "PositionLoopConfig",
    "attitude_error",
    "desired_tilt",
]

Vec3 = tuple[float, float, float]
_E3 = np.array([0.0, 0.0, 1.0])
_XYZ = ("x", "y", "z")  # the PID's three axes (x y z, or roll pitch yaw in the rate loop)
_RPY = ("roll", "pitch", "yaw")

# Bandwidth targets behind the default gains, rad/s.
_W_POS = 2.0 * math.pi * 1.0  # position loop natural frequency, critically damped
_W_ATT = 2.0 * math.pi * 5.0  # attitude loop (first order on an ideal rate loop)
_W_RATE = 2.0 * math.pi * 20.0  # body-rate loop (first order on an ideal inertia)


@dataclass(frozen=True)
class PidGains:
    """Gains of three independent PIDs (x, y, z), in the units of the loop's output.

    ``i_limit`` bounds the integrator's contribution and ``out_limit`` the output, both in
    output units; ``d_cutoff_hz`` is the first-order low-pass on the derivative of the
    measurement (PX4's ``IMU_DGYRO_CUTOFF``), which keeps sensor noise out of the D term.
    """

    p: Vec3 = param(description="PID proportional gain", unit="1/s", min=0.0, max=1e4, labels=_XYZ)
    i: Vec3 = param(description="PID integral gain", unit="1/s^2", min=0.0, max=1e4, labels=_XYZ)
    d: Vec3 = param(description="PID derivative gain", min=0.0, max=100.0, labels=_XYZ)
    i_limit: Vec3 = param(
        description="PID integrator limit (output units)", min=0.0, max=1e5, labels=_XYZ
    )
    out_limit: Vec3 = param(
        description="PID output limit (output units)", min=0.01, max=1e5, labels=_XYZ
    )
    d_cutoff_hz: float = param(30.0, "PID derivative low-pass cutoff", "Hz", min=1.0, max=500.0)

    def __post_init__(self) -> None:
        require_positive(self.p, "p")
        require_positive(self.i, "i", allow_zero=True)
        require_positive(self.d, "d", allow_zero=True)
        require_positive(self.i_limit, "i_limit", allow_zero=True)
        require_positive(self.out_limit, "out_limit")
        require_positive(self.d_cutoff_hz, "d_cutoff_hz")


@dataclass(frozen=True)
class PositionLoopConfig:
    """Outer loop (PX4 names in brackets). Velocity PID output is an acceleration, m/s².

    With position gain k_p and velocity gain k_v the loop is ẍ = k_v (k_p e − ẋ), a second
    order with ω² = k_v k_p and 2ζω = k_v: critically damped at ω = 2π · 1 Hz for
    k_v = 2ω ≈ 12.6 1/s and k_p = ω/2 ≈ 3.1 1/s.
    """

    pos_p: Vec3 = param(  # 1/s [MPC_XY_P, MPC_Z_P]
        (_W_POS / 2, _W_POS / 2, _W_POS / 2), "Position loop gain", "1/s", min=0.01, max=50.0,
        labels=_XYZ,
    )  # fmt: skip
    velocity: PidGains = field(  # [MPC_XY_VEL_*_ACC, MPC_Z_VEL_*_ACC]
        default_factory=lambda: PidGains(
            p=(2 * _W_POS, 2 * _W_POS, 2 * _W_POS),
            i=(4.0, 4.0, 8.0),  # slow: trims a mass error or a steady wind, not the step
            d=(0.0, 0.0, 0.0),  # the cascade is damped already; d(velocity)/dt is noisy
            i_limit=(3.0, 3.0, 4.0),  # m/s²: a 20 % mass error needs ~2 m/s² vertically
            out_limit=(5.0, 5.0, 5.0),
        )
    )
    vel_max_xy: float = param(  # m/s [MPC_XY_VEL_MAX], on the horizontal norm
        5.0, "Maximum horizontal speed", "m/s", min=0.1, max=20.0
    )
    vel_max_z: float = param(  # m/s [MPC_Z_VEL_MAX_UP]
        3.0, "Maximum vertical speed", "m/s", min=0.1, max=10.0
    )
    tilt_max: float = param(  # rad [MPC_TILTMAX_AIR]
        math.radians(35.0), "Maximum tilt", "rad", min=0.05, max=1.5
    )
    # [MPC_THR_MIN] The vertical force never goes below this fraction of the nominal
    # weight, so that the thrust direction stays defined (and points up).
    min_lift: float = param(0.1, "Minimum lift (fraction of the weight)", min=0.01, max=0.99)

    def __post_init__(self) -> None:
        require_positive(self.pos_p, "pos_p")
        require_positive(self.vel_max_xy, "vel_max_xy")
        require_positive(self.vel_max_z, "vel_max_z")
        require(0.0 < self.tilt_max < math.pi / 2, "tilt_max", "must be in (0, π/2) rad")
        require(0.0 < self.min_lift < 1.0, "min_lift", "must be in (0, 1)")


@dataclass(frozen=True)
class AttitudeLoopConfig:
    """Inner loop. Rate PID output is an angular acceleration, rad/s²."""

    att_p: Vec3 = param(  # 1/s [MC_*_P]; yaw is slower, like PX4's
        (_W_ATT, _W_ATT, _W_ATT / 2), "Attitude loop gain", "1/s", min=0.1, max=500.0,
        labels=_RPY,
    )  # fmt: skip
    # rad/s [MC_*RATE_MAX]. With att_p ≈ 31 1/s the limit binds from an 11° error on; PX4's
    # 3.8 rad/s made the tilt reversal of a 1 m step so slow that it overshot by 26 %.
    rate_max: Vec3 = param(
        (6.0, 6.0, 3.0), "Maximum body rate", "rad/s", min=0.1, max=30.0, labels=_RPY
    )
    rate: PidGains = field(  # [MC_*RATE_{P,I,D}]
        default_factory=lambda: PidGains(
            p=(_W_RATE, _W_RATE, _W_RATE / 2),
            i=(60.0, 60.0, 20.0),  # trims e.g. the arm's weight off the body centre
            d=(0.5, 0.5, 0.0),  # damps the 20 ms motor lag (docs/mixer_baseline.md)
            i_limit=(30.0, 30.0, 8.0),
            # What the rotors can give at hover thrust with the arm hanging: ~240 rad/s²
            # roll/pitch, ~30 rad/s² yaw. Beyond that the mixer saturates anyway.
            out_limit=(250.0, 250.0, 30.0),
        )
    )

    def __post_init__(self) -> None:
        require_positive(self.att_p, "att_p")
        require_positive(self.rate_max, "rate_max")


@dataclass(frozen=True)
class JointLoopConfig:
    """Arm joints: PD on the nominal joint inertia, plus the nominal arm's gravity."""

    natural_frequency_hz: float = param(
        5.0, "Joint loop natural frequency", "Hz", min=0.1, max=50.0
    )
    damping_ratio: float = param(1.0, "Joint loop damping ratio", min=0.1, max=10.0)  # critical

    def __post_init__(self) -> None:
        require_positive(self.natural_frequency_hz, "natural_frequency_hz")
        require_positive(self.damping_ratio, "damping_ratio")


@dataclass(frozen=True)
class BaselineConfig:
    position: PositionLoopConfig = field(default_factory=PositionLoopConfig)
    attitude: AttitudeLoopConfig = field(default_factory=AttitudeLoopConfig)
    joints: JointLoopConfig = field(default_factory=JointLoopConfig)


class _Pid:
    """Three PIDs with D on the measurement, a low-passed D and a conditional integrator.

    D acts on the measurement, not on the error, so that a setpoint step does not kick the
    output. The integrator holds ``K_i ∫e`` (output units), clamped to ``i_limit``; it stops
    on an axis whose output is clipped while the error pushes further out (anti-windup), so
    it has nothing to unwind when the error turns.
    """

    def __init__(self, gains: PidGains) -> None:
        self._kp, self._ki, self._kd = (np.array(g) for g in (gains.p, gains.i, gains.d))
        self._i_limit = np.array(gains.i_limit)
        self._out_limit = np.array(gains.out_limit)
        self._d_tau = 1.0 / (2.0 * math.pi * gains.d_cutoff_hz)
        self.reset()

    def reset(self) -> None:
        self.integral = np.zeros(3)
        self._last: np.ndarray | None = None
        self._rate = np.zeros(3)  # low-passed d(measurement)/dt

    def update(
        self, error: np.ndarray, measurement: np.ndarray, dt: float, hold: bool = False
    ) -> np.ndarray:
        """``hold``: the actuators downstream saturated, or the vehicle is on the ground —
        the integrator does not move."""
        if self._last is not None:
            raw = (measurement - self._last) / dt
            self._rate += (raw - self._rate) * (dt / (self._d_tau + dt))
        self._last = measurement.copy()
        wanted = self._kp * error + self.integral - self._kd * self._rate
        out = np.clip(wanted, -self._out_limit, self._out_limit)
        winding = ((out != wanted) & (error * wanted > 0.0)) | hold
        step = np.where(winding, 0.0, self._ki * error * dt)
        self.integral = np.clip(self.integral + step, -self._i_limit, self._i_limit)
        return out


def _require_finite(name: str, *values) -> None:
    if not all(np.isfinite(v).all() for v in values):
        raise ValueError(f"{name}: must be finite")


def _require_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt: must be positive and finite, got {dt!r}")


def desired_tilt(force_world: np.ndarray, yaw: float) -> tuple[float, float]:
    """(φ_d, θ_d) that point the body z axis along ``force_world`` at heading ψ = ``yaw``.

    Exact, not small-angle (errata 7): with R = Rz(ψ) Ry(θ) Rx(φ), the body z axis is
    R e₃ = Rz(ψ) [cos φ sin θ, −sin φ, cos φ cos θ], so in the frame turned by ψ the force
    f' = Rz(ψ)ᵀ f gives θ = atan2(f'_x, f'_z) and φ = atan2(−f'_y, √(f'_x² + f'_z²)).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    fx = c * force_world[0] + s * force_world[1]
    fy = -s * force_world[0] + c * force_world[1]
    fz = force_world[2]
    return math.atan2(-fy, math.hypot(fx, fz)), math.atan2(fx, fz)


def attitude_error(euler: np.ndarray, euler_d: np.ndarray) -> np.ndarray:
    """The rotation from the attitude to the desired one, in B, as 2 sin(angle/2) · axis.

    From the error quaternion q_e = q⁻¹ ⊗ q_d (PX4's ``AttitudeControl``), taking the short
    way round (w ≥ 0): equal to the rotation vector for small errors, monotonic up to 180°,
    and free of the Euler angles' wrap at ±π and of their coupling at large tilt.
    """
    q, qd = np.array(quat_from_euler(*euler)), np.array(quat_from_euler(*euler_d))
    w = q[0] * qd[0] + q[1:] @ qd[1:]
    v = q[0] * qd[1:] - qd[0] * q[1:] - rb.cross(q[1:], qd[1:])
    return 2.0 * math.copysign(1.0, w) * v


class BaselinePositionController:
    """Position P → velocity PID → tilt-limited force → attitude and thrust (100 Hz)."""

    def __init__(self, vehicle: VehicleParams, config: BaselineConfig | None = None) -> None:
        self.config = config if config is not None else BaselineConfig()
        self._mass = vehicle.total_mass  # nominal
        self._g = vehicle.g
        self._pos_p = np.array(self.config.position.pos_p)
        self._velocity = _Pid(self.config.position.velocity)

    def reset(self) -> None:
        self._velocity.reset()

    @property
    def velocity_integral(self) -> np.ndarray:
        """The velocity integrator's contribution K_i ∫e, m/s² (for logs and tests)."""
        return self._velocity.integral.copy()

    def update(
        self, state: VehicleState, sp: TrajectorySetpoint, dt: float, hold: bool = False
    ) -> AttitudeSetpoint:
        """``hold``: the vehicle is on the ground — the velocity integrator holds and the
        command is level (PX4 zeroes the horizontal thrust at ground contact)."""
        _require_dt(dt)
        _require_finite("setpoint", sp.position, sp.velocity, sp.acceleration, sp.yaw)
        _require_finite("state", state.position, state.velocity, state.euler)
        sp = sp.at(state.t_us)  # the setpoint at the state's time (docs/firmware.md)
        cfg = self.config.position
        vel_sp = sp.velocity + self._pos_p * (sp.position - state.position)
        horizontal = math.hypot(vel_sp[0], vel_sp[1])
        if horizontal > cfg.vel_max_xy:  # on the norm: the direction of travel is kept
            vel_sp[0:2] *= cfg.vel_max_xy / horizontal
        vel_sp[2] = min(max(vel_sp[2], -cfg.vel_max_z), cfg.vel_max_z)

        acc = sp.acceleration + self._velocity.update(
            vel_sp - state.velocity, state.velocity, dt, hold=hold
        )
        force = self._mass * (acc + self._g * _E3)
        if hold:
            force[0:2] = 0.0
        force = limit_force(force, cfg.min_lift * self._mass * self._g, cfg.tilt_max)

        phi_d, theta_d = desired_tilt(force, sp.yaw)
        R = rotation(*state.euler)
        thrust = max(float(force @ R[:, 2]), 0.0)  # U₁ = f · (R e₃): what the tilt lets act
        return AttitudeSetpoint(
            t_us=state.t_us,
            euler=np.array([phi_d, theta_d, sp.yaw]),
            force_world=force,
            thrust=thrust,
        )


class BaselineAttitudeController:
    """Attitude P → body-rate PID → moments; arm joints PD + gravity (500 Hz).

    The collective thrust is passed through from the attitude setpoint: that message is
    the interface to every outer loop, and the paper's MRAC sets U₁ = ‖u_MRAC‖ itself.
    """

    def __init__(self, vehicle: VehicleParams, config: BaselineConfig | None = None) -> None:
        self.config = config = config if config is not None else BaselineConfig()
        self._params = rb.pack(vehicle)  # nominal
        self._att_p = np.array(config.attitude.att_p)
        self._rate_max = np.array(config.attitude.rate_max)
        self._rate = _Pid(config.attitude.rate)
        self._torque_limit = vehicle.joint_torque_limit
        w = 2.0 * math.pi * config.joints.natural_frequency_hz
        self.joint_kp = w**2  # 1/s², on the joint accelerations (see the module doc)
        self.joint_kd = 2.0 * config.joints.damping_ratio * w  # 1/s

    def reset(self) -> None:
        self._rate.reset()

    @property
    def rate_integral(self) -> np.ndarray:
        """The rate integrator's contribution K_i ∫e, rad/s² (for logs and tests)."""
        return self._rate.integral.copy()

    def update(
        self,
        state: VehicleState,
        att_sp: AttitudeSetpoint,
        sp: TrajectorySetpoint,
        dt: float,
        hold: bool = False,
    ) -> WrenchSetpoint:
        """``hold``: the mixer could not deliver the last command (PX4's saturation flags)
        or the vehicle is on the ground: the rate integrator holds."""
        _require_dt(dt)
        _require_finite("attitude setpoint", att_sp.euler, att_sp.thrust)
        _require_finite("setpoint", sp.joint_angles, sp.joint_rates)
        _require_finite(
            "state", state.euler, state.omega_body, state.joint_angles, state.joint_rates
        )
        sp = sp.at(state.t_us)  # the joints' references at the state's time
        rate_sp = self._att_p * attitude_error(state.euler, att_sp.euler)
        rate_sp = np.clip(rate_sp, -self._rate_max, self._rate_max)
        omega = state.omega_body
        alpha = self._rate.update(rate_sp - omega, omega, dt, hold=hold)

        # Î in B with the arm locked does not depend on the attitude: read it off M at
        # level, where Euler rates are body rates (T = W = I), so Î = M_ΦΦ.
        level = np.zeros(8)
        level[6:8] = state.joint_angles
        inertia = rb.mass_matrix(level, self._params)[3:6, 3:6]
        moments = inertia @ alpha + rb.cross(omega, inertia @ omega)
        q = np.concatenate([state.position, state.euler, state.joint_angles])
        M, _, G = rb.mass_matrix_and_bias(q, np.zeros(8), self._params)

        joint_accel = (
            sp.joint_accelerations
            + self.joint_kp * (sp.joint_angles - state.joint_angles)
            + self.joint_kd * (sp.joint_rates - state.joint_rates)
        )
        joint_torques = M[6:8, 6:8] @ joint_accel + G[6:8]
        return WrenchSetpoint(
            t_us=state.t_us,
            thrust=att_sp.thrust,
            moments=moments,
            joint_torques=np.clip(joint_torques, -self._torque_limit, self._torque_limit),
        )
