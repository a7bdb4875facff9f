"""Compiled kernels of the 8-DOF Euler–Lagrange model (paper eqs. (4)–(17), errata 1–4).

The model is assembled from three rigid bodies j ∈ {body, link 1, link 2}. For each we form
the Jacobians of its centre-of-mass velocity and of its angular velocity (world frame) with
respect to q̇ = [Ẋ Ẏ Ż φ̇ θ̇ ψ̇ ζ̇₁ ζ̇₂]:

    ṗ_j = J_v,j(q) q̇          (paper eqs. (7), (9); errata 1: the link's *own* COM velocity)
    ω_j = J_ω,j(q) q̇          (paper eqs. (8), (10))

so that, with I_w,j = R_j I_j R_jᵀ the inertia in the world frame,

    M(q)   = Σ_j m_j J_v,jᵀ J_v,j + J_ω,jᵀ I_w,j J_ω,j                   (eq. (15), errata 2)
    C q̇    = Σ_j m_j J_v,jᵀ a_j⁰ + J_ω,jᵀ (I_w,j α_j⁰ + ω_j × I_w,j ω_j)
    G(q)   = ∂U/∂q = g Σ_j m_j J_v,jᵀ e₃                                   (eqs. (12), (17))

where a_j⁰ = J̇_v,j q̇ and α_j⁰ = J̇_ω,j q̇ are the accelerations at q̈ = 0. This is the
Newton–Euler projection of the Lagrange equations: the bias vector C q̇ + G is unique, so it
equals the one built from the Christoffel symbols of errata 3 (a test checks this, and the
Christoffel matrix itself is built in :mod:`sim_plant.dynamics`).

All kernels take the parameter vector produced by :func:`pack` (see ``PARAM_FIELDS``) and are
compiled by numba; they are also valid for complex ``q`` so that exact derivatives of M can
be taken by the complex-step method.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ams_common.rotations import rotation
from ams_common.vehicle import VehicleParams

# Layout of the packed parameter vector. The kernels read it by these indices.
PARAM_FIELDS = (
    "m_b", "Ixx", "Iyy", "Izz", "m1", "m2", "L1", "L2", "I1", "I2", "I_axial",
    "r0x", "r0y", "r0z", "g",
)  # fmt: skip
N_PARAMS = len(PARAM_FIELDS)
_MB, _IXX, _IYY, _IZZ, _M1, _M2, _L1, _L2, _I1, _I2, _IAX, _R0X, _R0Y, _R0Z, _G = range(N_PARAMS)


def pack(params: VehicleParams) -> np.ndarray:
    """The kernels' parameter vector (float64, shape (N_PARAMS,)) for ``params``, read-only.

    Read-only because it is a constant (the public dynamics API shares one per vehicle),
    and always so: numba compiles a kernel anew for a writable array, and every kernel
    that takes it — the whole rigid-body tree — would compile twice.
    """
    p = params
    packed = np.array(
        [p.m_b, *p.I_b, p.m1, p.m2, p.L1, p.L2, p.I1, p.I2, p.I_axial, *p.arm_base, p.g],
        dtype=np.float64,
    )
    packed.setflags(write=False)
    return packed


@njit(cache=True)
def euler_rate_matrix(theta, psi):
    """T(Φ): world angular velocity ω = T Φ̇ for Z-Y-X Euler angles (paper eq. (3))."""
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    zero, one = 0.0 * ct, 1.0 + 0.0 * ct  # of θ's type, so that complex θ works
    T = np.array([[cp * ct, -sp, zero], [sp * ct, cp, zero], [-st, zero, one]])
    return T


@njit(cache=True)
def body_rate_matrix(phi, theta):
    """W(Φ) = Rᵀ T: body angular velocity ω_b = W Φ̇ (errata 4)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    zero, one = 0.0 * ct, 1.0 + 0.0 * ct
    W = np.array([[one, zero, -st], [zero, cf, sf * ct], [zero, -sf, cf * ct]])
    return W


@njit(cache=True)
def cross(a, b):
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


@njit(cache=True)
def mv(A, x):
    """A @ x for small dense A (same dtype as x); numba's `@` calls BLAS, slow at this size."""
    out = np.empty(A.shape[0], A.dtype)
    mv_into(A, x, out)
    return out


@njit(cache=True)
def mv_into(A, x, out):
    """out ← A x, :func:`mv` without the allocation (a caller forming many products into
    scratch arrays: the inner loop's regressor)."""
    n, k = A.shape
    for i in range(n):
        out[i] = 0.0
        for j in range(k):
            out[i] += A[i, j] * x[j]


