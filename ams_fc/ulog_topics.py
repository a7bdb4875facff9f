"""The firmware's topics as ULog messages: formats and the values of each record.

Where a PX4 topic fits, the message is PX4's — its name, its field names, its frames
(NED world, FRD body), so Flight Review and PlotJuggler plot it as they plot PX4's:

* ``vehicle_local_position``  x y z vx vy vz heading, validity flags (from ``healthy``)
* ``vehicle_attitude``        q (w x y z), FRD → NED
* ``vehicle_angular_velocity`` xyz, rad/s FRD
* ``trajectory_setpoint``     position velocity acceleration jerk yaw (NED)

The rest has this project's own names and the firmware's frames (world NWU, body FLU,
topics.py), one field per topic field:

* ``ams_arm_state``         joint_angles joint_rates (the estimate)
* ``ams_arm_setpoint``      joint_angles joint_rates joint_accelerations (ζ_d …)
* ``ams_attitude_setpoint`` the outer loop's AttitudeSetpoint
* ``ams_wrench_setpoint``   U₁, [U₂ U₃ U₄], joint torques (eq. (18))
* ``ams_actuator_outputs``  rotor speeds (rad/s, PX4 motor order), joint torques, saturated
* ``ams_mrac_estimates``    K̂_x (6×3), K̂_r (9×3) row-major, D̂ (N, NWU) — the outer loop
* ``ams_inner_estimates``   θ̂ (THETA_NAMES order) and d̂ (5,) — the inner loop
* ``ams_commander``         armed, PX4 custom mode, failsafe active, on ground
* ``ams_plant_link``        the plant link's latency p50/p99 (µs) and sample count

Values are float32 in the file (PX4's choice for states); a value read back equals the
in-memory one rounded to float32.
"""

from __future__ import annotations

import numpy as np

from ams_common.rotations import quat_from_euler
from ams_fc.topics import (
    ActuatorOutputs,
    AttitudeSetpoint,
    TrajectorySetpoint,
    VehicleState,
    WrenchSetpoint,
)
from ams_fc.ulog import UlogFormat

__all__ = ["FORMATS", "TOPIC_FORMATS"]

_T = ("uint64_t", "timestamp", 0)


def _floats(*names_and_lengths: tuple[str, int]) -> tuple[tuple[str, str, int], ...]:
    return tuple(("float", name, n) for name, n in names_and_lengths)


VEHICLE_LOCAL_POSITION = UlogFormat(
    "vehicle_local_position",
    (
        _T,
        ("bool", "xy_valid", 0),
        ("bool", "z_valid", 0),
        ("bool", "v_xy_valid", 0),
        ("bool", "v_z_valid", 0),
        *_floats(("x", 0), ("y", 0), ("z", 0), ("vx", 0), ("vy", 0), ("vz", 0), ("heading", 0)),
    ),
)
VEHICLE_ATTITUDE = UlogFormat("vehicle_attitude", (_T, *_floats(("q", 4))))
VEHICLE_ANGULAR_VELOCITY = UlogFormat("vehicle_angular_velocity", (_T, *_floats(("xyz", 3))))
TRAJECTORY_SETPOINT = UlogFormat(
    "trajectory_setpoint",
    (
        _T,
        *_floats(("position", 3), ("velocity", 3), ("acceleration", 3), ("jerk", 3), ("yaw", 0)),
    ),
)
ARM_STATE = UlogFormat("ams_arm_state", (_T, *_floats(("joint_angles", 2), ("joint_rates", 2))))
ARM_SETPOINT = UlogFormat(
    "ams_arm_setpoint",
    (_T, *_floats(("joint_angles", 2), ("joint_rates", 2), ("joint_accelerations", 2))),
)
ATTITUDE_SETPOINT = UlogFormat(
    "ams_attitude_setpoint",
    (
        _T,
        *_floats(
            ("euler", 3),
            ("euler_rates", 3),
            ("euler_accelerations", 3),
            ("force_world", 3),
            ("thrust", 0),
            ("acceleration", 3),
        ),
    ),
)
WRENCH_SETPOINT = UlogFormat(
    "ams_wrench_setpoint", (_T, *_floats(("thrust", 0), ("moments", 3), ("joint_torques", 2)))
)
ACTUATOR_OUTPUTS = UlogFormat(
    "ams_actuator_outputs",
    (_T, *_floats(("rotor_speeds", 4), ("joint_torques", 2)), ("bool", "saturated", 0)),
)
MRAC_ESTIMATES = UlogFormat(
    "ams_mrac_estimates", (_T, *_floats(("K_x_hat", 18), ("K_r_hat", 27), ("D_hat", 3)))
)
INNER_ESTIMATES = UlogFormat("ams_inner_estimates", (_T, *_floats(("theta_hat", 8), ("d_hat", 5))))
COMMANDER = UlogFormat(
    "ams_commander",
    (
        _T,
        ("bool", "armed", 0),
        ("uint32_t", "custom_mode", 0),
        ("bool", "failsafe", 0),
        ("bool", "on_ground", 0),
    ),
)
PLANT_LINK = UlogFormat(
    "ams_plant_link",
    (
        _T,
        ("float", "latency_p50_us", 0),
        ("float", "latency_p99_us", 0),
        ("uint32_t", "samples", 0),
    ),
)

