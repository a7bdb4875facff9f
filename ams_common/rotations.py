"""Rotations, the one home of the project's rotation math: Z-Y-X Euler angles, rotation
matrices, unit quaternions, SO(3) exp/log.

Conventions (docs/conventions.md): ``R = Rz(ψ) Ry(θ) Rx(φ)`` maps body vectors into the
world; a quaternion is ``(w, x, y, z)`` and rotates body vectors into the world too; products
are Hamilton's, ``q ⊗ p``, so that ``R(q ⊗ p) = R(q) R(p)``. Nothing here knows a frame
*pair*: the formulas hold for NWU/FLU and NED/FRD alike, and the one conversion between
those pairs is ``mavlink_bridge.frames``.

The exponential map takes a rotation vector ``r`` (axis × angle, rad) to the rotation by
|r| about r/|r| (Solà, *Quaternion kinematics for the error-state Kalman filter*, 2017,
eqs. (101), (77)):

    Exp(r) = (cos(|r|/2), sin(|r|/2) r/|r|),            Log = its inverse on |angle| ≤ π

Two layers, one implementation of each formula:

- Scalar kernels for the hot paths (one call per IMU sample, per physics step). They work
  on Python floats and tuples, cheaper than numpy for 3- and 4-vectors. :func:`rotation` is
  compiled (``@njit``) and generic in the number type, so the compiled dynamics kernels and
  complex-step derivatives call it; the quaternion helpers the EKF prediction uses are
  ``register_jitable``: plain Python when called from Python, compiled into the prediction
  kernel of :mod:`ams_fc.estimation.vehicle_ekf` (the same operations, so the same bits).
- Array forms (``rotation_from_euler``, ``rotation_from_quaternion``,
  ``quaternion_from_rotation``, and :func:`euler_from_rotation` for stacks) for messages,
  logs and tests: they validate shapes, accept ``(..., 3)``, ``(..., 3, 3)`` or
  ``(..., 4)`` and apply the scalar kernels element by element.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit
from numba.extending import register_jitable
from numpy.typing import ArrayLike

__all__ = [
    "Quaternion",
    "euler_from_rotation",
    "euler_rates",
    "quat_exp",
    "quat_from_euler",
    "quat_from_rotation",
    "quat_multiply",
    "quat_normalize",
    "quat_to_rotation",
    "quaternion_from_rotation",
    "rotation",
    "rotation_from_euler",
    "rotation_from_quaternion",
    "rotation_log",
    "skew",
]

Quaternion = tuple[float, float, float, float]

#: Below this angle (rad) the series expansions replace sin(x)/x and friends.
_SMALL_ANGLE = 1e-8


# -- scalar kernels ---------------------------------------------------------------------------
@njit(cache=True)
def rotation(phi, theta, psi):
    """R = Rz(ψ) Ry(θ) Rx(φ) (3, 3), body to world."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    R = np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )
    return R


@register_jitable
def skew(v: np.ndarray | list[float]) -> np.ndarray:
    """[v]×, the matrix with [v]× u = v × u."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


@register_jitable
def quat_multiply(q: Quaternion, p: Quaternion) -> Quaternion:
    """Hamilton product q ⊗ p (Solà eq. (12))."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = p
    return (
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    )


@register_jitable
def quat_exp(rx: float, ry: float, rz: float) -> Quaternion:
    """Exp(r): the unit quaternion of rotation vector r = (rx, ry, rz), rad."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < _SMALL_ANGLE:
        # sin(a/2)/a = 1/2 − a²/48 + …; the quadratic term is below rounding here.
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * rx, k * ry, k * rz)


@register_jitable
def quat_normalize(q: Quaternion) -> Quaternion:
    """q / |q| with w ≥ 0 (the same attitude always has the same representative)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


