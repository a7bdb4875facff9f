"""The exact regressor of the 5-DOF attitude + arm dynamics (paper eqs. (34)–(38), errata 8).

The inner loop controls α = [φ θ ψ ζ₁ ζ₂] with the translational motion treated as an
external effect (ṗ = 0, p̈ = 0 in the model). Its dynamics are the α-rows and α-columns of
the full model,

    M₅(α) α̈ + C₅(α, α̇) α̇ + G₅(α) = τ_α,

and they are *not* linear in the paper's five inertias alone: the link masses enter through
m_i l_ci², m₂ L₁ l_c2, the arm-base offset and the gravity terms m_i g l_ci. With the
geometry (lengths, base offset) known, they are exactly linear in

    θ = [I_xx, I_yy, I_zz, I₁, I₂, I_axial, m₁, m₂]         (THETA_NAMES)

because M is a sum over bodies of (mass × known kinematics) and (inertia × known
kinematics). The body mass m_b does not appear: the body's COM is the origin of the
α-coordinates.

The Slotine–Li regressor Y'(α, α̇, α̇_r, α̈_r) θ = M₅ α̈_r + C₅(α, α̇) α̇_r + G₅ needs C₅
applied to a velocity other than α̇. The Christoffel form is symmetric bilinear,
C(α, a) b = Γ(a, b) = Γ(b, a), so it follows from the Newton–Euler velocity products by
polarization: Γ(a, b) = ¼ [Γ(a + b, a + b) − Γ(a − b, a − b)], exact to rounding.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.vehicle import VehicleParams

__all__ = ["N_THETA", "THETA_NAMES", "regressor", "theta_of"]

THETA_NAMES = ("Ixx", "Iyy", "Izz", "I1", "I2", "I_axial", "m1", "m2")
N_THETA = len(THETA_NAMES)
_IXX, _IYY, _IZZ, _I1, _I2, _IAX, _M1, _M2 = range(N_THETA)


def theta_of(vehicle: VehicleParams) -> np.ndarray:
    """θ (8,) of a vehicle description, in THETA_NAMES order."""
    v = vehicle
    return np.array([*v.I_b, v.I1, v.I2, v.I_axial, v.m1, v.m2])


@njit(cache=True)
def _add_gyro_polarized(B, w1, w2, Bw1, Bw2, out):
    """out += ¼ [ω₁ × B ω₁ − ω₂ × B ω₂]: the gyroscopic term's bilinear part (module doc);
    Bw1, Bw2 (3,) are scratch."""
    rb.mv_into(B, w1, Bw1)
    rb.mv_into(B, w2, Bw2)
    for i in range(3):
        a, b = (i + 1) % 3, (i + 2) % 3  # (w × v)_i = w_a v_b − w_b v_a
        out[i] += 0.25 * ((w1[a] * Bw1[b] - w1[b] * Bw1[a]) - (w2[a] * Bw2[b] - w2[b] * Bw2[a]))


@njit(cache=True)
def _project(Y, J, vec, col):
    """Y[:, col] += J[:, 3:8]ᵀ vec (the α-rows of a body's generalized force)."""
    for r in range(5):
        Y[r, col] += J[0, 3 + r] * vec[0] + J[1, 3 + r] * vec[1] + J[2, 3 + r] * vec[2]


@njit(cache=True)
def regressor(alpha, alpha_dot, v_r, a_r, p_ddot, geometry):
    """Y' (5, 8) with Y' θ = M₅(α) a_r + C₅(α, α̇) v_r + G₅(α) + M_αp(α) p̈.

    alpha, alpha_dot, v_r (= α̇_r), a_r (= α̈_r): (5,) each; p_ddot (3,) the body's
    translational acceleration in W (zero gives the 5-DOF model of errata 8 exactly; the
    desired acceleration adds the reaction of the arm to the body's own motion, which is
    linear in θ too). The α-rows do not depend on ṗ at all. ``geometry`` is a packed
    parameter vector (``rigid_body.pack``) of which only lengths, base offset and g are read.
    """
    q = np.zeros(8)
    q[3:8] = alpha
    qa = np.zeros(8)
    qa[0:3] = p_ddot
    qa[3:8] = a_r
    q1 = np.zeros(8)
    q1[3:8] = alpha_dot + v_r
    q2 = np.zeros(8)
    q2[3:8] = alpha_dot - v_r
    R, T, Jv, Jw, coms, dirs = rb.jacobians(q, geometry)
    a01, al01, w1 = rb.velocity_products(q, q1, R, T, Jv, coms, dirs, geometry)
    a02, al02, w2 = rb.velocity_products(q, q2, R, T, Jv, coms, dirs, geometry)
    g = np.array([0.0, 0.0, geometry[rb.PARAM_FIELDS.index("g")]])

    Y = np.zeros((5, N_THETA))
    B = np.empty((3, 3))  # R e_k e_kᵀ Rᵀ (one principal moment), or a rod's axial part u uᵀ
    perp = np.empty((3, 3))  # I − u uᵀ, the rod's transverse part
    work = np.empty((6, 3))
    lin, ang, vec, u, s1, s2 = work[0], work[1], work[2], work[3], work[4], work[5]
    for j in range(3):
        rb.mv_into(Jv[j], qa, lin)
        rb.mv_into(Jw[j], qa, ang)
        for i in range(3):
            lin[i] += 0.25 * (a01[j, i] - a02[j, i])
            ang[i] += 0.25 * (al01[j, i] - al02[j, i])
        if j == 0:
            for k, col in ((0, _IXX), (1, _IYY), (2, _IZZ)):
                for r in range(3):
                    for c in range(3):
                        B[r, c] = R[r, k] * R[c, k]
                rb.mv_into(B, ang, vec)
                _add_gyro_polarized(B, w1[0], w2[0], s1, s2, vec)
                _project(Y, Jw[0], vec, col)
        else:
            rb.mv_into(R, dirs[j - 1], u)
            for r in range(3):
                for c in range(3):
                    B[r, c] = u[r] * u[c]
                    perp[r, c] = (1.0 if r == c else 0.0) - B[r, c]
            for i in range(3):
                vec[i] = lin[i] + g[i]
            _project(Y, Jv[j], vec, _M1 if j == 1 else _M2)
            rb.mv_into(perp, ang, vec)
            _add_gyro_polarized(perp, w1[j], w2[j], s1, s2, vec)
            _project(Y, Jw[j], vec, _I1 if j == 1 else _I2)
            rb.mv_into(B, ang, vec)
            _add_gyro_polarized(B, w1[j], w2[j], s1, s2, vec)
            _project(Y, Jw[j], vec, _IAX)
    return Y
