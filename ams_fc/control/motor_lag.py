"""Motor-lag compensation: a lead on each rotor-speed command that cancels the motor's lag.

The rotors follow their speed command through a first-order lag (the ESC and the rotor's
inertia), ω̇ = (ω_cmd − ω) / τ_m, with τ_m ≈ 20 ms on this vehicle. In the attitude loop
that lag costs atan(ω_c τ_m) of phase at the crossover ω_c — 60° at 85 rad/s — which is
what limits how stiff the loop can be. Commanding, instead of the wanted speed ω_d,

    ω_cmd = L(s) ω_d,     L(s) = (1 + τ_m s) / (1 + τ_f s),     τ_f < τ_m,

makes the rotor follow ω_d through 1 / (1 + τ_f s): the motor's pole is cancelled and a
faster one, τ_f, is left in its place. τ_f bounds the lead's high-frequency gain τ_m/τ_f
(what it does to sensor noise and to a step) and is the compensated actuator's time
constant. The lag is linear in ω (not in thrust, which is k_f ω²), so compensating the
speed is exact, not a linearisation about hover.

Discretely, for commands held over each mixer period Δt (as the rotors receive them), the
motor is exactly y⁺ = a_m y + (1 − a_m) ω_cmd with a_m = e^(−Δt/τ_m), and the wanted response
is y⁺ = a_f y + (1 − a_f) ω_d with a_f = e^(−Δt/τ_f). Solving for the command gives

    ω_cmd = ((1 − a_f) ω_d + (a_f − a_m) y) / (1 − a_m),

with y the motor model's speed: the exact sampled-data form of L(s) (its gain on ω_d,
(1 − a_f)/(1 − a_m), is 3.5 rather than τ_m/τ_f = 4 at Δt = 2 ms). The command is clipped to
the rotors' limits — past them no compensation can help, and the mixer's saturation flag
already tells the loops, which hold their integrators and adaptation — and y then follows
the clipped command through the motor model, so it stays the rotor's predicted speed.

τ_m is the controller's *nominal* motor constant (``RotorParams.tau_motor``), like every
other number the firmware holds about the vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ams_common.typed_config import require, require_positive
from ams_common.vehicle import RotorParams
from ams_fc.params import param

__all__ = ["MotorLagCompensator", "MotorLagConfig"]


@dataclass(frozen=True)
class MotorLagConfig:
    enabled: bool = param(True, "Compensate the motors' first-order lag (a lead per rotor)")
    # τ_f: the compensated rotor's time constant. 5 ms leaves a lead gain τ_m/τ_f = 4 on the
    # nominal 20 ms motor, and puts the remaining pole at 200 rad/s, well above the
    # attitude loop's crossover.
    time_constant: float = param(
        0.005, "Time constant of the compensated rotors (tau_f)", "s", min=0.001, max=0.1
    )

    def __post_init__(self) -> None:
        require(isinstance(self.enabled, bool), "enabled", f"must be a bool, got {self.enabled!r}")
        require_positive(self.time_constant, "time_constant")


class MotorLagCompensator:
    """``update(ω_d)`` → ω_cmd, (4,) rad/s, once per mixer period ``dt`` (s)."""

    def __init__(self, rotors: RotorParams, config: MotorLagConfig, dt: float) -> None:
        require_positive(dt, "dt")
        self.config = config
        tau_f = min(config.time_constant, rotors.tau_motor)  # never a lag of our own
        self._a_m = math.exp(-dt / rotors.tau_motor)
        self._a_f = math.exp(-dt / tau_f)
        self._limits = (rotors.omega_min, rotors.omega_max)
        self._y: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the history: the next command passes through as it is (no kick)."""
        self._y = None

    def update(self, omega_d: np.ndarray) -> np.ndarray:
        if not self.config.enabled:
            return omega_d
        y = self._y if self._y is not None else np.array(omega_d, dtype=np.float64)
        out, self._y = _lead_step(omega_d, y, self._a_m, self._a_f, *self._limits)
        return out


@njit(cache=True)  # 500 Hz on 4-vectors: numpy's per-operation overhead was the whole cost
def _lead_step(omega_d, y, a_m, a_f, lo, hi):
    """(ω_cmd, y⁺): the sampled lead of the module docstring, clipped to [lo, hi], and the
    motor model advanced on what is really sent."""
    n = omega_d.shape[0]
    out, y_next = np.empty(n), np.empty(n)
    for i in range(n):
        cmd = ((1.0 - a_f) * omega_d[i] + (a_f - a_m) * y[i]) / (1.0 - a_m)
        cmd = min(max(cmd, lo), hi)
        out[i] = cmd
        y_next[i] = a_m * y[i] + (1.0 - a_m) * cmd
    return out, y_next
