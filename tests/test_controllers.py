"""The paper's controllers tied to their equations: MRAC design, adaptive laws, regressor,
command filter, attitude inversion and the input transform (issue: must-show (e))."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.vehicle import VehicleParams
from ams_fc.control.adaptive_laws import e_modification_step
from ams_fc.control.command_filter import CommandFilter, CommandFilterConfig
from ams_fc.control.inner_adaptive import InnerLoopConfig, NonlinearAdaptiveController
from ams_fc.control.input_transform import body_moments, collective_thrust, limit_force
from ams_fc.control.mrac import (
    MracConfig,
    MracController,
    MracDesign,
    desired_attitude,
    first_order_hold,
)
from ams_fc.control.regressor import regressor, theta_of
from sim_plant import dynamics

VEHICLE = VehicleParams(I_axial=2e-5)  # a non-zero axial inertia exercises every column
MASS = 2.4


# -- MRAC design (eqs. (22)–(27), (32)) -------------------------------------------------
def test_lqr_and_lyapunov_residuals():
    config = MracConfig()
    d = MracDesign.build(MASS, config)
    Q, R = np.diag(config.Q_lqr), np.diag(config.R_lqr)
    # K_xᵀ = −R⁻¹ G_nᵀ P_are  ⇒  P_are = −(G_nᵀ)⁺ R K_xᵀ is awkward; check optimality instead:
    # the closed loop of the LQR gain satisfies the Riccati equation through its P.
    from scipy.linalg import solve_continuous_are

    P_are = solve_continuous_are(d.F, d.G_n, Q, R)
    residual = d.F.T @ P_are + P_are @ d.F - P_are @ d.G_n @ np.linalg.solve(R, d.G_n.T) @ P_are + Q
    assert np.abs(residual).max() < 1e-8 * np.abs(Q).max()
    np.testing.assert_allclose(d.K_x.T, -np.linalg.solve(R, d.G_n.T @ P_are), rtol=1e-12)
    assert np.all(np.linalg.eigvals(d.F_m).real < 0)
    lyap = d.F_m.T @ d.P + d.P @ d.F_m + np.diag(config.Q_lyap)
    assert np.abs(lyap).max() < 1e-9
    np.testing.assert_allclose(d.P, d.P.T, atol=1e-12)
    assert np.linalg.eigvalsh(d.P).min() > 0


def test_reference_gain_is_eq_27_and_makes_the_trajectory_a_model_solution():
    d = MracDesign.build(MASS, MracConfig())
    eq27 = -np.linalg.inv(d.H @ np.linalg.solve(d.F_m, d.G_n))
    np.testing.assert_allclose(d.K_r[0:3].T, eq27, rtol=1e-10)
    # For constant r the model settles on it (eq. (25)).
    r = np.array([1.0, -2.0, 3.0])
    X_ss = -np.linalg.solve(d.F_m, d.G_m @ np.concatenate([r, np.zeros(6)]))
    np.testing.assert_allclose(d.H @ X_ss, r, atol=1e-12)
    # Any trajectory with its derivatives is an exact solution: F_m X_r + G_m r = Ẋ_r.
    rng = np.random.default_rng(0)
    p, v, a = rng.normal(size=(3, 3))
    np.testing.assert_allclose(
        d.F_m @ np.concatenate([p, v]) + d.G_m @ np.concatenate([p, v, a]),
        np.concatenate([v, a]),
        atol=1e-12,
    )


def test_e_modification_scalar_case_has_the_known_solution():
    """θ̇ = −γ (g + σ|e|(θ − a)) with constant g, e: θ → a − g/(σ|e|) exponentially at
    rate γσ|e|; the Euler step reproduces (1 − γσ|e|dt)ⁿ exactly and the ODE to O(dt)."""
    gamma, sigma, e, g, anchor, theta0, dt = 2.0, 0.5, 0.4, 0.3, 1.0, 5.0, 1e-4
    theta_ss = anchor - g / (sigma * e)
    theta = theta0
    n = 20000
    for _ in range(n):
        theta = e_modification_step(theta, g, e, gamma, sigma, anchor, dt)
    lam = gamma * sigma * e
    assert theta == pytest.approx(theta_ss + (theta0 - theta_ss) * (1 - lam * dt) ** n, rel=1e-10)
    assert theta == pytest.approx(theta_ss + (theta0 - theta_ss) * np.exp(-lam * n * dt), rel=1e-4)
    # With no error the law stands still: the leakage vanishes with e (not σ-modification).
    assert e_modification_step(theta0, 0.0, 0.0, gamma, sigma, anchor, dt) == theta0


def test_adaptive_estimates_stay_bounded_under_persistent_excitation():
    """A large, persistent, adversarial error cannot push the estimates out of their box."""
    mrac = MracController(MASS, 9.81, 0.01, MracConfig(Gamma_x=1e3, Gamma_r=1e3, Gamma_d=1e4))
    d = mrac.design
    rng = np.random.default_rng(1)
    for k in range(3000):
        X = rng.normal(0.0, 5.0, 6) + 10.0 * np.sin(0.01 * k)
        out = mrac.update(X, rng.normal(0.0, 5.0, 9), 0.0)
        assert np.isfinite(out.force).all()
    radius = mrac.config.gain_radius * (np.abs(d.K_x) + mrac.config.gain_floor)
    assert np.all(np.abs(mrac.K_x_hat - d.K_x) <= radius + 1e-12)
    assert np.all(np.abs(mrac.D_hat - [0, 0, MASS * 9.81]) <= mrac.config.disturbance_max + 1e-12)


def test_mrac_hover_equilibrium_and_gravity_sign():
    """At the reference and at rest, u = D̂ = m_n g e₃ (z up: thrust up, errata 5)."""
    mrac = MracController(MASS, 9.81, 0.01)
    X = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    out = mrac.update(X, np.concatenate([X[0:3], np.zeros(6)]), 0.0)
    np.testing.assert_allclose(out.force, [0.0, 0.0, MASS * 9.81], atol=1e-9)
    np.testing.assert_allclose(out.euler_d, 0.0, atol=1e-12)


def test_first_order_hold_is_the_exact_response_to_a_ramp_input():
    """Against an independent integration (scipy's RK45 at tight tolerance) of ẋ = F x + G r(s)
    with r going linearly from r₀ to r₁ over the step."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(4)
    F = rng.normal(size=(4, 4)) - 3.0 * np.eye(4)
    G = rng.normal(size=(4, 2))
    x0, r0, r1, dt = rng.normal(size=4), rng.normal(size=2), rng.normal(size=2), 0.05
    A_d, B_d, B_d1 = first_order_hold(F, G, dt)
    sol = solve_ivp(lambda s, x: F @ x + G @ (r0 + (r1 - r0) * s / dt), (0.0, dt), x0,
                    rtol=1e-12, atol=1e-13)  # fmt: skip
    np.testing.assert_allclose(A_d @ x0 + B_d @ r0 + B_d1 @ (r1 - r0), sol.y[:, -1], atol=1e-10)


def test_the_reference_model_follows_a_moving_reference_without_lag():
    """r = [p, ṗ, p̈] of a 0.3 m/s ramp is an exact solution of the reference model (K_r's
    columns); propagated toward r one step ahead, X_m stays on it, while a reference held
    over each 10 ms step leaves X_m behind by half a step (the 1.5 mm it cost scenario I)."""
    v, dt = np.array([0.3, 0.0, -0.3]), 0.01

    def ramp(k: int) -> np.ndarray:
        return np.concatenate([v * k * dt, v, np.zeros(3)])

    lags = {}
    for hold in ("first_order", "zero_order"):
        mrac = MracController(MASS, 9.81, dt)
        for k in range(300):
            r_next = ramp(k + 1) if hold == "first_order" else None
            mrac.update(ramp(k)[0:6], ramp(k), 0.0, adapt=False, r_next=r_next)
        lags[hold] = np.abs(mrac.X_m[0:3] - ramp(300)[0:3]).max()
    assert lags["first_order"] < 1e-6
    assert lags["zero_order"] == pytest.approx(0.3 * dt / 2, rel=0.1)


# -- desired attitude (eq. (33), errata 7) -----------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, 2, elements=st.floats(-10, 10)),
    st.floats(5.0, 60.0),
    st.floats(-np.pi, np.pi),
)
def test_exact_inversion_points_the_thrust_along_u(horizontal, vertical, yaw):
    u = np.array([horizontal[0], horizontal[1], vertical])
    phi, theta, psi = desired_attitude(u, yaw, "exact", max_tilt=np.pi / 2)
    b3 = rotation(phi, theta, psi)[:, 2]
    np.testing.assert_allclose(b3, u / np.linalg.norm(u), atol=1e-12)


