"""The jerk of a stamped setpoint stream (ams_fc/gcs/jerk.py) against closed forms: a
polynomial of constant jerk, a circle, a step, and the cases that must give none."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_fc.gcs.jerk import MAX_GAP_US, JerkEstimator
from ams_fc.topics import TrajectorySetpoint

GROUND = (255, 190)
R, OMEGA = 0.5, 2.0 * math.pi / 10.0  # scenario I's circle in XZ: 0.5 m, 10 s


def _circle(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration, jerk (NWU) of the circle at t (s)."""
    c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
    w = OMEGA
    return (
        np.array([R * c, 0.0, 2.5 + R * s]),
        np.array([-R * w * s, 0.0, R * w * c]),
        np.array([-R * w * w * c, 0.0, -R * w * w * s]),
        np.array([R * w**3 * s, 0.0, -R * w**3 * c]),
    )


def _stream(est: JerkEstimator, times_us, accel) -> list[np.ndarray]:
    return [est.update(GROUND, t, accel(t), True) for t in times_us]


@settings(max_examples=60, deadline=None)
@given(
    jerk=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    a0=st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=3),
    gaps=st.lists(st.integers(1_000, MAX_GAP_US), min_size=3, max_size=8),
)
def test_a_constant_jerk_is_found_exactly_after_three_setpoints(jerk, a0, gaps) -> None:
    """r̈(t) = r̈₀ + r⃛ t (a cubic trajectory): two differences, any spacing within the gap,
    give r⃛ to rounding; the first two setpoints of the history give none."""
    j, a_0 = np.array(jerk), np.array(a0)
    times = np.cumsum([10_000, *gaps])
    got = _stream(JerkEstimator(), times, lambda t: a_0 + j * t * 1e-6)
    assert not got[0].any() and not got[1].any()
    for g in got[2:]:
        np.testing.assert_allclose(g, j, atol=1e-6)


def test_the_circle_carried_100_ms_with_its_jerk_is_where_the_reference_is() -> None:
    """Scenario I's circle streamed at 50 Hz and flown 100 ms after its stamp (the ground
    link's delay): the acceleration carried with the estimated jerk is within 0.6 mm/s²
    of the reference (what is left is the snap, ω⁴ R τ²/2 ≈ 0.4 mm/s², and the estimate's
    half-period lag); held (no jerk) it is off by ≈ 12 mm/s² (ω³ R × 0.1 s)."""
    est = JerkEstimator()
    errors, held = [], []
    for k in range(50):
        t_us = 1_000_000 + 20_000 * k
        p, v, a, _ = _circle(t_us * 1e-6)
        j = est.update(GROUND, t_us, a, True)
        sp = TrajectorySetpoint(t_us, p, v, a, 0.0, np.zeros(2), np.zeros(2), np.zeros(2), jerk=j)
        if k < 2:
            assert not j.any()
            continue
        later = sp.at(t_us + 100_000)
        truth = _circle(t_us * 1e-6 + 0.1)
        errors.append(np.linalg.norm(later.acceleration - truth[2]))
        held.append(np.linalg.norm(a - truth[2]))
        assert np.linalg.norm(later.position - truth[0]) < 2e-5  # m
    assert max(errors) < 6e-4 and min(held) > 0.011


def test_an_acceleration_step_is_not_flown_as_a_jerk() -> None:
    """A circle starting (r̈ steps from 0 to ω² R in one period): the setpoints at and after
    the step get no jerk, so the step is flown as it is without one; the ramp afterwards
    has its jerk again."""
    est = JerkEstimator()
    a_step = np.array([0.2, 0.0, 0.0])
    ramp = np.array([0.0, 0.0, 0.1])  # m/s³ after the step
    times = [20_000 * k for k in range(8)]

    def accel(t: int) -> np.ndarray:
        return np.zeros(3) if t < 60_000 else a_step + ramp * (t - 60_000) * 1e-6

    got = _stream(est, times, accel)
    assert not any(g.any() for g in got[:5])  # 0, 20, 40 ms before; 60 ms (step), 80 ms
    np.testing.assert_allclose(got[5], ramp, atol=1e-9)  # two agreeing differences again


@pytest.mark.parametrize(
    "breaks",
    [
        "unusable",  # unstamped, a body frame or an acceleration not used
        "other sender",
        "gap",
        "same stamp",
    ],
)
def test_a_broken_history_starts_over(breaks: str) -> None:
    """After anything that is not the next setpoint of the same stamped stream, two more
    differences are needed before a jerk is used."""
    est = JerkEstimator()
    j = np.array([0.1, -0.2, 0.3])
    t = [0, 20_000, 40_000]
    assert _stream(est, t, lambda s: j * s * 1e-6)[-1] == pytest.approx(j)
    t_next, sender = 60_000, GROUND
    if breaks == "unusable":
        assert not est.update(GROUND, t_next, j * t_next * 1e-6, False).any()
    elif breaks == "other sender":
        sender = (1, 1)
    elif breaks == "gap":
        t_next = 40_000 + MAX_GAP_US + 1
    else:
        t_next = 40_000
    assert not est.update(sender, t_next, j * t_next * 1e-6, True).any()
    following = [t_next + 20_000, t_next + 40_000]
    got = [est.update(sender, s, j * s * 1e-6, True) for s in following]
    assert not got[0].any() and got[1] == pytest.approx(j)


def test_an_implausible_jerk_is_not_used() -> None:
    """Agreeing differences beyond JERK_LIMIT (100 m/s³ here) are not a trajectory."""
    est = JerkEstimator()
    got = _stream(est, [0, 20_000, 40_000, 60_000], lambda t: np.array([100.0 * t * 1e-6, 0, 0]))
    assert not any(g.any() for g in got)
