"""Generalized forces → the paper's inputs U₁…U₄, τ₁, τ₂ (eq. (18), corrected by errata 4).

    U₁ = τ(3) / R₃₃                      thrust along z_B that yields the vertical force τ(3)
    [U₂ U₃ U₄]ᵀ = W(Φ)⁻ᵀ τ_Φ              body moments, since τ_Φ = Wᵀ M_B by virtual power
    [τ₁ τ₂]ᵀ = τ_ζ                        joint torques act on ζ directly

The printed block uses (Rᵀ T)⁻¹ where W⁻ᵀ = ((Rᵀ T)ᵀ)⁻¹ belongs; the two differ whenever the
vehicle is not level. The X and Y rows of τ are not inputs: they are produced through the
attitude (eq. (33)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ams_common import rigid_body as rb

__all__ = ["body_moments", "collective_thrust", "limit_force"]


@njit(cache=True)  # called from the compiled MRAC step as well as from Python
def limit_force(force_world: np.ndarray, min_lift: float, tilt_max: float) -> np.ndarray:
    """The world force a multicopter can point its thrust along, vertical first (PX4's
    ``ControlMath`` order): the lift floored at ``min_lift`` (N, [MPC_THR_MIN]) so that the
    thrust direction stays defined and points up, then the horizontal part cut, direction
    kept, to what ``tilt_max`` (rad, [MPC_TILTMAX_AIR]) allows at that lift.

    Without the floor a force that asks to pull *down* (u_z ≤ 0 — a stiff vertical loop
    once the ground stops a descent) has no attitude: its tilt is ±180° and a clip at the
    tilt limit flips between +35° and −35° with the noise.
    """
    force = force_world.copy()
    force[2] = max(float(force[2]), min_lift)
    horizontal = float(np.hypot(force[0], force[1]))
    limit = force[2] * np.tan(tilt_max)
    if horizontal > limit:
        scale = limit / horizontal
        force[0] *= scale
        force[1] *= scale
    return force


@njit(cache=True)  # called from the compiled inner-loop step as well as from Python
def collective_thrust(force_world: np.ndarray, euler: np.ndarray, min_cos_tilt: float) -> float:
    """U₁ = τ(3)/R₃₃ (≥ 0); R₃₃ = cos φ cos θ is floored at ``min_cos_tilt``."""
    r33 = max(np.cos(euler[0]) * np.cos(euler[1]), min_cos_tilt)
    return max(float(force_world[2]) / r33, 0.0)


@njit(cache=True)  # at 500 Hz: numpy's solve costs ~15 µs of overhead on a 3×3
def body_moments(tau_euler: np.ndarray, euler: np.ndarray) -> np.ndarray:
    """[U₂ U₃ U₄] = W⁻ᵀ τ_Φ (3,), N m in B (the same LAPACK gesv as numpy's solve)."""
    W = rb.body_rate_matrix(euler[0], euler[1])
    return np.linalg.solve(W.T, tau_euler)