def test_small_angle_formula_agrees_for_small_tilts():
    u = np.array([0.3, -0.2, 29.0])
    for yaw in (0.0, 0.7, -2.0):
        exact = desired_attitude(u, yaw, "exact", 1.0)
        small = desired_attitude(u, yaw, "small_angle", 1.0)
        np.testing.assert_allclose(small, exact, atol=1e-4)
    # and its sign convention: a force north (+x) at ψ = 0 needs a positive pitch
    assert desired_attitude(np.array([1.0, 0.0, 29.0]), 0.0, "small_angle", 1.0)[1] > 0


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, 3, elements=st.floats(-60, 60)), st.floats(0.1, 1.4))
def test_the_limited_force_lifts_and_keeps_within_the_tilt_limit(u, tilt_max):
    """Vertical first: the lift never below the floor, the tilt never beyond the limit, the
    horizontal direction kept, and a force inside both limits left as it is."""
    min_lift = 2.4
    f = limit_force(u, min_lift, tilt_max)
    assert f[2] == max(u[2], min_lift)
    assert np.hypot(f[0], f[1]) <= f[2] * np.tan(tilt_max) * (1 + 1e-12)
    assert np.hypot(f[0], f[1]) <= np.hypot(u[0], u[1]) * (1 + 1e-12)
    # same direction: the horizontal parts' cross product vanishes
    assert f[0] * u[1] - f[1] * u[0] == pytest.approx(0.0, abs=1e-9)
    if u[2] >= min_lift and np.hypot(u[0], u[1]) <= u[2] * np.tan(tilt_max):
        np.testing.assert_array_equal(f, u)


