"""Motor-lag compensation (ams_fc/control/motor_lag.py) against the exact motor model."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_common.vehicle import RotorParams
from ams_fc.control.motor_lag import MotorLagCompensator, MotorLagConfig

DT = 0.002  # s, the mixer's period
ROTORS = RotorParams()


def _motor(omega: np.ndarray, command: np.ndarray, tau: float) -> np.ndarray:
    """The plant's first-order motor over one held step, exactly: ω⁺ = a ω + (1 − a) ω_cmd."""
    a = math.exp(-DT / tau)
    return a * omega + (1.0 - a) * command


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(500.0, 1100.0), min_size=5, max_size=60))
def test_the_compensated_motor_follows_the_fast_first_order_response(wanted):
    """Within the rotors' limits the motor, driven by the compensated commands, is exactly the
    5 ms first-order response to the wanted speeds (to rounding), whatever they are."""
    config = MotorLagConfig()
    comp = MotorLagCompensator(ROTORS, config, DT)
    omega = np.full(4, wanted[0])  # the motor at rest on the first command
    target = omega.copy()
    in_range = True
    for w in wanted:
        command = comp.update(np.full(4, w))
        in_range &= bool(np.all((command > ROTORS.omega_min) & (command < ROTORS.omega_max)))
        omega = _motor(omega, command, ROTORS.tau_motor)
        target = _motor(target, np.full(4, w), config.time_constant)
    if in_range:
        np.testing.assert_allclose(omega, target, rtol=1e-12, atol=1e-9)


def test_a_step_is_reached_four_times_faster_and_the_command_stays_within_the_limits():
    comp = MotorLagCompensator(ROTORS, MotorLagConfig(), DT)
    omega = np.full(4, 800.0)
    comp.update(omega)
    speeds = []
    for _ in range(50):
        command = comp.update(np.full(4, 900.0))
        assert np.all(command <= ROTORS.omega_max) and np.all(command >= ROTORS.omega_min)
        omega = _motor(omega, command, ROTORS.tau_motor)
        speeds.append(omega[0])
    # 63 % of the step after τ_f = 5 ms (2.5 periods), not after the motor's 20 ms
    assert 800.0 + 0.55 * 100.0 < speeds[2] < 800.0 + 0.70 * 100.0
    assert abs(speeds[-1] - 900.0) < 1e-6


def test_at_a_limit_the_model_follows_what_was_really_sent():
    """A command the rotors cannot take is clipped, and the compensator's motor model follows
    the clipped command: once the request is back in range, there is no kick."""
    comp = MotorLagCompensator(ROTORS, MotorLagConfig(), DT)
    omega = np.full(4, 1200.0)
    comp.update(omega)
    for _ in range(20):  # ask for more than the maximum
        command = comp.update(np.full(4, 1290.0))
        omega = _motor(omega, command, ROTORS.tau_motor)
    for _ in range(200):
        command = comp.update(np.full(4, 1000.0))
        omega = _motor(omega, command, ROTORS.tau_motor)
    np.testing.assert_allclose(omega, 1000.0, atol=1e-6)


def test_disabled_it_passes_the_command_through():
    comp = MotorLagCompensator(ROTORS, MotorLagConfig(enabled=False), DT)
    w = np.array([700.0, 800.0, 900.0, 1000.0])
    assert comp.update(w) is w