@njit(cache=True)
def _mm(A, B):
    """A @ B for small dense matrices (see mv)."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m), A.dtype)
    for i in range(n):
        for p in range(k):
            a = A[i, p]
            for j in range(m):
                out[i, j] += a * B[p, j]
    return out


@njit(cache=True)
def _add_congruence(M, J, A, s):
    """M += s Jᵀ A J, with J (3, n) and A (3, 3) symmetric."""
    AJ = _mm(A, J)
    n = J.shape[1]
    for i in range(n):
        for j in range(i, n):
            v = s * (J[0, i] * AJ[0, j] + J[1, i] * AJ[1, j] + J[2, i] * AJ[2, j])
            M[i, j] += v
            if j != i:
                M[j, i] += v


@njit(cache=True)
def add_transpose_product(h, J, v, s):
    """h += s Jᵀ v, with J (3, n)."""
    for i in range(J.shape[1]):
        h[i] += s * (J[0, i] * v[0] + J[1, i] * v[1] + J[2, i] * v[2])


@njit(cache=True)
def link_geometry(zeta1, zeta2, c):
    """Body-frame link directions and COM offsets (docs/conventions.md, "The arm").

    Returns d1, d2 (unit link directions), e1, e2 (their derivatives w.r.t. the absolute
    link angles), r1, r2 (COM positions in B) and r_ee (end effector in B).
    """
    s1, c1 = np.sin(zeta1), np.cos(zeta1)
    s12, c12 = np.sin(zeta1 + zeta2), np.cos(zeta1 + zeta2)
    zero = 0.0 * s1  # of ζ's type, so that complex ζ works
    d1 = np.array([s1, zero, -c1])
    d2 = np.array([s12, zero, -c12])
    e1 = np.array([c1, zero, s1])
    e2 = np.array([c12, zero, s12])
    r0 = np.array([c[_R0X] + zero, c[_R0Y] + zero, c[_R0Z] + zero])
    r1 = r0 + 0.5 * c[_L1] * d1
    r2 = r0 + c[_L1] * d1 + 0.5 * c[_L2] * d2
    r_ee = r0 + c[_L1] * d1 + c[_L2] * d2
    return d1, d2, e1, e2, r1, r2, r_ee


@njit(cache=True)
def jacobians(q, c):
    """R, T and the (3, 8) Jacobians of the three bodies.

    Returns R, T, Jv (3 bodies, 3, 8), Jw (3, 3, 8), link COMs in B (2, 3), link directions
    in B (2, 3).
    """
    dt = q.dtype
    R = rotation(q[3], q[4], q[5])
    T = euler_rate_matrix(q[4], q[5])
    d1, d2, e1, e2, r1, r2, _ = link_geometry(q[6], q[7], c)
    L1, L2 = c[_L1], c[_L2]
    Ra = -R[:, 1]  # joint axes: the body's right-pointing axis, -y_B

    Jv = np.zeros((3, 3, 8), dt)
    Jw = np.zeros((3, 3, 8), dt)
    for j in range(3):
        for k in range(3):
            Jv[j, k, k] = 1.0
        Jw[j, :, 3:6] = T
    # d/dζ of the body-frame COM offsets (J_t of paper eq. (5)).
    Jt1 = np.zeros((3, 2), dt)
    Jt1[:, 0] = 0.5 * L1 * e1
    Jt2 = np.zeros((3, 2), dt)
    Jt2[:, 0] = L1 * e1 + 0.5 * L2 * e2
    Jt2[:, 1] = 0.5 * L2 * e2
    for j, r, Jt in ((1, r1, Jt1), (2, r2, Jt2)):
        Rr = mv(R, r)
        # ω × (R r) = -S(R r) T Φ̇  (paper eq. (9))
        for col in range(3):
            Jv[j, :, 3 + col] = cross(T[:, col], Rr)
        Jv[j, :, 6:8] = _mm(R, Jt)
        Jw[j, :, 6] = Ra
    Jw[2, :, 7] = Ra
    coms = np.empty((2, 3), dt)
    coms[0] = r1
    coms[1] = r2
    dirs = np.empty((2, 3), dt)
    dirs[0] = d1
    dirs[1] = d2
    return R, T, Jv, Jw, coms, dirs


@njit(cache=True)
def _world_inertias(R, dirs, c):
    """(3, 3, 3) world-frame inertias about each body's COM."""
    dt = R.dtype
    Iw = np.zeros((3, 3, 3), dt)
    Ib = np.zeros((3, 3), dt)
    Ib[0, 0], Ib[1, 1], Ib[2, 2] = c[_IXX], c[_IYY], c[_IZZ]
    Iw[0] = _mm(_mm(R, Ib), R.T)
    eye = np.eye(3, dtype=dt)
    for j, Ip in ((1, c[_I1]), (2, c[_I2])):
        u = mv(R, dirs[j - 1])
        uu = np.outer(u, u)
        # A thin rod: I_perp across, I_axial along its own axis.
        Iw[j] = Ip * (eye - uu) + c[_IAX] * uu
    return Iw


@njit(cache=True)
def _masses(c):
    return np.array([c[_MB], c[_M1], c[_M2]])


@njit(cache=True)
def mass_matrix(q, c):
    """M(q), (8, 8), paper eq. (15) with errata 2."""
    R, _, Jv, Jw, _, dirs = jacobians(q, c)
    Iw = _world_inertias(R, dirs, c)
    return _assemble_mass(Jv, Jw, Iw, _masses(c))