def test_a_force_pulling_down_commands_a_level_attitude_not_the_tilt_limit():
    """A stiff vertical loop whose descent the ground stopped asks u_z < 0; its direction
    points below the horizon, which a clip at the tilt limit turned into ±35° flipping with
    the horizontal noise (the touchdown that threw the arm). The floored lift keeps the
    attitude the small horizontal force asks for."""
    mrac = MracController(MASS, 9.81, 0.01)
    X = np.array([0.0, 0.0, 0.40, 0.0, 0.0, 0.0])
    r = np.array([0.001, 0.0, 0.15, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0])  # reference 25 cm below
    out = mrac.update(X, r, 0.0)
    assert out.force[2] == pytest.approx(0.1 * MASS * 9.81)  # MRAC_MIN_LIFT of the weight
    assert out.euler_d[1] == pytest.approx(np.arctan2(out.force[0], out.force[2]))
    assert np.degrees(np.abs(out.euler_d[0:2])).max() < 5.0  # 1 mm asks for 2°, not 35°
    unlimited = np.arctan2(out.force[0], -1.0)  # what the raw u (pulling down) would point
    assert abs(unlimited) > np.radians(90.0)


# -- input transform (eq. (18), errata 4) ------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(
    arrays(np.float64, 3, elements=st.floats(-1.2, 1.2)),
    arrays(np.float64, 3, elements=st.floats(-5, 5)),
)
def test_body_moments_invert_the_virtual_power_map(euler, tau_phi):
    q = np.zeros(8)
    q[3:6] = euler
    M_B = body_moments(tau_phi, euler)
    np.testing.assert_allclose(dynamics.body_moment_to_tau(q, M_B), tau_phi, atol=1e-9)


def test_collective_thrust_gives_the_vertical_force():
    euler = np.array([0.2, -0.1, 0.5])
    U1 = collective_thrust(np.array([0.0, 0.0, 30.0]), euler, 0.5)
    assert (rotation(*euler)[:, 2] * U1)[2] == pytest.approx(30.0)


# -- the exact regressor (errata 8) ---------------------------------------------------------
angles = arrays(np.float64, 5, elements=st.floats(-1.4, 1.4))
rates = arrays(np.float64, 5, elements=st.floats(-5, 5))


