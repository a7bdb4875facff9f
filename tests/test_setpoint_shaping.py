"""Position-step shaping (ams_fc.control.setpoint_shaping): limits, arrival, straight lines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_fc.control.setpoint_shaping import SetpointShaper, ShapingConfig, _stopping_speed
from ams_fc.topics import TrajectorySetpoint, VehicleState

DT = 0.01  # the outer loop's period


def _setpoint(position: np.ndarray) -> TrajectorySetpoint:
    z2, z3 = np.zeros(2), np.zeros(3)
    return TrajectorySetpoint(0, np.asarray(position, float), z3, z3, 0.0, z2, z2, z2, True)


def _state(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)) -> VehicleState:
    z3 = np.zeros(3)
    return VehicleState(
        t_us=0, position=np.array(position, float), velocity=np.array(velocity, float),
        euler=z3, euler_rates=z3, omega_body=z3, joint_angles=np.zeros(2), joint_rates=np.zeros(2),
    )  # fmt: skip


def _fly(shaper: SetpointShaper, target, state: VehicleState, seconds: float):
    sp = _setpoint(target)
    out = [shaper.shape(sp, state, round(k * DT * 1e6), DT) for k in range(int(seconds / DT))]
    return (
        np.array([getattr(o, f) for o in out]) for f in ("position", "velocity", "acceleration")
    )


def _arrival_bound_s(c: ShapingConfig, target, v0) -> float:
    """Time by which a step to ``target`` from rest at the origin moving at ``v0`` must have
    arrived: each axis group at its speed limit, plus the ramps (shedding v0, speeding up,
    braking: at most 2 (|v0| + v_max) / a_min) and 2 s for the velocity tracking to settle
    to 1 mm."""
    dz = target[2]
    cruise = max(
        math.hypot(target[0], target[1]) / c.xy_vel_max,
        dz / c.z_vel_max_up if dz > 0 else -dz / c.z_vel_max_dn,
    )
    v_max = max(c.xy_vel_max, c.z_vel_max_up, c.z_vel_max_dn)
    ramps = 2.0 * (float(np.linalg.norm(v0)) + v_max) / min(c.acc_hor, c.acc_vert)
    return cruise + ramps + 2.0


@settings(max_examples=60, deadline=None)
@given(
    st.tuples(*[st.floats(-20.0, 20.0)] * 3),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
)
def test_the_reference_respects_the_limits_and_arrives(target, v0) -> None:
    """Within the limits all the way, and arrived by the time the limits allow (flown for
    that long, not a fixed minute: most steps take a fraction of it)."""
    c = ShapingConfig()
    shaper = SetpointShaper(c)
    seconds = max(_arrival_bound_s(c, target, v0), 2.5)  # past the 2 s the speeds settle in
    p, v, a = _fly(shaper, target, _state(velocity=v0), seconds=seconds)
    assert np.all(np.hypot(a[:, 0], a[:, 1]) <= c.acc_hor * (1 + 1e-9))
    assert np.all(np.abs(a[:, 2]) <= c.acc_vert * (1 + 1e-9))
    # Speeds: within the limit once the initial velocity (which may exceed it) is shed.
    settled = slice(int(2.0 / DT), None)
    assert np.all(np.hypot(v[settled, 0], v[settled, 1]) <= c.xy_vel_max * (1 + 1e-6))
    assert np.all(v[settled, 2] <= c.z_vel_max_up * (1 + 1e-6))
    assert np.all(v[settled, 2] >= -c.z_vel_max_dn * (1 + 1e-6))
    np.testing.assert_allclose(p[-1], target, atol=1e-3)
    np.testing.assert_allclose(v[-1], 0.0, atol=1e-3)


def test_the_first_reference_is_the_estimate() -> None:
    shaper = SetpointShaper()
    state = _state((1.0, 2.0, 3.0), (0.5, 0.0, -0.2))
    out = shaper.shape(_setpoint([5.0, 2.0, 3.0]), state, 7_000, DT)
    np.testing.assert_array_equal(out.position, state.position)
    np.testing.assert_array_equal(out.velocity, state.velocity)
    assert out.t_us == 7_000 and shaper.engaged
    shaper.reset()
    assert not shaper.engaged


def test_a_step_from_rest_arrives_without_overshoot_and_on_a_straight_line() -> None:
    target = np.array([3.0, -4.0, 0.0])
    p, v, _ = _fly(SetpointShaper(), target, _state(), seconds=20.0)
    along = p[:, 0:2] @ (target[0:2] / 5.0)
    across = p[:, 0] * 0.8 + p[:, 1] * 0.6  # perpendicular to (0.6, −0.8)
    assert np.all(np.diff(along) >= -1e-12)  # monotone: no overshoot, no backing up
    assert along.max() <= 5.0 + 1e-6
    np.testing.assert_allclose(across, 0.0, atol=1e-12)
    assert np.hypot(v[:, 0], v[:, 1]).max() == pytest.approx(ShapingConfig().xy_vel_max, rel=1e-3)


def test_a_long_step_takes_the_time_the_limits_imply() -> None:
    """10 m at 1 m/s with 1 m/s² ramps: ≈ 1 s + 9 s cruise + the braking lag, not less."""
    c = ShapingConfig()
    p, _, _ = _fly(SetpointShaper(c), [10.0, 0.0, 0.0], _state(), seconds=20.0)
    arrival = np.argmax(p[:, 0] > 10.0 - 0.01) * DT
    assert 10.0 + c.xy_vel_max / c.acc_hor <= arrival <= 10.0 + 2 * (1 + 4 * c.vel_tau)


def test_climb_and_descent_have_their_own_limits() -> None:
    c = ShapingConfig(z_vel_max_up=1.0, z_vel_max_dn=0.5)
    _, v_up, _ = _fly(SetpointShaper(c), [0.0, 0.0, 10.0], _state(), seconds=5.0)
    _, v_dn, _ = _fly(SetpointShaper(c), [0.0, 0.0, -10.0], _state(), seconds=5.0)
    assert v_up[:, 2].max() == pytest.approx(1.0, rel=1e-6)
    assert v_dn[:, 2].min() == pytest.approx(-0.5, rel=1e-6)


@pytest.mark.parametrize("field", ["xy_vel_max", "acc_hor", "vel_tau"])
def test_limits_must_be_positive(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        ShapingConfig(**{field: 0.0})


def test_the_stopping_profile_brakes_within_the_distance() -> None:
    """s(d) is the root of d = s T + s²/(2 a): lag T, then braking at a."""
    for d in (1e-4, 0.1, 1.0, 10.0):
        s = _stopping_speed(d, 1.5, 0.4)
        assert s * 0.4 + s * s / 3.0 == pytest.approx(d, rel=1e-12)
    assert math.isclose(_stopping_speed(0.0, 1.5, 0.4), 0.0, abs_tol=1e-15)
