"""Second-order command filter: α_d → (α_d, α̇_d, α̈_d) for the inner loop (errata 9).

The outer loop hands the inner loop a desired attitude α_d at 100 Hz, but the Slotine–Li
law (paper eqs. (36)–(39)) needs α̇_d and α̈_d, which nobody computes. Differentiating a
signal that changes in 10 ms steps would inject spikes, so the command passes through a
critically damped second-order filter per axis,

    ẍ_f = ω_n² (α_d − x_f) − 2 ζ ω_n ẋ_f,

whose states x_f, ẋ_f and the right-hand side ẍ_f are the filtered command and its first
two derivatives — smooth, and consistent with each other (the inner loop then tracks a
signal it can actually follow). The price is lag: for slowly varying α_d the filtered
command trails by 2ζ/ω_n seconds (40 ms at ω_n = 50 rad/s, ζ = 1), and a ramp is followed
with that constant delay. The filter is discretized exactly (zero-order hold on α_d), so
it is stable and accurate at any step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.linalg import expm

from ams_common.typed_config import require_positive
from ams_fc.params import param

__all__ = ["CommandFilter", "CommandFilterConfig"]


@dataclass(frozen=True)
class CommandFilterConfig:
    natural_frequency: float = param(  # rad/s, ω_n
        60.0, "Command filter natural frequency omega_n", "rad/s", min=1.0, max=1000.0
    )
    damping: float = param(1.0, "Command filter damping ratio", min=0.1, max=10.0)  # ζ

    def __post_init__(self) -> None:
        require_positive(self.natural_frequency, "natural_frequency")
        require_positive(self.damping, "damping")

    @property
    def lag_s(self) -> float:
        """Steady delay behind a ramp: 2 ζ / ω_n."""
        return 2.0 * self.damping / self.natural_frequency


class CommandFilter:
    """n independent axes, each the filter above, stepped at a fixed dt."""

    def __init__(self, n: int, dt: float, config: CommandFilterConfig | None = None) -> None:
        require_positive(dt, "dt")
        self.config = config or CommandFilterConfig()
        w, z = self.config.natural_frequency, self.config.damping
        A = np.array([[0.0, 1.0], [-(w**2), -2.0 * z * w]])
        B = np.array([0.0, w**2])
        # Exact ZOH: [x; u] evolves by expm([[A, B], [0, 0]] dt).
        block = np.zeros((3, 3))
        block[0:2, 0:2] = A
        block[0:2, 2] = B
        phi = expm(block * dt)
        self._Ad = np.ascontiguousarray(phi[0:2, 0:2])
        self._Bd = np.ascontiguousarray(phi[0:2, 2])
        self._A1 = A[1].copy()  # the rate's row: ẍ_f = A₁ x + B₁ α_d
        self._B1 = float(B[1])
        self._x = np.zeros((2, n))  # rows: value, rate
        self._initialized = False

    def reset(self, value: np.ndarray | None = None) -> None:
        """Start at rest at ``value`` (default: at the next command)."""
        if value is None:
            self._initialized = False
            return
        self._x[0] = value
        self._x[1] = 0.0
        self._initialized = True

    def update(self, command: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one step towards ``command``; returns (α_d, α̇_d, α̈_d), each (n,)."""
        if not self._initialized:
            self.reset(command)
        self._x, value, rate, accel = _step(
            self._x, self._Ad, self._Bd, self._A1, self._B1, command
        )
        return value, rate, accel


@njit(cache=True)  # 100 Hz in the outer loop: numpy's per-call overhead was the cost
def _step(x, Ad, Bd, A1, B1, command):
    """x⁺ = A_d x + B_d α_dᵀ (the exact ZOH) and ẍ_f = A₁ x⁺ + B₁ α_d; returns
    (x⁺, x_f, ẋ_f, ẍ_f)."""
    x = Ad @ x + np.outer(Bd, command)
    return x, x[0].copy(), x[1].copy(), A1 @ x + B1 * command