@settings(max_examples=200, deadline=None)
@given(angles, rates, rates, rates)
def test_regressor_identity_on_random_states(alpha, alpha_dot, v_r, a_r):
    """Y'(α, α̇, α̇_r, α̈_r) θ == M(α) α̈_r + C(α, α̇) α̇_r + G(α), against the plant's model
    (Christoffel C by complex step), to rounding."""
    q, qd = np.zeros(8), np.zeros(8)
    q[3:8], qd[3:8] = alpha, alpha_dot
    Y = regressor(alpha, alpha_dot, v_r, a_r, np.zeros(3), rb.pack(VEHICLE))
    M = dynamics.mass_matrix(q, VEHICLE)[3:8, 3:8]
    C = dynamics.coriolis_matrix(q, qd, VEHICLE)[3:8, 3:8]
    G = dynamics.gravity_vector(q, VEHICLE)[3:8]
    expected = M @ a_r + C @ v_r + G
    np.testing.assert_allclose(
        Y @ theta_of(VEHICLE), expected, atol=1e-12 * max(1, np.abs(expected).max())
    )


@settings(max_examples=50, deadline=None)
@given(angles, rates, arrays(np.float64, 3, elements=st.floats(-5, 5)),
       arrays(np.float64, 3, elements=st.floats(-5, 5)), rates)  # fmt: skip
def test_regressor_with_body_acceleration_is_the_full_models_alpha_rows(
    alpha, alpha_dot, p_dot, p_ddot, alpha_ddot
):
    """With p̈, Y' θ equals the α-rows of the full 8-DOF model for any ṗ."""
    q, qd, qdd = np.zeros(8), np.zeros(8), np.zeros(8)
    q[3:8], qd[0:3], qd[3:8], qdd[0:3], qdd[3:8] = alpha, p_dot, alpha_dot, p_ddot, alpha_ddot
    Y = regressor(alpha, alpha_dot, alpha_dot, alpha_ddot, p_ddot, rb.pack(VEHICLE))
    full = dynamics.mass_matrix(q, VEHICLE) @ qdd + dynamics.bias(q, qd, VEHICLE)
    np.testing.assert_allclose(
        Y @ theta_of(VEHICLE), full[3:8], atol=1e-11 * max(1, np.abs(full).max())
    )


def test_the_papers_five_inertias_alone_are_not_enough():
    """Errata 8: the masses' columns are not zero, so [Ixx Iyy Izz I1 I2] cannot be exact."""
    rng = np.random.default_rng(2)
    alpha, alpha_dot, v_r, a_r = rng.normal(size=(4, 5))
    Y = regressor(alpha, alpha_dot, v_r, a_r, np.zeros(3), rb.pack(VEHICLE))
    assert np.abs(Y[:, 6:8]).max() > 1e-3


def test_inner_loop_converges_on_the_exact_5dof_model_and_estimates_stay_in_the_box():
    """Closed loop on the plant's own 5-DOF dynamics (body position held), from an error."""
    nominal = VEHICLE.with_mass_error(0.2)
    law = NonlinearAdaptiveController(nominal, InnerLoopConfig())
    q, qd = np.zeros(8), np.zeros(8)
    q[3:8] = [0.2, -0.15, 0.3, 0.5, -0.4]
    target = np.array([0.0, 0.0, 0.0, 0.3, 0.2])
    dt = 0.002
    for _ in range(3000):
        out = law.update(
            q[3:8].copy(), qd[3:8].copy(), target, np.zeros(5), np.zeros(5), np.zeros(3), dt
        )
        for _ in range(2):  # plant at 1 kHz, translational rows constrained (p fixed)
            M = dynamics.mass_matrix(q, VEHICLE)[3:8, 3:8]
            h = dynamics.bias(q, qd, VEHICLE)[3:8]
            qdd = np.linalg.solve(M, out.tau - h)
            qd[3:8] += 0.001 * qdd
            q[3:8] += 0.001 * qd[3:8]
    np.testing.assert_allclose(q[3:8], target, atol=2e-3)
    lo = law._theta_lo
    hi = law._theta_hi
    assert np.all(law.theta_hat >= lo) and np.all(law.theta_hat <= hi)


