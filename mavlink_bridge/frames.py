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
``[φ, θ, ψ]``. They return new float64 arrays and never modify their input. What holds in
either frame pair (Euler angles ↔ matrices ↔ quaternions) is :mod:`ams_common.rotations`.

Nothing else in the project converts between these frames; if a module needs NED or FRD,
it calls this one (docs/conventions.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "FLIP",
    "euler_ned_to_nwu",
    "euler_nwu_to_ned",
    "flu_to_frd",
    "frd_to_flu",
    "ned_to_nwu",
    "nwu_to_ned",
    "quaternion_ned_to_nwu",
    "quaternion_nwu_to_ned",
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
