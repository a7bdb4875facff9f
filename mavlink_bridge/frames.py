"""THE conversion between the project's frames (world NWU, body FLU) and MAVLink's (NED, FRD).

Inside the project the world frame W is x north, y west, z up and the body frame B is
x forward, y left, z up (docs/conventions.md). PX4 and MAVLink use NED (x north, y east, z down)
and FRD (x forward, y right, z down). Both pairs differ by the same half turn about x::

    F = diag(1, −1, −1) = Rx(π)

so every vector, world or body, converts with one flip::

    v_ned = F v_nwu        v_frd = F v_flu        (and back: F is its own inverse)

A rotation matrix R (body → world, rotates body vectors into world) converts by
similarity, R_ned = F R_nwu F, because R_ned (F v_flu) must equal F (R_nwu v_flu).

For Z-Y-X Euler angles, R = Rz(ψ) Ry(θ) Rx(φ), the half turn about x commutes with Rx and
reverses the other two axes: F Rz(ψ) F = Rz(−ψ), F Ry(θ) F = Ry(−θ), hence::

    φ_frd = φ        θ_frd = −θ        ψ_ned = −ψ

For unit quaternions q = (w, x, y, z) (Hamilton, body → world), conjugating by the
quaternion of Rx(π), (0, 1, 0, 0), flips the y and z parts::

    q_ned = (w, x, −y, −z)

The flips add ``+ 0.0``: it leaves every number as it is except that the −0.0 a sign flip
makes of a zero becomes 0.0, so messages and logs never show "−0.0".

All functions take array-likes and are vectorized over leading axes: vectors ``(..., 3)``,
matrices ``(..., 3, 3)``, quaternions ``(..., 4)``, Euler triples ``(..., 3)`` as
``[φ, θ, ψ]``. They return new float64 arrays and never modify their input.

Nothing else in the project converts between these frames; if a module needs NED or FRD,
it calls this one (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "FLIP",
    "euler_from_rotation",
    "euler_ned_to_nwu",
    "euler_nwu_to_ned",
    "flu_to_frd",
    "frd_to_flu",
    "ned_to_nwu",
    "nwu_to_ned",
    "quaternion_from_rotation",
    "quaternion_ned_to_nwu",
    "quaternion_nwu_to_ned",
    "rotation_from_euler",
    "rotation_from_quaternion",
    "rotation_ned_to_nwu",
    "rotation_nwu_to_ned",
]

#: F = diag(1, −1, −1): the one flip between NWU/FLU and NED/FRD (read-only).
FLIP = np.diag([1.0, -1.0, -1.0])
FLIP.setflags(write=False)

_SIGNS = np.array([1.0, -1.0, -1.0])  # diagonal of F, for elementwise products
_FLIP_OUTER = np.outer(_SIGNS, _SIGNS)  # (F R F)ᵢⱼ = Fᵢᵢ Fⱼⱼ Rᵢⱼ
_QUAT_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])  # (w, x, y, z) → (w, x, −y, −z)


def _last_axis(value: ArrayLike, n: int, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n:
        raise ValueError(f"{what}: expected shape (..., {n}), got {a.shape}")
    return a


def _matrices(value: ArrayLike, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim < 2 or a.shape[-2:] != (3, 3):
        raise ValueError(f"{what}: expected shape (..., 3, 3), got {a.shape}")
    return a


# -- vectors ------------------------------------------------------------------------------
def nwu_to_ned(v: ArrayLike) -> np.ndarray:
    """World vector(s) NWU → NED: ``F v`` (north stays, west → east, up → down)."""
    return _last_axis(v, 3, "vector") * _SIGNS + 0.0


def ned_to_nwu(v: ArrayLike) -> np.ndarray:
    """World vector(s) NED → NWU: ``F v`` (F is its own inverse)."""
    return _last_axis(v, 3, "vector") * _SIGNS + 0.0


def flu_to_frd(v: ArrayLike) -> np.ndarray:
    """Body vector(s) FLU → FRD: ``F v`` (forward stays, left → right, up → down)."""
    return _last_axis(v, 3, "vector") * _SIGNS + 0.0


def frd_to_flu(v: ArrayLike) -> np.ndarray:
    """Body vector(s) FRD → FLU: ``F v``."""
    return _last_axis(v, 3, "vector") * _SIGNS + 0.0


# -- rotation matrices --------------------------------------------------------------------
def rotation_nwu_to_ned(R: ArrayLike) -> np.ndarray:
    """Body→world rotation(s) FLU→NWU → FRD→NED: ``F R F``.

    Elementwise, (F R F)ᵢⱼ = Fᵢᵢ Fⱼⱼ Rᵢⱼ, which is what is computed (no matrix products).
    """
    return _matrices(R, "rotation") * _FLIP_OUTER + 0.0


def rotation_ned_to_nwu(R: ArrayLike) -> np.ndarray:
    """Body→world rotation(s) FRD→NED → FLU→NWU: ``F R F``."""
    return _matrices(R, "rotation") * _FLIP_OUTER + 0.0


# -- Euler angles (Z-Y-X, R = Rz(ψ) Ry(θ) Rx(φ)) --------------------------------------------
def euler_nwu_to_ned(euler: ArrayLike) -> np.ndarray:
    """``[φ, θ, ψ]`` of the FLU→NWU attitude → the FRD→NED attitude's: ``[φ, −θ, −ψ]``.

    The same sign pattern converts Euler *rates* ``[φ̇, θ̇, ψ̇]``. ψ ∈ (−π, π] maps to
    [−π, π): both name the same heading.
    """
    return _last_axis(euler, 3, "euler") * _SIGNS + 0.0


def euler_ned_to_nwu(euler: ArrayLike) -> np.ndarray:
    """``[φ, θ, ψ]`` FRD→NED → FLU→NWU: ``[φ, −θ, −ψ]`` (its own inverse)."""
    return _last_axis(euler, 3, "euler") * _SIGNS + 0.0


def rotation_from_euler(euler: ArrayLike) -> np.ndarray:
    """``R = Rz(ψ) Ry(θ) Rx(φ)`` for ``[φ, θ, ψ]`` (any frame pair: the formula is the same)."""
    e = _last_axis(euler, 3, "euler")
    cf, sf = np.cos(e[..., 0]), np.sin(e[..., 0])
    ct, st = np.cos(e[..., 1]), np.sin(e[..., 1])
    cp, sp = np.cos(e[..., 2]), np.sin(e[..., 2])
    R = np.empty(e.shape[:-1] + (3, 3))
    R[..., 0, 0] = cp * ct
    R[..., 0, 1] = cp * st * sf - sp * cf
    R[..., 0, 2] = cp * st * cf + sp * sf
    R[..., 1, 0] = sp * ct
    R[..., 1, 1] = sp * st * sf + cp * cf
    R[..., 1, 2] = sp * st * cf - cp * sf
    R[..., 2, 0] = -st
    R[..., 2, 1] = ct * sf
    R[..., 2, 2] = ct * cf
    return R


def euler_from_rotation(R: ArrayLike) -> np.ndarray:
    """``[φ, θ, ψ]`` with ``R = Rz(ψ) Ry(θ) Rx(φ)``, φ, ψ ∈ (−π, π], θ ∈ [−π/2, π/2].

    At θ = ±π/2 (gimbal lock) only φ ∓ ψ is defined; the split returned there is
    arbitrary but still reproduces R.
    """
    m = _matrices(R, "rotation")
    phi = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    theta = -np.arcsin(np.clip(m[..., 2, 0], -1.0, 1.0))  # clip: rounding can pass ±1
    psi = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([phi, theta, psi], axis=-1)


# -- quaternions (w, x, y, z), Hamilton, body → world ----------------------------------------
def quaternion_nwu_to_ned(q: ArrayLike) -> np.ndarray:
    """FLU→NWU attitude quaternion(s) → FRD→NED: ``(w, x, −y, −z)``.

    This is q_F ⊗ q ⊗ q_F* with q_F = (0, 1, 0, 0) the quaternion of F = Rx(π), i.e.
    exactly the quaternion of ``F R(q) F``. Norm and the sign of w are preserved.
    """
    return _last_axis(q, 4, "quaternion") * _QUAT_SIGNS + 0.0


def quaternion_ned_to_nwu(q: ArrayLike) -> np.ndarray:
    """FRD→NED attitude quaternion(s) → FLU→NWU: ``(w, x, −y, −z)``."""
    return _last_axis(q, 4, "quaternion") * _QUAT_SIGNS + 0.0


def rotation_from_quaternion(q: ArrayLike) -> np.ndarray:
    """Rotation matrix of the quaternion(s) ``(w, x, y, z)``, normalized first."""
    a = _last_axis(q, 4, "quaternion")
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(~(n > 0.0)):
        raise ValueError("quaternion: must be finite and non-zero")
    w, x, y, z = np.moveaxis(a / n, -1, 0)
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - w * z)
    R[..., 0, 2] = 2.0 * (x * z + w * y)
    R[..., 1, 0] = 2.0 * (x * y + w * z)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - w * x)
    R[..., 2, 0] = 2.0 * (x * z - w * y)
    R[..., 2, 1] = 2.0 * (y * z + w * x)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def quaternion_from_rotation(R: ArrayLike) -> np.ndarray:
    """Unit quaternion(s) ``(w, x, y, z)`` of rotation matrices, canonical sign ``w ≥ 0``.

    Shepperd's method: of the four candidates (4w², 4x², 4y², 4z² from the trace and the
    diagonal) the largest is taken as the pivot, so no division by a small number occurs
    anywhere on SO(3). The canonical sign makes the map a function (q and −q are the same
    attitude), which is what round-trip tests and logs want.
    """
    m = _matrices(R, "rotation")
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4 w², 4 x², 4 y², 4 z² up to a common constant: pick the largest as the pivot.
    cand = np.stack(
        [
            1.0 + m00 + m11 + m22,
            1.0 + m00 - m11 - m22,
            1.0 - m00 + m11 - m22,
            1.0 - m00 - m11 + m22,
        ],
        axis=-1,
    )
    pivot = np.argmax(cand, axis=-1)
    s = 2.0 * np.sqrt(np.maximum(np.take_along_axis(cand, pivot[..., None], -1)[..., 0], 0.0))
    d21, d02, d10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    a01, a02, a12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    # Row k: (w, x, y, z) by the formulas of pivot k (s = 4 × that component). Every row is
    # finite (s ≥ 2 on SO(3)); the pivot's row is the well-conditioned one and is kept.
    rows = np.stack(
        [
            np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=-1),
            np.stack([d21 / s, 0.25 * s, a01 / s, a02 / s], axis=-1),
            np.stack([d02 / s, a01 / s, 0.25 * s, a12 / s], axis=-1),
            np.stack([d10 / s, a02 / s, a12 / s, 0.25 * s], axis=-1),
        ],
        axis=-2,
    )
    q = np.take_along_axis(rows, pivot[..., None, None], axis=-2)[..., 0, :]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)