# -- command filter (errata 9) -------------------------------------------------------------
def test_command_filter_derivatives_are_consistent_and_its_lag_is_2_zeta_over_wn():
    cfg = CommandFilterConfig(natural_frequency=40.0, damping=1.0)
    dt = 0.01
    f = CommandFilter(1, dt, cfg)
    f.reset(np.zeros(1))
    slope = 0.5  # rad/s ramp
    values, rates, accels = [], [], []
    for k in range(400):
        v, r, a = f.update(np.array([slope * k * dt]))
        values.append(v[0]), rates.append(r[0]), accels.append(a[0])
    values, rates = np.array(values), np.array(rates)
    # the rate is the derivative of the value (central differences; the staircase input
    # makes them differ by a fraction of a step)
    np.testing.assert_allclose(np.gradient(values, dt)[50:-5], rates[50:-5], rtol=0.02)
    assert rates[-1] == pytest.approx(slope, rel=0.02)  # periodic ripple of the staircase
    # values[k] is the state a step after command k was applied; the held (ZOH) command
    # adds half a step of lag: behind command k by 2ζ/ω_n − dt + dt/2.
    lag = (slope * 399 * dt - values[-1]) / slope
    assert lag == pytest.approx(cfg.lag_s - dt / 2, rel=0.02)


# -- the controller contracts (ams_fc/control/contracts.py) -----------------------------------
@pytest.mark.parametrize("controller", ["adaptive", "baseline"])
def test_both_stacks_satisfy_the_controller_contracts_with_the_same_signatures(controller):
    """The firmware flies either stack through the two protocols: the methods exist (the
    runtime check) and take the protocol's parameters, in its order (inspect)."""
    import inspect

    from ams_common.typed_config import with_overrides
    from ams_fc.control.contracts import AttitudeController, PositionController
    from ams_fc.firmware import Firmware, FirmwareConfig

    fw = Firmware(
        VehicleParams(), with_overrides(FirmwareConfig(), {"system.controller": controller})
    )
    for obj, proto in ((fw.position_controller, PositionController),
                       (fw.attitude_controller, AttitudeController)):  # fmt: skip
        assert isinstance(obj, proto), (type(obj), proto)
        for name in ("reset", "update"):
            want = list(inspect.signature(getattr(proto, name)).parameters)[1:]
            assert list(inspect.signature(getattr(obj, name)).parameters) == want, (obj, name)


# -- the compiled loop steps against their readable parts (docs/performance.md) -------------
def _setpoints(rng: np.random.Generator, t_state: int, t_sp: int, t_att: int):
    from ams_fc.topics import AttitudeSetpoint, TrajectorySetpoint, VehicleState

    v3, v2 = (lambda s=1.0: rng.normal(0.0, s, 3)), (lambda s=1.0: rng.normal(0.0, s, 2))
    state = VehicleState(
        t_us=t_state, position=v3(), velocity=v3(), euler=v3(0.2), euler_rates=v3(0.5),
        omega_body=v3(0.5), joint_angles=v2(0.5), joint_rates=v2(),
    )  # fmt: skip
    sp = TrajectorySetpoint(
        t_us=t_sp, position=v3(), velocity=v3(), acceleration=v3(), yaw=float(rng.normal()),
        joint_angles=v2(0.5), joint_rates=v2(), joint_accelerations=v2(), jerk=v3(),
    )  # fmt: skip
    force = np.array([*rng.normal(0.0, 3.0, 2), VEHICLE.total_mass * VEHICLE.g])
    att = AttitudeSetpoint(
        t_us=t_att, euler=v3(0.2), force_world=force, thrust=float(force[2]),
        acceleration=v3(), euler_rates=v3(0.5), euler_accelerations=v3(),
    )  # fmt: skip
    return state, sp, att


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0, 1_000, 8_000]),
       st.sampled_from([0, 2_000, 20_000]), st.booleans(), st.booleans())  # fmt: skip