@njit(cache=True)
def _assemble_mass(Jv, Jw, Iw, m):
    M = np.zeros((8, 8), Jv.dtype)
    eye = np.eye(3, dtype=Jv.dtype)
    for j in range(3):
        _add_congruence(M, Jv[j], eye, m[j])
        _add_congruence(M, Jw[j], Iw[j], 1.0)
    return M


@njit(cache=True)
def potential_energy(q, c):
    """U(q) = g Σ m_j e₃ᵀ p_j (paper eq. (12), z up)."""
    R = rotation(q[3], q[4], q[5])
    _, _, _, _, r1, r2, _ = link_geometry(q[6], q[7], c)
    z1 = q[2] + R[2, 0] * r1[0] + R[2, 1] * r1[1] + R[2, 2] * r1[2]
    z2 = q[2] + R[2, 0] * r2[0] + R[2, 1] * r2[1] + R[2, 2] * r2[2]
    return c[_G] * (c[_MB] * q[2] + c[_M1] * z1 + c[_M2] * z2)


@njit(cache=True)
def velocity_products(q, qd, R, T, Jv, coms, dirs, c):
    """The velocity-product accelerations of each body at q̈ = 0, and its angular velocity.

    Returns a0 (3, 3) = J̇_v,j q̇ (COM), al0 (3, 3) = J̇_ω,j q̇ and w (3, 3) = ω_j, one row
    per body (body, link 1, link 2), world frame. They are quadratic in q̇ (w linear).
    """
    phid, thd, psd = qd[3], qd[4], qd[5]
    th, ps = q[4], q[5]
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ps), np.sin(ps)
    # α⁰ of the body: Ṫ Φ̇ (the part of ω̇ that does not involve Φ̈).
    alpha_b = np.array(
        [
            (-sp * psd * ct - cp * st * thd) * phid - cp * psd * thd,
            (cp * psd * ct - sp * st * thd) * phid - sp * psd * thd,
            -ct * thd * phid,
        ]
    )
    omega_b = mv(T, qd[3:6])
    Ra = -R[:, 1]
    z1d, z2d = qd[6], qd[7]
    L1, L2 = c[_L1], c[_L2]
    a0 = np.zeros((3, 3))
    al0 = np.zeros((3, 3))
    w = np.zeros((3, 3))
    w[0] = omega_b
    al0[0] = alpha_b
    for j in (1, 2):
        rate = z1d if j == 1 else z1d + z2d
        w[j] = omega_b + Ra * rate
        # d/dt (R a) = ω × (R a): the joint axis turns with the body.
        al0[j] = alpha_b + cross(omega_b, Ra) * rate
        Rr = mv(R, coms[j - 1])
        Rrd = Jv[j][:, 6] * z1d + Jv[j][:, 7] * z2d  # R ṙ_j = R J_t,j ζ̇
        # r̈_j at ζ̈ = 0, in B: each link direction turns at its absolute rate.
        if j == 1:
            rdd0 = -0.5 * L1 * z1d * z1d * dirs[0]
        else:
            rdd0 = -L1 * z1d * z1d * dirs[0] - 0.5 * L2 * (z1d + z2d) ** 2 * dirs[1]
        a0[j] = (
            cross(alpha_b, Rr)
            + cross(omega_b, cross(omega_b, Rr))
            + 2.0 * cross(omega_b, Rrd)
            + mv(R, rdd0)
        )
    return a0, al0, w


@njit(cache=True)
def mass_matrix_and_bias(q, qd, c):
    """M(q) (8, 8), the bias C(q, q̇) q̇ + G(q) (8,), and G(q) (8,) alone."""
    R, T, Jv, Jw, coms, dirs = jacobians(q, c)
    Iw = _world_inertias(R, dirs, c)
    m = _masses(c)
    a0, al0, w = velocity_products(q, qd, R, T, Jv, coms, dirs, c)
    M = _assemble_mass(Jv, Jw, Iw, m)
    h = np.zeros(8)
    G = np.zeros(8)
    for j in range(3):
        G += c[_G] * m[j] * Jv[j][2, :]
        add_transpose_product(h, Jv[j], a0[j], m[j])
        add_transpose_product(h, Jw[j], mv(Iw[j], al0[j]) + cross(w[j], mv(Iw[j], w[j])), 1.0)
    h += G
    return M, h, G


@njit(cache=True)
def check_state(q, qd):
    """Refuse non-finite states and the Euler singularity θ = ±90° (docs/conventions.md)."""
    for i in range(8):
        if not np.isfinite(q[i]):
            raise ValueError("q: state must be finite")
        if not np.isfinite(qd[i]):
            raise ValueError("qd: state must be finite")
    if abs(np.cos(q[4])) < 1e-6:
        raise ValueError("q[4] (theta): Euler-angle singularity at theta = +-90 deg")
