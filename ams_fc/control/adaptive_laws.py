"""The update step both adaptive loops share: a gradient law with Narendra & Annaswamy's
e-modification (errata 6).

The outer loop's gains and disturbance estimate (paper eqs. (29)–(31)) and the inner loop's
inertia estimates (eq. (40)) are all of the form

    θ̂̇ = −Γ (g + σ ‖e‖ (θ̂ − θ⁰))

with g the law's regressor term (X eᵀ P G_n, r eᵀ P G_n, eᵀ P G_n in the MRAC; Y'ᵀ s in the
inner loop) and e the error the law is driven by (X − X_m; s). The second term is the
e-modification: it pulls the estimate toward the anchor θ⁰ at a rate proportional to the
error, so it vanishes as the error does (unlike plain σ-modification, which biases a
converged estimate), and in V̇ it gives −σ‖e‖ θ̃ᵀ(θ̂ − θ⁰), which bounds θ̂ whatever the
excitation. The paper prints the term with the opposite sign, which grows the estimate.

Both loops then project the stepped estimate onto a box around the nominal design
(:func:`box_projection`): for a diagonal Γ, the standard projection operator.
"""

from __future__ import annotations

from numba import njit

__all__ = ["box_projection", "e_modification_step"]


@njit(cache=True)  # a step of both loops' compiled kernels
def e_modification_step(estimate, gradient, e_norm, gamma, sigma, anchor, dt):
    """One Euler step of θ̂̇ = −Γ (gradient + σ ‖e‖ (θ̂ − anchor)) over ``dt`` (s).

    Works elementwise on arrays of any one shape (``gradient`` and ``anchor`` shaped like
    ``estimate``; ``gamma`` a scalar or of that shape: a diagonal Γ).
    """
    return estimate - dt * gamma * (gradient + sigma * e_norm * (estimate - anchor))


@njit(cache=True)
def box_projection(estimate, lo, hi):
    """``estimate`` projected onto the box lo ≤ θ̂ ≤ hi, elementwise, as a new array.

    ``np.clip(estimate, lo, hi)``'s values (NaN stays NaN) for bounds of the estimate's
    shape; written as a loop because numba's ``np.clip`` compiles its bound broadcasting
    anew in every kernel that calls it (≈ 4 s of CPU of a cold compile, for five calls).
    """
    out = estimate.copy()
    for i in range(out.size):
        v = out.flat[i]
        if v < lo.flat[i]:
            v = lo.flat[i]
        if v > hi.flat[i]:
            v = hi.flat[i]
        out.flat[i] = v
    return out