def test_the_compiled_inner_step_is_the_composition_of_its_parts(
    seed, sp_age_us, att_age_us, hold, coupling
):
    """AdaptiveAttitudeController.update (one kernel) equals, to the bit, the readable
    chain: the setpoints carried (``at``, ``euler_at``), α and α_d assembled, the law of
    NonlinearAdaptiveController.update, then eq. (18): collective_thrust and body_moments."""
    import dataclasses

    from ams_fc.control.adaptive import AdaptiveAttitudeController

    state, sp, att = _setpoints(np.random.default_rng(seed), 100_000,
                                100_000 - sp_age_us, 100_000 - att_age_us)  # fmt: skip
    config = dataclasses.replace(InnerLoopConfig(), coupling_feedforward=coupling)
    compiled = AdaptiveAttitudeController(VEHICLE, config)
    law = NonlinearAdaptiveController(VEHICLE, config)
    for _ in range(3):  # the estimates carried from step to step too
        wrench = compiled.update(state, att, sp, 0.002, hold)
        carried = sp.at(state.t_us)
        euler_d, rates_d, accels_d = att.euler_at(state.t_us)
        out = law.update(
            np.concatenate([state.euler, state.joint_angles]),
            np.concatenate([state.euler_rates, state.joint_rates]),
            np.concatenate([euler_d, carried.joint_angles]),
            np.concatenate([rates_d, carried.joint_rates]),
            np.concatenate([accels_d, carried.joint_accelerations]),
            att.acceleration, 0.002, adapt=not hold,
        )  # fmt: skip
        assert wrench.t_us == state.t_us
        assert wrench.thrust == collective_thrust(att.force_world, state.euler, np.cos(np.pi / 3))
        np.testing.assert_array_equal(wrench.moments, body_moments(out.tau[0:3], state.euler))
        np.testing.assert_array_equal(wrench.joint_torques, out.tau[3:5])
        np.testing.assert_array_equal(compiled.law.theta_hat, law.theta_hat)
        np.testing.assert_array_equal(compiled.law.d_hat, law.d_hat)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([0, 3_000, 10_000]),
       st.sampled_from([2_000, 10_000]))  # fmt: skip
def test_the_outer_references_are_the_carried_setpoints(seed, age_us, ahead_us):
    """TrajectorySetpoint.translation_references(t, ahead) is, to the bit, [p ṗ p̈] of
    ``at(t)`` and of ``at(t).at(t + ahead)`` (at age 0 the setpoint itself)."""
    state, sp, _ = _setpoints(np.random.default_rng(seed), 50_000, 50_000 - age_us, 0)
    r, r_next = sp.translation_references(state.t_us, ahead_us)
    now = sp.at(state.t_us)
    ahead = now.at(state.t_us + ahead_us)
    np.testing.assert_array_equal(r, np.concatenate([now.position, now.velocity, now.acceleration]))
    np.testing.assert_array_equal(
        r_next, np.concatenate([ahead.position, ahead.velocity, ahead.acceleration])
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from(["exact", "small_angle"]))
def test_the_compiled_mrac_update_is_the_step_then_the_limit_then_the_attitude(
    seed, adapt, attitude
):
    """MracController.update (one kernel) equals the step's own outputs passed through
    limit_force and desired_attitude at the current yaw, with ψ* as the commanded yaw."""
    import dataclasses

    from ams_fc.control.mrac import _mrac_step

    rng = np.random.default_rng(seed)
    config = dataclasses.replace(MracConfig(), attitude=attitude)
    mrac = MracController(MASS, 9.81, 0.01, config)
    X, r, r_next = rng.normal(0, 1, 6), rng.normal(0, 1, 9), rng.normal(0, 1, 9)
    yaw, yaw_now = float(rng.normal()), float(rng.normal())
    mrac.X_m = X + rng.normal(0, 0.1, 6)
    before = (mrac.X_m.copy(), mrac.K_x_hat.copy(), mrac.K_r_hat.copy(), mrac.D_hat.copy())
    out = mrac.update(X, r, yaw, yaw_now=yaw_now, adapt=adapt, r_next=r_next)
    u, accel_ref, e, K_x, K_r, D, X_m = _mrac_step(
        X, r, r_next, before[0], *before[1:], mrac._kernel_constants, adapt, 0.01
    )
    c = mrac._kernel_constants
    limited = limit_force(u, c.min_lift, c.max_tilt)
    euler_d = desired_attitude(limited, yaw_now, attitude, c.max_tilt)
    euler_d[2] = yaw
    np.testing.assert_array_equal(out.force, limited)
    np.testing.assert_array_equal(out.euler_d, euler_d)
    np.testing.assert_array_equal(out.accel_ref, accel_ref)
    np.testing.assert_array_equal(out.error, e)
    for got, want in ((mrac.K_x_hat, K_x), (mrac.K_r_hat, K_r), (mrac.D_hat, D), (mrac.X_m, X_m)):
        np.testing.assert_array_equal(got, want)
