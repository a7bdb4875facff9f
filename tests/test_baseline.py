"""The baseline cascaded PID: closed-form checks, anti-windup, gravity, a closed loop.

Pure firmware tests (no plant). Expectations are worked out by hand from the vehicle's
numbers; the closed loop runs on a few lines of rigid-body model written here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from ams_common.rotations import rotation
from ams_common.vehicle import VehicleParams
from ams_fc.control.baseline import (
    BaselineAttitudeController,
    BaselineConfig,
    BaselinePositionController,
    PositionLoopConfig,
    attitude_error,
    desired_tilt,
)
from ams_fc.topics import AttitudeSetpoint, TrajectorySetpoint, VehicleState

V = VehicleParams()
M_TOTAL = V.total_mass
G = V.g
CONFIG = BaselineConfig()
DT_OUTER, DT_INNER = 0.01, 0.002


def state(
    position=(0.0, 0.0, 2.0),
    velocity=(0.0, 0.0, 0.0),
    euler=(0.0, 0.0, 0.0),
    omega=(0.0, 0.0, 0.0),
    zeta=(0.0, 0.0),
    zeta_rates=(0.0, 0.0),
) -> VehicleState:
    a = np.asarray
    return VehicleState(
        t_us=0, position=a(position, float), velocity=a(velocity, float), euler=a(euler, float),
        euler_rates=np.zeros(3), omega_body=a(omega, float), joint_angles=a(zeta, float),
        joint_rates=a(zeta_rates, float),
    )  # fmt: skip


def setpoint(
    position=(0.0, 0.0, 2.0),
    yaw=0.0,
    zeta=(0.0, 0.0),
    velocity=(0.0, 0.0, 0.0),
    acceleration=(0.0, 0.0, 0.0),
) -> TrajectorySetpoint:
    return TrajectorySetpoint(
        t_us=0, position=np.array(position, float), velocity=np.array(velocity, float),
        acceleration=np.array(acceleration, float), yaw=yaw, joint_angles=np.array(zeta, float),
        joint_rates=np.zeros(2), joint_accelerations=np.zeros(2),
    )  # fmt: skip


def turn(rotation_vector: np.ndarray) -> np.ndarray:
    """exp([v]×): the rotation by |v| about v (Rodrigues)."""
    angle = np.linalg.norm(rotation_vector)
    if angle == 0.0:
        return np.eye(3)
    x, y, z = rotation_vector / angle
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K


def level_attitude_setpoint(euler=(0.0, 0.0, 0.0)) -> AttitudeSetpoint:
    return AttitudeSetpoint(0, np.array(euler), np.array([0.0, 0.0, M_TOTAL * G]), M_TOTAL * G)


# By hand, arm hanging straight down from r₀ = (0, 0, −0.05): the link COMs sit at
# z = r₀z − L₁/2 and z = r₀z − L₁ − L₂/2 below the body COM, on the z axis. Each thin rod
# adds I_i + m_i z_i² about the body's x and y axes and (I_axial = 0) nothing about z.
Z1 = V.arm_base[2] - V.L1 / 2
Z2 = V.arm_base[2] - V.L1 - V.L2 / 2
I_HANGING = np.diag(
    [
        V.I_b[0] + V.I1 + V.I2 + V.m1 * Z1**2 + V.m2 * Z2**2,
        V.I_b[1] + V.I1 + V.I2 + V.m1 * Z1**2 + V.m2 * Z2**2,
        V.I_b[2],
    ]
)


# --- closed-form checks ----------------------------------------------------------------------
def test_hover_with_zero_error_asks_for_the_weight_and_no_moment():
    att_sp = BaselinePositionController(V).update(state(), setpoint(), DT_OUTER)
    assert att_sp.thrust == pytest.approx(M_TOTAL * G, rel=1e-14)
    np.testing.assert_allclose(att_sp.force_world, [0, 0, M_TOTAL * G], rtol=1e-14)
    np.testing.assert_allclose(att_sp.euler, 0.0, atol=1e-15)
    wrench = BaselineAttitudeController(V).update(state(), att_sp, setpoint(), DT_INNER)
    assert wrench.thrust == pytest.approx(M_TOTAL * G, rel=1e-14)
    np.testing.assert_allclose(wrench.moments, 0.0, atol=1e-15)
    np.testing.assert_allclose(wrench.joint_torques, 0.0, atol=1e-15)  # hanging: no gravity


@pytest.mark.parametrize(
    ("yaw", "yaw_d", "sign"),
    [(0.0, 0.2, +1), (0.0, -0.2, -1), (3.0, -3.0, +1), (-3.0, 3.0, -1)],
    ids=["left", "right", "left-across-pi", "right-across-pi"],
)
def test_a_pure_yaw_error_gives_a_pure_yaw_moment_the_short_way(yaw, yaw_d, sign):
    # ψ grows counter-clockwise seen from above (about +z up): a setpoint to the left of
    # the heading needs +M_z. Across ±π the short way is the other side of the number line.
    controller = BaselineAttitudeController(V)
    wrench = controller.update(
        state(euler=(0, 0, yaw)), level_attitude_setpoint((0, 0, yaw_d)), setpoint(), DT_INNER
    )
    mx, my, mz = wrench.moments
    assert sign * mz > 0.0
    assert abs(mx) < 1e-12 * abs(mz) and abs(my) < 1e-12 * abs(mz)


def test_a_position_error_north_pitches_the_nose_down():
    # +θ rotates about +y_B (left): the nose (+x_B) goes down and R e₃ = (sin θ, 0, cos θ)
    # tips the thrust north. So a target 1 m north must ask for θ_d > 0, φ_d = 0.
    att_sp = BaselinePositionController(V).update(state(), setpoint((1.0, 0.0, 2.0)), DT_OUTER)
    phi_d, theta_d, psi_d = att_sp.euler
    assert theta_d > 0.0
    assert phi_d == pytest.approx(0.0, abs=1e-15) and psi_d == 0.0
    assert att_sp.force_world[0] > 0.0
    body_x = rotation(*att_sp.euler)[:, 0]
    assert body_x[2] < 0.0  # the nose points below the horizon


def test_a_position_error_west_rolls_right_side_up():
    # +φ about +x_B lifts the left (+y_B) side and tips the thrust to the right (east):
    # R e₃ = (0, −sin φ, cos φ). A target to the west (+y) needs φ_d < 0.
    att_sp = BaselinePositionController(V).update(state(), setpoint((0.0, 1.0, 2.0)), DT_OUTER)
    assert att_sp.euler[0] < 0.0
    assert att_sp.euler[1] == pytest.approx(0.0, abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    force=st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(1.0, 60.0)),
    yaw=st.floats(-math.pi, math.pi),
)
def test_desired_tilt_points_the_body_z_axis_exactly_along_the_force(force, yaw):
    f = np.array(force)
    phi, theta = desired_tilt(f, yaw)
    R = rotation(phi, theta, yaw)
    np.testing.assert_allclose(R[:, 2], f / np.linalg.norm(f), atol=1e-12)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-9)  # heading kept


def test_the_tilt_limit_keeps_the_lift_and_cuts_the_horizontal_force():
    att_sp = BaselinePositionController(V).update(state(), setpoint((50.0, -50.0, 2.0)), DT_OUTER)
    f = att_sp.force_world
    tilt = math.atan2(math.hypot(f[0], f[1]), f[2])
    assert tilt == pytest.approx(CONFIG.position.tilt_max, abs=1e-12)
    assert f[0] == pytest.approx(-f[1])  # direction of travel kept
    z = rotation(*att_sp.euler)[:, 2]
    assert math.acos(z[2]) == pytest.approx(CONFIG.position.tilt_max, abs=1e-9)


def test_thrust_is_the_force_along_the_current_body_z_axis():
    euler = (0.1, -0.2, 0.3)
    att_sp = BaselinePositionController(V).update(state(euler=euler), setpoint(), DT_OUTER)
    expected = M_TOTAL * G * rotation(*euler)[2, 2]  # f = m g e₃ projected on R e₃
    assert att_sp.thrust == pytest.approx(expected, rel=1e-12)


def test_moments_use_the_arm_locked_inertia_and_the_gyroscopic_term():
    # No attitude error: the rate setpoint is zero, the first call has no D (no previous
    # sample) and no integral yet, so α = −K_p ω and M = Î α + ω × Î ω.
    omega = np.array([0.3, -0.2, 0.3])  # inside every output limit
    wrench = BaselineAttitudeController(V).update(
        state(omega=omega), level_attitude_setpoint(), setpoint(), DT_INNER
    )
    alpha = -np.array(CONFIG.attitude.rate.p) * omega
    expected = I_HANGING @ alpha + np.cross(omega, I_HANGING @ omega)
    np.testing.assert_allclose(wrench.moments, expected, rtol=1e-12)


def test_attitude_error_is_the_rotation_vector_for_small_errors():
    # About a single body axis from level, the error is that axis times 2 sin(angle/2).
    for axis in range(3):
        euler_d = np.zeros(3)
        euler_d[axis] = 0.05
        expected = np.zeros(3)
        expected[axis] = 2 * math.sin(0.025)
        np.testing.assert_allclose(attitude_error(np.zeros(3), euler_d), expected, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    euler=st.tuples(st.floats(-3.1, 3.1), st.floats(-1.4, 1.4), st.floats(-3.1, 3.1)),
    euler_d=st.tuples(st.floats(-3.1, 3.1), st.floats(-1.4, 1.4), st.floats(-3.1, 3.1)),
)
def test_attitude_error_is_the_body_frame_rotation_to_the_setpoint(euler, euler_d):
    # e = 2 sin(a/2) n: turning the body by a about n (in B) must land on the setpoint.
    e = attitude_error(np.array(euler), np.array(euler_d))
    size = np.linalg.norm(e)
    assume(size > 1e-6)
    angle = 2 * math.asin(min(size / 2, 1.0))
    np.testing.assert_allclose(
        rotation(*euler) @ turn(e / size * angle), rotation(*euler_d), atol=1e-7
    )
    assert angle <= math.pi + 1e-12  # the short way round


# --- integrators -------------------------------------------------------------------------
def test_velocity_integrator_is_bounded_and_stops_while_the_output_is_saturated():
    gains = CONFIG.position.velocity
    # A small steady velocity error: unsaturated, so the integrator runs into its limit.
    controller = BaselinePositionController(V)
    slow = state(velocity=(-0.1, -0.1, -0.1))
    for _ in range(2000):  # 20 s
        controller.update(slow, setpoint(), DT_OUTER)
    integral = controller.velocity_integral
    assert np.all(np.abs(integral) <= np.array(gains.i_limit) + 1e-12)
    assert integral[0] == pytest.approx(gains.i_limit[0])
    # z: K_p·0.1 + integral reaches the 5 m/s² output limit before the integral limit, and
    # there it stops growing (conditional integration).
    assert integral[2] == pytest.approx(gains.out_limit[2] - gains.p[2] * 0.1, abs=0.1)
    # A large error saturates the output at once: the integrator never starts.
    controller.reset()
    for _ in range(2000):
        controller.update(state(velocity=(-4.0, 4.0, -4.0)), setpoint(), DT_OUTER)
    np.testing.assert_array_equal(controller.velocity_integral, 0.0)


def test_rate_integrator_is_bounded_and_reset_clears_it():
    controller = BaselineAttitudeController(V)
    spinning = state(omega=(0.2, -0.2, 0.2))  # a small steady rate error, unsaturated
    for _ in range(5000):  # 10 s
        controller.update(spinning, level_attitude_setpoint(), setpoint(), DT_INNER)
    limit = np.array(CONFIG.attitude.rate.i_limit)
    np.testing.assert_allclose(np.abs(controller.rate_integral), limit, rtol=1e-12)
    controller.reset()
    np.testing.assert_array_equal(controller.rate_integral, 0.0)


# --- arm joints ------------------------------------------------------------------------------
def hand_joint_gravity(zeta1: float, zeta2: float, theta: float = 0.0) -> np.ndarray:
    """∂U/∂ζ for U = g Σ m z, body pitched by θ (φ = 0).

    Link i points along (sin a_i, 0, −cos a_i) in B (a₁ = ζ₁, a₂ = ζ₁ + ζ₂); pitching the
    body by θ turns that into a world height −cos(a_i − θ). So z₁ = … − (L₁/2) cos(ζ₁ − θ),
    z₂ = … − L₁ cos(ζ₁ − θ) − (L₂/2) cos(ζ₁ + ζ₂ − θ), and the torque that holds the arm
    is +∂U/∂ζ. (The gravity torque *on* joint 1 is its negative: a link swung forward,
    ζ₁ > 0, is pulled back down.)
    """
    s1, s12 = math.sin(zeta1 - theta), math.sin(zeta1 + zeta2 - theta)
    tau2 = G * V.m2 * V.L2 / 2 * s12
    tau1 = G * (V.m1 * V.L1 / 2 + V.m2 * V.L1) * s1 + tau2
    return np.array([tau1, tau2])


@pytest.mark.parametrize(
    ("zeta", "theta"),
    [((0.3, 0.0), 0.0), ((1.0, -0.5), 0.0), ((-0.7, 1.2), 0.0), ((math.pi / 2, 0.0), 0.0),
     ((0.4, 0.3), 0.25), ((0.0, 0.0), -0.3)],
)  # fmt: skip
def test_gravity_compensation_equals_the_hand_computed_arm_gravity(zeta, theta):
    # At the setpoint, at rest: the PD terms vanish and only the gravity term is left.
    wrench = BaselineAttitudeController(V).update(
        state(zeta=zeta, euler=(0.0, theta, 0.0)),
        level_attitude_setpoint((0.0, theta, 0.0)),
        setpoint(zeta=zeta),
        DT_INNER,
    )
    np.testing.assert_allclose(wrench.joint_torques, hand_joint_gravity(*zeta, theta), atol=1e-12)


def test_the_joint_loop_puts_both_arm_modes_at_5_hz_critically_damped():
    """τ = M̂_ζζ (K_p e + K_d ė) + G: with the hand-computed inertia of the hanging arm the
    closed loop is ë = −K_p e − K_d ė on each joint, s² + 2ω s + ω² at ω = 2π · 5 Hz."""
    # Joint 1 swings both links (link 2's COM at L₁ + L₂/2 when straight), joint 2 only
    # link 2; each a rod I_i about its COM plus m d² (parallel axes); the coupling is link
    # 2's inertia about joint 2 plus m₂ L₁ (L₂/2) from the elbow's offset.
    j1 = V.I1 + V.m1 * (V.L1 / 2) ** 2 + V.I2 + V.m2 * (V.L1 + V.L2 / 2) ** 2
    j2 = V.I2 + V.m2 * (V.L2 / 2) ** 2
    j12 = j2 + V.m2 * V.L1 * V.L2 / 2
    M = np.array([[j1, j12], [j12, j2]])
    w = 2 * math.pi * 5.0
    controller = BaselineAttitudeController(V)
    assert controller.joint_kp == pytest.approx(w**2, rel=1e-12)
    assert controller.joint_kd == pytest.approx(2 * w, rel=1e-12)
    error = np.array([0.01, -0.02])  # rad, at rest
    wrench = controller.update(state(), level_attitude_setpoint(), setpoint(zeta=error), DT_INNER)
    expected = M @ (w**2 * error) + hand_joint_gravity(0.0, 0.0, 0.0)
    np.testing.assert_allclose(wrench.joint_torques, expected, rtol=1e-9, atol=1e-12)


def test_joint_torques_are_clipped_to_the_actuator_limit():
    # Far from the setpoint both joints ask for more than the limit: 3 rad of joint 1 pulls
    # joint 2 forward too (the arm's inertia couples them), more than −1 rad holds it back.
    wrench = BaselineAttitudeController(V).update(
        state(), level_attitude_setpoint(), setpoint(zeta=(3.0, -1.0)), DT_INNER
    )
    np.testing.assert_allclose(wrench.joint_torques, [V.joint_torque_limit, V.joint_torque_limit])


# --- bad input -------------------------------------------------------------------------------
def test_bad_input_is_refused_by_name():
    pos, att = BaselinePositionController(V), BaselineAttitudeController(V)
    with pytest.raises(ValueError, match=r"^setpoint: "):
        pos.update(state(), setpoint((math.nan, 0.0, 2.0)), DT_OUTER)
    with pytest.raises(ValueError, match=r"^state: "):
        pos.update(state(velocity=(0.0, math.inf, 0.0)), setpoint(), DT_OUTER)
    with pytest.raises(ValueError, match=r"^dt: "):
        pos.update(state(), setpoint(), 0.0)
    with pytest.raises(ValueError, match=r"^attitude setpoint: "):
        att.update(state(), level_attitude_setpoint((0.0, math.nan, 0.0)), setpoint(), DT_INNER)
    with pytest.raises(ValueError, match=r"^p: "):
        dataclasses.replace(CONFIG.attitude.rate, p=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match=r"^tilt_max: "):
        PositionLoopConfig(tilt_max=2.0)


# --- closed loop -----------------------------------------------------------------------------
def fly_step(target: np.ndarray, nominal: VehicleParams, duration: float = 5.0) -> np.ndarray:
    """Position trace (n, 3) of a 1 kHz rigid-body flight under the baseline.

    The model, not the project's plant: a point mass m carried by U₁ along R e₃, a rigid
    body with the arm locked hanging (I_HANGING), the wrench reaching the body through the
    20 ms first-order lag of the motors; semi-implicit Euler, R advanced by Rodrigues.
    The controllers run at 100 Hz and 500 Hz on their *nominal* vehicle.
    """
    pos_ctl = BaselinePositionController(nominal)
    att_ctl = BaselineAttitudeController(nominal)
    sp = setpoint(position=target)
    dt, lag = 1e-3, 1.0 - math.exp(-1e-3 / V.rotors.tau_motor)
    p, v, R, w = np.array([0.0, 0.0, 2.0]), np.zeros(3), np.eye(3), np.zeros(3)
    applied = np.array([M_TOTAL * G, 0.0, 0.0, 0.0])  # hovering at t = 0
    inertia_inv = np.linalg.inv(I_HANGING)
    trace = []
    for k in range(round(duration / dt)):
        euler = (math.atan2(R[2, 1], R[2, 2]), -math.asin(R[2, 0]), math.atan2(R[1, 0], R[0, 0]))
        now = state(position=p, velocity=v, euler=euler, omega=w)
        if k % 10 == 0:
            att_sp = pos_ctl.update(now, sp, DT_OUTER)
        if k % 2 == 0:
            wrench = att_ctl.update(now, att_sp, sp, DT_INNER)
            command = np.array([wrench.thrust, *wrench.moments])
        applied += lag * (command - applied)
        v = v + dt * (R[:, 2] * applied[0] / M_TOTAL - G * np.array([0.0, 0.0, 1.0]))
        p = p + dt * v
        w = w + dt * inertia_inv @ (applied[1:4] - np.cross(w, I_HANGING @ w))
        R = R @ turn(w * dt)
        trace.append(p.copy())
    return np.array(trace)


@pytest.mark.sitl  # nine 5 s flights of the hand-written model (tests/conftest.py)
@pytest.mark.parametrize("mass_error", [0.0, 0.2, -0.2])
@pytest.mark.parametrize("axis", [0, 1, 2], ids=["north", "west", "up"])
def test_a_1_m_step_settles_within_5_s_without_much_overshoot(axis, mass_error):
    start = np.array([0.0, 0.0, 2.0])
    target = start.copy()
    target[axis] += 1.0
    trace = fly_step(target, V.with_mass_error(mass_error))
    along = trace[:, axis] - start[axis]
    assert along.max() < 1.2  # overshoot below 20 %
    last_second = trace[-1000:]
    assert np.all(np.abs(last_second - target) < 0.05)  # settled within 5 % by t = 4 s
    off_axis = np.delete(trace - target, axis, axis=1)
    assert np.abs(off_axis).max() < 0.05  # and straight there