#: Every format, in the order of their message ids.
FORMATS = (
    VEHICLE_LOCAL_POSITION,
    VEHICLE_ATTITUDE,
    VEHICLE_ANGULAR_VELOCITY,
    ARM_STATE,
    TRAJECTORY_SETPOINT,
    ARM_SETPOINT,
    ATTITUDE_SETPOINT,
    WRENCH_SETPOINT,
    ACTUATOR_OUTPUTS,
    MRAC_ESTIMATES,
    INNER_ESTIMATES,
    COMMANDER,
    PLANT_LINK,
)


def _ned(v: np.ndarray) -> list[float]:
    """NWU → NED (and FLU → FRD): y and z change sign."""
    x, y, z = v.tolist()
    return [x, -y, -z]


def _quaternion_ned(euler: np.ndarray) -> list[float]:
    """The FRD → NED quaternion (w x y z) of the FLU → NWU Z-Y-X angles [φ θ ψ]: in NED the
    angles are [φ, −θ, −ψ] (mavlink_bridge.frames.euler_nwu_to_ned), in scalar math (this
    runs at 250 Hz)."""
    phi, theta, psi = euler.tolist()
    return list(quat_from_euler(phi, -theta, -psi))


def vehicle_state_records(s: VehicleState) -> list[tuple[UlogFormat, list]]:
    ok = s.healthy
    heading = -s.euler[2]  # ψ NWU → NED
    return [
        (VEHICLE_LOCAL_POSITION,
         [s.t_us, ok, ok, ok, ok, *_ned(s.position), *_ned(s.velocity), heading]),
        (VEHICLE_ATTITUDE, [s.t_us, *_quaternion_ned(s.euler)]),
        (VEHICLE_ANGULAR_VELOCITY, [s.t_us, *_ned(s.omega_body)]),
        (ARM_STATE, [s.t_us, *s.joint_angles.tolist(), *s.joint_rates.tolist()]),
    ]  # fmt: skip


def trajectory_setpoint_records(sp: TrajectorySetpoint) -> list[tuple[UlogFormat, list]]:
    return [
        (TRAJECTORY_SETPOINT,
         [sp.t_us, *_ned(sp.position), *_ned(sp.velocity), *_ned(sp.acceleration),
          *_ned(sp.jerk), -sp.yaw]),
        (ARM_SETPOINT, [sp.t_us, *sp.joint_angles.tolist(), *sp.joint_rates.tolist(),
                        *sp.joint_accelerations.tolist()]),
    ]  # fmt: skip


def attitude_setpoint_record(a: AttitudeSetpoint) -> list:
    return [a.t_us, *a.euler.tolist(), *a.euler_rates.tolist(),
            *a.euler_accelerations.tolist(), *a.force_world.tolist(), a.thrust,
            *a.acceleration.tolist()]  # fmt: skip


def wrench_setpoint_record(w: WrenchSetpoint) -> list:
    return [w.t_us, w.thrust, *w.moments.tolist(), *w.joint_torques.tolist()]


def actuator_outputs_record(o: ActuatorOutputs) -> list:
    return [o.t_us, *o.rotor_speeds.tolist(), *o.joint_torques.tolist(), o.saturated]


def mrac_estimates_record(
    t_us: int, K_x_hat: np.ndarray, K_r_hat: np.ndarray, D_hat: np.ndarray
) -> list:
    """K̂_x (6, 3), K̂_r (9, 3) row-major (paper convention u = K̂_xᵀ X + …), D̂ (3,) N."""
    return [t_us, *K_x_hat.ravel().tolist(), *K_r_hat.ravel().tolist(), *D_hat.tolist()]


def inner_estimates_record(t_us: int, theta_hat: np.ndarray, d_hat: np.ndarray) -> list:
    return [t_us, *theta_hat.tolist(), *d_hat.tolist()]


#: The topic of ``Firmware.topics`` each publication-driven record comes from.
TOPIC_FORMATS = {
    "vehicle_state": (VEHICLE_LOCAL_POSITION, VEHICLE_ATTITUDE, VEHICLE_ANGULAR_VELOCITY,
                      ARM_STATE),
    "trajectory_setpoint": (TRAJECTORY_SETPOINT, ARM_SETPOINT),
    "attitude_setpoint": (ATTITUDE_SETPOINT, MRAC_ESTIMATES),
    "wrench_setpoint": (WRENCH_SETPOINT, INNER_ESTIMATES),
    "actuator_outputs": (ACTUATOR_OUTPUTS,),
}  # fmt: skip
