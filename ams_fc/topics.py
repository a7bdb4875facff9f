"""Typed topics between firmware tasks, like PX4's uORB: latest value, timestamped.

A task reads the topics it needs and publishes its results; it never calls another task.
Every message is a frozen dataclass with ``t_us`` (microseconds of the firmware clock).
Frames inside the firmware are the project's internal ones (world NWU, body FLU); the
MAVLink bridge converts at the border, nothing in here does.

Arrays in messages are documented with their shapes and units and must not be mutated
after publishing (publishers hand over fresh arrays).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np
from numba import njit

M = TypeVar("M")

__all__ = [
    "ActuatorOutputs",
    "AttitudeSetpoint",
    "BaroMeasurement",
    "EncoderMeasurement",
    "GpsMeasurement",
    "ImuMeasurement",
    "MagMeasurement",
    "Measurement",
    "PoseMeasurement",
    "Topic",
    "TrajectorySetpoint",
    "VehicleState",
    "WrenchSetpoint",
]


@njit(cache=True)
def carry_forward(x, x_dot, x_ddot, dt):
    """(x + ẋ dt + ½ ẍ dt², ẋ + ẍ dt): a setpoint moved along its own derivatives.

    Compiled because the loops read setpoints at up to 500 Hz and numpy's per-operation
    overhead on 3-vectors is most of the cost; the operations are numpy's, in its order.
    """
    return x + x_dot * dt + 0.5 * x_ddot * dt * dt, x_dot + x_ddot * dt


@njit(cache=True)
def _carry_forward_jerk(x, x_dot, x_ddot, x_dddot, dt):
    """(x, ẋ, ẍ) moved along a jerk too: :func:`carry_forward`'s result plus the
    third-order terms (x⃛ dt³/6, x⃛ dt²/2, x⃛ dt), so a zero jerk changes no bit of it."""
    x_new, x_dot_new = carry_forward(x, x_dot, x_ddot, dt)
    return (
        x_new + x_dddot * (dt * dt * dt / 6.0),
        x_dot_new + 0.5 * x_dddot * dt * dt,
        x_ddot + x_dddot * dt,
    )


@njit(cache=True)
def _translation_references(x, x_dot, x_ddot, x_dddot, age, ahead):
    """[x ẋ ẍ] (9,) carried ``age`` seconds (none at 0, as ``TrajectorySetpoint.at``),
    and the same carried ``ahead`` seconds further."""
    p, v, a = x.copy(), x_dot.copy(), x_ddot.copy()
    if age != 0.0:
        p, v, a = _carry_forward_jerk(p, v, a, x_dddot, age)
    p1, v1, a1 = _carry_forward_jerk(p, v, a, x_dddot, ahead)
    return np.concatenate((p, v, a)), np.concatenate((p1, v1, a1))


class Topic(Generic[M]):
    """Latest-value channel. ``generation`` counts publications, so a reader can tell new
    data from the value it saw last time (``updated_since``). ``on_publish``, if set, sees
    every message (the flight log records each publication, not samples of the latest)."""

    __slots__ = ("generation", "latest", "name", "on_publish")

    def __init__(self, name: str) -> None:
        self.name = name
        self.latest: M | None = None
        self.generation = 0
        self.on_publish: Callable[[M], None] | None = None

    def publish(self, message: M) -> None:
        self.latest = message
        self.generation += 1
        if self.on_publish is not None:
            self.on_publish(message)

    def updated_since(self, generation: int) -> bool:
        return self.generation != generation


# -- sensor measurements (what drivers publish) -------------------------------------
@dataclass(frozen=True, slots=True)
class ImuMeasurement:
    t_us: int
    gyro: np.ndarray  # (3,) rad/s, body FLU
    accel: np.ndarray  # (3,) m/s², specific force, body FLU


@dataclass(frozen=True, slots=True)
class PoseMeasurement:
    """Motion capture: position and attitude of the body."""

    t_us: int
    position: np.ndarray  # (3,) m, world NWU
    quaternion: np.ndarray  # (4,) [w x y z], body → world


@dataclass(frozen=True, slots=True)
class GpsMeasurement:
    """GPS fix already projected to the local frame around home by the driver."""

    t_us: int
    position: np.ndarray  # (3,) m, world NWU relative to home
    velocity: np.ndarray  # (3,) m/s, world NWU


@dataclass(frozen=True, slots=True)
class BaroMeasurement:
    t_us: int
    altitude: float  # m above home (from pressure by the ISA, in the driver)


@dataclass(frozen=True, slots=True)
class MagMeasurement:
    t_us: int
    field: np.ndarray  # (3,) gauss, body FLU


@dataclass(frozen=True, slots=True)
class EncoderMeasurement:
    t_us: int
    angles: np.ndarray  # (2,) rad, ζ₁ ζ₂


Measurement = (
    ImuMeasurement
    | PoseMeasurement
    | GpsMeasurement
    | BaroMeasurement
    | MagMeasurement
    | EncoderMeasurement
)


# -- estimator output ---------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class VehicleState:
    """The estimate the controllers fly on (or truth + noise in the `paper` fidelity)."""

    t_us: int
    position: np.ndarray  # (3,) m, NWU
    velocity: np.ndarray  # (3,) m/s, NWU
    euler: np.ndarray  # (3,) rad, [φ θ ψ] Z-Y-X
    euler_rates: np.ndarray  # (3,) rad/s, Φ̇
    omega_body: np.ndarray  # (3,) rad/s, bias-corrected body rates
    joint_angles: np.ndarray  # (2,) rad
    joint_rates: np.ndarray  # (2,) rad/s
    healthy: bool = True
    flags: frozenset[str] = field(default_factory=frozenset)  # what is unhealthy, if anything


# -- setpoints and outputs ----------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class TrajectorySetpoint:
    """Position (and optionally its derivatives) for the outer loop; arm joint setpoints."""

    t_us: int
    position: np.ndarray  # (3,) m, NWU
    velocity: np.ndarray  # (3,) m/s (feed-forward; zeros if unknown)
    acceleration: np.ndarray  # (3,) m/s² (feed-forward; zeros if unknown)
    yaw: float  # rad, ψ*
    joint_angles: np.ndarray  # (2,) rad, ζ_d
    joint_rates: np.ndarray  # (2,) rad/s
    joint_accelerations: np.ndarray  # (2,) rad/s²
    # True when the sender gave a position and nothing of its derivatives (a step): the
    # firmware then shapes it into a limited trajectory (ams_fc.control.setpoint_shaping).
    position_only: bool = False
    # (3,) m/s³, NWU: the acceleration's rate along which ``at`` carries it (PX4's
    # trajectory_setpoint.jerk). MAVLink's setpoint has none: a stamped stream's is estimated
    # from its consecutive accelerations (ams_fc.gcs.jerk); zeros hold the acceleration.
    jerk: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def at(self, t_us: int) -> TrajectorySetpoint:
        """The setpoint carried forward to ``t_us`` along its own derivatives.

        A setpoint published at 50–100 Hz for a moving reference is stale by up to a period
        when a faster loop reads it; extrapolating with (ṙ, r̈, r⃛) removes that lag, which
        for a 0.3 m/s circle would otherwise be millimetres of tracking error. The joints
        are carried along (ζ̇_d, ζ̈_d): ``ARM_SP`` has no jerk either.
        """
        dt = (t_us - self.t_us) * 1e-6
        if dt == 0.0:
            return self
        position, velocity, acceleration = _carry_forward_jerk(
            self.position, self.velocity, self.acceleration, self.jerk, dt
        )
        joint_angles, joint_rates = carry_forward(
            self.joint_angles, self.joint_rates, self.joint_accelerations, dt
        )
        return TrajectorySetpoint(
            t_us=t_us,
            position=position,
            velocity=velocity,
            acceleration=acceleration,
            yaw=self.yaw,
            joint_angles=joint_angles,
            joint_rates=joint_rates,
            joint_accelerations=self.joint_accelerations,
            position_only=self.position_only,
            jerk=self.jerk,
        )

    def translation_references(self, t_us: int, ahead_us: int) -> tuple[np.ndarray, np.ndarray]:
        """r = [p, ṗ, p̈] (9,) of ``at(t_us)`` and of ``at(t_us).at(t_us + ahead_us)``, in one
        compiled call: the outer loop's reference now and one of its steps ahead."""
        return _translation_references(
            self.position, self.velocity, self.acceleration, self.jerk,
            (t_us - self.t_us) * 1e-6, ahead_us * 1e-6,
        )  # fmt: skip


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """Outer loop → inner loop: desired attitude and the collective force it needs."""

    t_us: int
    euler: np.ndarray  # (3,) rad, [φ_d θ_d ψ_d]
    force_world: np.ndarray  # (3,) N, u_MRAC (or the baseline's force command)
    thrust: float  # N, U₁
    # (3,) m/s², the translational acceleration the outer loop asks for (feed-forward of
    # the arm's reaction in the inner loop); zeros when the outer loop does not say
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) rad/s, Φ̇_d
    euler_accelerations: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s², Φ̈_d

    def euler_at(self, t_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Φ_d, Φ̇_d, Φ̈_d) at ``t_us``: the command as the outer loop shaped it, carried
        forward along its own derivatives between outer-loop updates."""
        dt = (t_us - self.t_us) * 1e-6
        euler, rates = carry_forward(self.euler, self.euler_rates, self.euler_accelerations, dt)
        return euler, rates, self.euler_accelerations


@dataclass(frozen=True, slots=True)
class WrenchSetpoint:
    """Inner loop → mixer: the paper's U₁…U₄ and the joint torques (eq. (18))."""

    t_us: int
    thrust: float  # U₁, N
    moments: np.ndarray  # (3,) [U₂ U₃ U₄], N m, body FLU
    joint_torques: np.ndarray  # (2,) N m


@dataclass(frozen=True, slots=True)
class ActuatorOutputs:
    """Mixer → output driver: rotor speeds and joint torques, plus saturation flags."""

    t_us: int
    rotor_speeds: np.ndarray  # (4,) rad/s, PX4 motor order
    joint_torques: np.ndarray  # (2,) N m
    saturated: bool = False
