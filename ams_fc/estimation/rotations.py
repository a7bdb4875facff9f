"""Rotation helpers of the estimator: unit quaternions, SO(3) exp/log, Z-Y-X Euler angles.

Conventions (docs/conventions.md): a quaternion is ``(w, x, y, z)`` and rotates body B vectors
into the world W, ``R = Rz(ψ) Ry(θ) Rx(φ)``. Products are Hamilton's, ``q ⊗ p``, so that
``R(q ⊗ p) = R(q) R(p)``.

The exponential map takes a rotation vector ``r`` (axis × angle, rad) to the rotation by
|r| about r/|r| (Solà, *Quaternion kinematics for the error-state Kalman filter*, 2017,
eqs. (101), (77)):

    Exp(r) = (cos(|r|/2), sin(|r|/2) r/|r|),            Log = its inverse on |angle| ≤ π

The hot paths (one call per IMU sample) work on Python floats and tuples, which is cheaper
than numpy for 3- and 4-vectors; the results that feed matrix algebra are numpy arrays.
Those the IMU prediction uses are also ``register_jitable``: plain Python when called from
Python, compiled into the prediction kernel of :mod:`.vehicle_ekf` (the same operations, so
the same bits).
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

__all__ = [
    "Quaternion",
    "euler_from_rotation",
    "euler_rates",
    "quat_exp",
    "quat_from_euler",
    "quat_multiply",
    "quat_normalize",
    "quat_to_rotation",
    "rotation_from_euler",
    "rotation_log",
    "skew",
]

Quaternion = tuple[float, float, float, float]

#: Below this angle (rad) the series expansions replace sin(x)/x and friends.
_SMALL_ANGLE = 1e-8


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


def rotation_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(ψ) Ry(θ) Rx(φ), body to world."""
    return quat_to_rotation(quat_from_euler(phi, theta, psi))


def euler_from_rotation(R: np.ndarray) -> np.ndarray:
    """[φ θ ψ] (3,) of R = Rz(ψ) Ry(θ) Rx(φ): φ = atan2(R₂₁, R₂₂), θ = −asin R₂₀,
    ψ = atan2(R₁₀, R₀₀); θ ∈ [−π/2, π/2], φ and ψ in (−π, π]."""
    r20 = min(1.0, max(-1.0, float(R[2, 0])))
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