@register_jitable
def quat_to_rotation(q: Quaternion) -> np.ndarray:
    """R(q), the (3, 3) rotation matrix of unit quaternion q (Solà eq. (115))."""
    w, x, y, z = q
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.array(
        [
            [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
            [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
            [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
        ]
    )


def quat_from_rotation(m: ArrayLike) -> Quaternion:
    """Unit quaternion (w, x, y, z) of rotation matrix ``m`` (nested sequence or (3, 3)).

    Shepperd's method: the trace branch while tr R > 0 (then 4w² = 1 + tr R > 1), else the
    branch of the largest diagonal element, so no division by a small number occurs
    anywhere on SO(3). The sign is the branch's (not canonical): see
    :func:`quaternion_from_rotation`.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Log(R): the rotation vector (3,) of rotation matrix R, angle in [0, π].

    θ = atan2(|v|, (tr R − 1)/2) with v = vee(R − Rᵀ)/2 = sin θ · axis; near θ = π (where
    v vanishes) the axis is read from a column of R + I, which is 2 a aᵀ at θ = π.
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    vx, vy, vz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    angle = math.atan2(s, c)
    if s < _SMALL_ANGLE and c < 0.0:  # θ ≈ π: axis from the largest column of R + I
        diag = (r00, r11, r22)
        i = diag.index(max(diag))
        col = np.array([R[0, i], R[1, i], R[2, i]])
        col[i] += 1.0
        axis = col / np.linalg.norm(col)
        return angle * axis
    k = 1.0 if s < _SMALL_ANGLE else angle / s  # θ / sin θ → 1
    return np.array([k * vx, k * vy, k * vz])


def quat_from_euler(phi: float, theta: float, psi: float) -> Quaternion:
    """Quaternion of R = Rz(ψ) Ry(θ) Rx(φ): q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ), with w ≥ 0."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return quat_normalize(
        (
            cp * ct * cf + sp * st * sf,
            cp * ct * sf - sp * st * cf,
            cp * st * cf + sp * ct * sf,
            sp * ct * cf - cp * st * sf,
        )
    )


def _euler_of_matrix(R: np.ndarray) -> np.ndarray:
    """φ = atan2(R₂₁, R₂₂), θ = −asin R₂₀, ψ = atan2(R₁₀, R₀₀) of one (3, 3) matrix."""
    r20 = min(1.0, max(-1.0, float(R[2, 0])))  # clip: rounding can pass ±1
    return np.array(
        [
            math.atan2(float(R[2, 1]), float(R[2, 2])),
            -math.asin(r20),
            math.atan2(float(R[1, 0]), float(R[0, 0])),
        ]
    )


def euler_rates(euler: np.ndarray, omega_body: np.ndarray) -> np.ndarray:
    """Φ̇ = W(Φ)⁻¹ ω_b, the inverse of ω_b = W Φ̇ with W = [[1, 0, −sθ], [0, cφ, sφcθ],
    [0, −sφ, cφcθ]] (errata 4):

        W⁻¹ = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]]

    Singular at θ = ±90° (cos θ = 0), like the Euler angles themselves.
    """
    phi, theta, _ = euler.tolist()
    p, q, r = omega_body.tolist()
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([p + (sf * q + cf * r) * tt, cf * q - sf * r, (sf * q + cf * r) / ct])


# -- array forms ------------------------------------------------------------------------------
def _array(value: ArrayLike, shape: tuple[int, ...], what: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim < len(shape) or a.shape[a.ndim - len(shape) :] != shape:
        dims = ", ".join(str(n) for n in shape)
        raise ValueError(f"{what}: expected shape (..., {dims}), got {a.shape}")
    return a


def _each(
    fn: Callable[[np.ndarray], ArrayLike], a: np.ndarray, n_in: int, out: tuple[int, ...]
) -> np.ndarray:
    """fn applied to every trailing ``n_in``-dimensional item of ``a``; results of shape
    ``out`` stacked over the same leading axes."""
    lead = a.shape[: a.ndim - n_in]
    items = a.reshape((-1, *a.shape[a.ndim - n_in :]))
    result = np.empty((len(items), *out))
    for i, item in enumerate(items):
        result[i] = fn(item)
    return result.reshape(lead + out)


def rotation_from_euler(euler: ArrayLike) -> np.ndarray:
    """``R = Rz(ψ) Ry(θ) Rx(φ)`` (..., 3, 3) of ``[φ, θ, ψ]`` triples (..., 3)."""
    e = _array(euler, (3,), "euler")
    return _each(lambda x: rotation(x[0], x[1], x[2]), e, 1, (3, 3))


def euler_from_rotation(R: ArrayLike) -> np.ndarray:
    """``[φ, θ, ψ]`` (..., 3) with ``R = Rz(ψ) Ry(θ) Rx(φ)``; θ ∈ [−π/2, π/2], φ and ψ in
    (−π, π].

    At θ = ±π/2 (gimbal lock) only φ ∓ ψ is defined; the split returned there is
    arbitrary but still reproduces R. One (3, 3) matrix takes the direct path (the
    estimator calls this at its output rate).
    """
    if isinstance(R, np.ndarray) and R.shape == (3, 3):
        return _euler_of_matrix(R)  # the estimator's call, without the conversions below
    m = _array(R, (3, 3), "rotation")
    if m.ndim == 2:
        return _euler_of_matrix(m)
    return _each(_euler_of_matrix, m, 2, (3,))


def rotation_from_quaternion(q: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions ``(w, x, y, z)`` (..., 4), normalized
    first; ``ValueError`` for a zero or non-finite quaternion."""
    a = _array(q, (4,), "quaternion")
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(~(n > 0.0)) or not np.isfinite(n).all():
        raise ValueError("quaternion: must be finite and non-zero")
    return _each(lambda x: quat_to_rotation(tuple(x.tolist())), a / n, 1, (3, 3))


def quaternion_from_rotation(R: ArrayLike) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` (..., 4) of rotation matrices (..., 3, 3), with the
    canonical sign w ≥ 0: q and −q are the same attitude, and the canonical one makes the
    map a function, which round trips and logs want."""
    m = _array(R, (3, 3), "rotation")
    return _each(lambda x: quat_normalize(quat_from_rotation(x.tolist())), m, 2, (4,))
