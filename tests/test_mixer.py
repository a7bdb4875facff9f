"""The motor mixer: exact inversion, desaturation priorities, limits, bad input.

Pure firmware tests (no plant), so they run unchanged on a HIL bench. The expectations are
computed independently of the mixer's closed-form stages: by hand for a few cases, and for
a table of requests (and random ones) by a lexicographic linear program over the four rotor
thrusts, solved with SciPy's HiGHS.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from ams_common.vehicle import RotorParams, VehicleParams, allocation_matrix
from ams_fc.control.mixer import Mixer, MixerConfig

VEHICLE = VehicleParams()
# A second vehicle whose rotors idle above zero, so that the lower bound T_min > 0 is tested.
IDLING = VehicleParams(rotors=RotorParams(omega_min=150.0))
VEHICLES = (VEHICLE, IDLING)
A = allocation_matrix(VEHICLE.rotors)
K_F = VEHICLE.rotors.k_f
T_MAX = K_F * VEHICLE.rotors.omega_max**2
WEIGHT = VEHICLE.total_mass * VEHICLE.g
# The reference LPs' hand-over tolerances between stages, tightest first, up to HiGHS's
# feasibility tolerance (1e-7): a stage's optimum must be feasible for the next one.
_LP_TOLS = (1e-9, 1e-8, 1e-7)
# A moment component the reference can resolve: well above its tolerances. Below them the
# LP answers at its tolerance's whim (hypothesis found M_y = 1.2e-7 infeasible at every
# hand-over, and at a looser one 1.1e-5 N off); negligible components have their own test,
# against the mixer's answer for the request rounded to zero.
_RESOLVED_MOMENT = 1e-4


def thrust_bounds(vehicle: VehicleParams) -> tuple[float, float]:
    r = vehicle.rotors
    return r.k_f * r.omega_min**2, r.k_f * r.omega_max**2


def lexicographic_reference(
    vehicle: VehicleParams, u1: float, moments, config: MixerConfig
) -> np.ndarray:
    """:func:`_lexicographic_program` at the tightest hand-over tolerance that is feasible."""
    for tol in _LP_TOLS[:-1]:
        try:
            return _lexicographic_program(vehicle, u1, moments, config, tol)
        except AssertionError:  # a stage's optimum overshot the next stage's bounds
            continue
    return _lexicographic_program(vehicle, u1, moments, config, _LP_TOLS[-1])


def _lexicographic_program(
    vehicle: VehicleParams, u1: float, moments, config: MixerConfig, tol: float
) -> np.ndarray:
    """Rotor thrusts of the priority problem, stage by stage, as linear programs.

    Variables: the rotor thrusts T (4,) in their bounds, and the fractions s, y ∈ [0, 1] of
    the requested roll/pitch and yaw that are achieved; a lower-priority axis may take any
    fraction of its request while a higher one is settled.

    1. max s (no airmode: U₁ ≤ max(request, 4 T_min))
    2. min |U₁ − request| at that s
    3. max y, U₁ lowered by at most 4·margin·(T_max − T_min) from stage 2
    4. max U₁ at that y
    """
    t_min, t_max = thrust_bounds(vehicle)
    alloc = allocation_matrix(vehicle.rotors)
    m = np.asarray(moments, dtype=float)
    u1_cap = max(u1, 4 * t_min)

    def solve(cost, s_bounds, y_bounds, a_ub=(), b_ub=()):
        """x = [T (4), s, y, e]; roll/pitch = s·(M_x, M_y), yaw = y·M_z; minimizes cost·x."""
        a_eq = np.zeros((3, 7))
        a_eq[:, 0:4] = alloc[1:4]
        a_eq[0:2, 4] = -m[0:2]
        a_eq[2, 5] = -m[2]
        res = linprog(
            cost, A_ub=np.array(a_ub).reshape(-1, 7) if a_ub else None, b_ub=b_ub or None,
            A_eq=a_eq, b_eq=np.zeros(3), method="highs",
            bounds=[(t_min, t_max)] * 4 + [s_bounds, y_bounds, (0.0, None)],
        )  # fmt: skip
        assert res.status == 0, res.message
        return res.x

    def settled(v: float) -> tuple[float, float]:
        # A stage's optimum, held by the next within the solver's tolerance: held exactly,
        # HiGHS's last-digit excess can make the next stage infeasible (it did, rarely).
        return (max(0.0, v - tol), v)

    thrust_row = [*alloc[0], 0.0, 0.0, 0.0]
    cap = ([thrust_row], [u1_cap]) if not config.airmode else ((), ())
    s = solve([0, 0, 0, 0, -1, 0, 0], (0, 1), (0, 1), *cap)[4]
    # |U₁ − request| ≤ e
    a_ub = [[*alloc[0], 0, 0, -1.0], [*-alloc[0], 0, 0, -1.0], *cap[0]]
    x = solve([0, 0, 0, 0, 0, 0, 1], settled(s), (0, 1), a_ub, [u1, -u1, *cap[1]])
    u1_stage2 = alloc[0] @ x[0:4]
    room = 4 * config.yaw_thrust_margin * (t_max - t_min)
    a_ub = [thrust_row, [-v for v in thrust_row]]
    b_ub = [u1_stage2 + tol, room - u1_stage2 + tol]
    y = solve([0, 0, 0, 0, 0, -1, 0], settled(s), (0, 1), a_ub, b_ub)[5]
    return solve([-v for v in thrust_row], settled(s), settled(y), a_ub, b_ub)[0:4]


# --- exact inversion -------------------------------------------------------------------------
def test_hover_gives_equal_speeds_at_the_hover_speed():
    result = Mixer(VEHICLE).mix(WEIGHT, np.zeros(3))
    np.testing.assert_allclose(result.rotor_speeds, VEHICLE.hover_rotor_speed(), rtol=1e-14)
    np.testing.assert_allclose(result.wrench, [WEIGHT, 0, 0, 0], atol=1e-12)
    assert not result.saturated


@settings(max_examples=300, deadline=None)
@given(
    vehicle=st.sampled_from(VEHICLES),
    fractions=st.lists(st.floats(1e-3, 1.0 - 1e-3), min_size=4, max_size=4),
    airmode=st.booleans(),
)
def test_feasible_requests_round_trip_exactly(vehicle, fractions, airmode):
    t_min, t_max = thrust_bounds(vehicle)
    thrusts = t_min + np.array(fractions) * (t_max - t_min)
    request = allocation_matrix(vehicle.rotors) @ thrusts
    mixer = Mixer(vehicle, MixerConfig(airmode=airmode))
    result = mixer.mix(request[0], request[1:4])
    assert not result.saturated
    np.testing.assert_allclose(result.thrusts, thrusts, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(mixer.unmix(result.rotor_speeds), request, atol=1e-11)
    np.testing.assert_allclose(result.wrench, request, atol=1e-11)


def test_unmix_is_the_allocation_of_the_rotor_thrusts():
    speeds = np.array([700.0, 800.0, 900.0, 1000.0])
    np.testing.assert_allclose(Mixer(VEHICLE).unmix(speeds), A @ (K_F * speeds**2), atol=1e-13)


# --- priorities ------------------------------------------------------------------------------
def test_too_much_yaw_keeps_roll_pitch_and_thrust_and_gives_the_most_yaw_left():
    moments = np.array([0.3, -0.2, 5.0])
    result = Mixer(VEHICLE).mix(WEIGHT, moments)
    assert result.saturated
    np.testing.assert_allclose(result.wrench[0:3], [WEIGHT, 0.3, -0.2], atol=1e-12)
    assert 0.0 < result.wrench[3] < 5.0
    # Yaw stops where a rotor hits a bound: at hover that is a rotor stopping (ω_min = 0).
    assert np.min(result.rotor_speeds) == 0.0


def test_too_much_roll_at_high_thrust_keeps_roll_pitch_and_lowers_thrust():
    u1 = 0.9 * 4 * T_MAX
    result = Mixer(VEHICLE).mix(u1, np.array([3.0, 1.5, 0.0]))
    assert result.saturated
    np.testing.assert_allclose(result.wrench[1:4], [3.0, 1.5, 0.0], atol=1e-12)
    assert result.wrench[0] < u1
    assert np.max(result.rotor_speeds) == VEHICLE.rotors.omega_max


def test_roll_beyond_authority_keeps_the_roll_pitch_ratio():
    u1 = 0.9 * 4 * T_MAX
    result = Mixer(VEHICLE).mix(u1, np.array([20.0, 10.0, 0.0]))
    mx, my = result.wrench[1:3]
    assert result.saturated
    assert mx / my == pytest.approx(2.0, rel=1e-12)
    assert 0.0 < mx < 20.0
    assert result.wrench[0] < u1
    # The whole thrust range is spent on the tilt: one rotor at each bound.
    assert np.max(result.thrusts) == pytest.approx(T_MAX, rel=1e-12)
    assert np.min(result.thrusts) == pytest.approx(0.0, abs=1e-12)


def test_full_throttle_yaw_may_borrow_only_the_configured_thrust_margin():
    for margin in (0.0, 0.15):
        result = Mixer(VEHICLE, MixerConfig(yaw_thrust_margin=margin)).mix(4 * T_MAX, [0, 0, 0.5])
        assert result.wrench[0] >= 4 * T_MAX * (1.0 - margin) - 1e-9
        if margin == 0.0:
            assert result.wrench[3] == pytest.approx(0.0, abs=1e-12)
        else:
            assert result.wrench[3] > 0.0


def test_zero_thrust_gives_attitude_authority_only_with_airmode():
    # Hand-computed: rotors 2, 3 sit at y = +L/√2, so a roll moment M_x alone needs
    # T₂ = T₃ = M_x / (√2 L) with T₁ = T₄ = 0 (the least thrust that makes it).
    off = Mixer(VEHICLE).mix(0.0, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_array_equal(off.rotor_speeds, 0.0)
    assert off.saturated
    on = Mixer(VEHICLE, MixerConfig(airmode=True)).mix(0.0, np.array([1.0, 0.0, 0.0]))
    t = 1.0 / (np.sqrt(2.0) * VEHICLE.rotors.arm_length)
    np.testing.assert_allclose(on.thrusts, [0.0, t, t, 0.0], atol=1e-12)
    np.testing.assert_allclose(on.wrench, [2 * t, 1.0, 0.0, 0.0], atol=1e-12)


def test_thrust_outside_the_range_is_clipped_with_no_moment():
    mixer = Mixer(IDLING)
    high = mixer.mix(1e4, np.zeros(3))
    np.testing.assert_allclose(high.rotor_speeds, IDLING.rotors.omega_max, rtol=1e-15)
    low = mixer.mix(-50.0, np.zeros(3))
    np.testing.assert_allclose(low.rotor_speeds, IDLING.rotors.omega_min, rtol=1e-15)
    assert high.saturated and low.saturated
    np.testing.assert_allclose(low.wrench[1:4], 0.0, atol=1e-12)


# Requests around the interesting corners: hover, full and zero throttle, each axis alone
# and mixed, beyond the authority and just inside it.
TABLE = [
    (WEIGHT, (0.0, 0.0, 0.0)),
    (WEIGHT, (0.5, -0.4, 0.1)),
    (WEIGHT, (0.3, -0.2, 5.0)),
    (WEIGHT, (-8.0, 2.0, 0.3)),
    (WEIGHT, (0.0, 0.0, -2.0)),
    (0.95 * 4 * T_MAX, (1.0, 0.5, 0.2)),
    (0.95 * 4 * T_MAX, (3.0, 1.5, -0.4)),
    (4 * T_MAX, (0.0, 0.0, 0.5)),
    (4 * T_MAX, (2.0, -2.0, 0.5)),
    (1.5 * 4 * T_MAX, (-1.0, 0.0, -0.1)),
    (0.0, (1.0, 0.0, 0.0)),
    (0.0, (0.0, 0.0, 0.2)),
    (2.0, (0.5, 0.5, 0.2)),
    (-10.0, (0.2, -0.1, 0.05)),
    (10.0, (30.0, 40.0, 3.0)),
]


@pytest.mark.parametrize("vehicle", VEHICLES, ids=["omega_min=0", "omega_min=150"])
@pytest.mark.parametrize("airmode", [False, True], ids=["no-airmode", "airmode"])
@pytest.mark.parametrize(("u1", "moments"), TABLE)
def test_table_matches_the_lexicographic_program(vehicle, airmode, u1, moments):
    config = MixerConfig(airmode=airmode)
    result = Mixer(vehicle, config).mix(u1, np.array(moments))
    expected = lexicographic_reference(vehicle, u1, moments, config)
    np.testing.assert_allclose(result.thrusts, expected, atol=1e-6)


@settings(max_examples=150, deadline=None)
@given(
    vehicle=st.sampled_from(VEHICLES),
    u1=st.floats(-20.0, 90.0),
    moments=st.lists(
        st.floats(-6.0, 6.0).map(lambda m: m if abs(m) >= _RESOLVED_MOMENT else 0.0),
        min_size=3,
        max_size=3,
    ),
    airmode=st.booleans(),
    margin=st.sampled_from([0.0, 0.15, 0.5]),
)
def test_random_requests_match_the_lexicographic_program(vehicle, u1, moments, airmode, margin):
    config = MixerConfig(airmode=airmode, yaw_thrust_margin=margin)
    result = Mixer(vehicle, config).mix(u1, np.array(moments))
    expected = lexicographic_reference(vehicle, u1, moments, config)
    np.testing.assert_allclose(result.thrusts, expected, atol=1e-5)  # the LPs' tolerance


# A yaw request far below anything the rotors resolve, down to the smallest subnormal: the
# Fourier–Motzkin pairs then carry β ~ 1e-323, and a bound formed as γ β (a subnormal, with
# only a digit or two) was off by 0.02 N (hypothesis found u1 = 47, M_y = 5, M_z = 5e-324).
# Such a request must mix as if its yaw were zero, which is also what the program says.
@pytest.mark.parametrize("vehicle", VEHICLES, ids=["omega_min=0", "omega_min=150"])
@pytest.mark.parametrize("airmode", [False, True], ids=["no-airmode", "airmode"])
@pytest.mark.parametrize("margin", [0.0, 0.15])
@pytest.mark.parametrize("u1", [47.0, WEIGHT])
@pytest.mark.parametrize(
    "moments",
    [
        (0.0, 5.0, 5e-324),
        (0.0, 5.0, -5e-324),
        (0.0, 5.0, 1e-320),
        (0.0, 5.0, 1e-300),
        (0.0, 5.0, -1e-12),
        (5e-324, 5.0, 0.0),
        (3.0, -4.0, 5e-324),
    ],
)
def test_negligible_components_mix_like_zero(vehicle, airmode, margin, u1, moments):
    config = MixerConfig(airmode=airmode, yaw_thrust_margin=margin)
    mixer = Mixer(vehicle, config)
    result = mixer.mix(u1, np.array(moments))
    expected = lexicographic_reference(vehicle, u1, moments, config)
    np.testing.assert_allclose(result.thrusts, expected, atol=1e-6)
    rounded = [0.0 if abs(v) < 1e-11 else v for v in moments]
    np.testing.assert_allclose(result.thrusts, mixer.mix(u1, np.array(rounded)).thrusts, atol=1e-10)


# --- limits and bad input ------------------------------------------------------------------
_ANY_FINITE = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=500, deadline=None)
@given(
    vehicle=st.sampled_from(VEHICLES),
    u1=_ANY_FINITE,
    moments=st.lists(_ANY_FINITE, min_size=3, max_size=3),
    airmode=st.booleans(),
)
def test_outputs_stay_within_the_rotor_limits_for_any_finite_request(vehicle, u1, moments, airmode):
    result = Mixer(vehicle, MixerConfig(airmode=airmode)).mix(u1, np.array(moments))
    r = vehicle.rotors
    assert np.all(result.rotor_speeds >= r.omega_min)
    assert np.all(result.rotor_speeds <= r.omega_max)
    assert np.all(np.isfinite(result.wrench))
    if result.saturated:
        return
    np.testing.assert_allclose(result.wrench, [u1, *moments], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(
    ("u1", "moments", "field"),
    [
        (float("nan"), [0.0, 0.0, 0.0], "thrust"),
        (float("inf"), [0.0, 0.0, 0.0], "thrust"),
        (WEIGHT, [0.0, float("nan"), 0.0], "moments"),
        (WEIGHT, [0.0, 0.0, -float("inf")], "moments"),
        (WEIGHT, [0.0, 0.0], "moments"),
    ],
)
def test_bad_requests_are_refused_by_name(u1, moments, field):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        Mixer(VEHICLE).mix(u1, np.array(moments))


def test_bad_rotor_speeds_and_config_are_refused_by_name():
    with pytest.raises(ValueError, match=r"^rotor_speeds: "):
        Mixer(VEHICLE).unmix(np.array([1.0, float("nan"), 1.0, 1.0]))
    with pytest.raises(ValueError, match=r"^yaw_thrust_margin: "):
        MixerConfig(yaw_thrust_margin=-0.1)
