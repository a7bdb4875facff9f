"""Public dynamics API of the aerial manipulator (docs/conventions.md, "Public dynamics API").

    M(q) q̈ + C(q, q̇) q̇ + G(q) = τ                                   paper eq. (13)

q = [X Y Z φ θ ψ ζ₁ ζ₂] (m, rad), q̇ its time derivative (Euler *rates*), τ = [F_W, τ_Φ, τ_ζ]
(N, N m). Every function takes numpy arrays of shape (8,) and an optional
:class:`~ams_common.vehicle.VehicleParams` (default: Table I). Two compiled forms of the same
model serve it: :mod:`ams_common.rigid_body` (Jacobians and Newton–Euler, generic in the
number type so that complex-step derivatives work, and shared with the controller's
regressor) and :mod:`ams_common.generated_dynamics` (scalar code generated from the
symbolic model by ``tools/codegen_dynamics.py``, allocation-free: the hot path). Tests
hold them to agree to rounding. This module validates input and adds what is not on the
simulator's hot path (the Christoffel matrix, energies).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ams_common import generated_dynamics as generated
from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.vehicle import VehicleParams

__all__ = [
    "bias",
    "body_moment_to_tau",
    "coriolis_matrix",
    "end_effector_position",
    "forward_dynamics",
    "gravity_vector",
    "kinetic_energy",
    "mass_matrix",
    "potential_energy",
    "total_energy",
]

_DEFAULT = VehicleParams()


@lru_cache(maxsize=64)
def _packed(params: VehicleParams) -> np.ndarray:
    return rb.pack(params)  # read-only: shared by every call


def _constants(params: VehicleParams | None) -> np.ndarray:
    return _packed(_DEFAULT if params is None else params)


def _vector(name: str, value: object, n: int = 8) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    return arr


def _state(q: object, qd: object | None = None) -> tuple[np.ndarray, np.ndarray]:
    q = _vector("q", q)
    qd = np.zeros(8) if qd is None else _vector("qd", qd)
    rb.check_state(q, qd)  # finite, and θ away from ±90°
    return q, qd


def forward_dynamics(q, qd, tau, params: VehicleParams | None = None) -> np.ndarray:
    """q̈ (8,) = M⁻¹ (τ − C q̇ − G)."""
    tau = _vector("tau", tau)
    if not np.isfinite(tau).all():
        raise ValueError("tau: must be finite")
    q, qd = _state(q, qd)
    qdd = np.empty(8)
    generated.forward_dynamics_into(q, qd, tau, _constants(params), qdd)
    return qdd


def mass_matrix(q, params: VehicleParams | None = None) -> np.ndarray:
    """M(q), (8, 8), symmetric positive definite (paper eq. (15), errata 2)."""
    q, _ = _state(q)
    return rb.mass_matrix(q, _constants(params))


def bias(q, qd, params: VehicleParams | None = None) -> np.ndarray:
    """C(q, q̇) q̇ + G(q), (8,)."""
    q, qd = _state(q, qd)
    return rb.mass_matrix_and_bias(q, qd, _constants(params))[1]


def gravity_vector(q, params: VehicleParams | None = None) -> np.ndarray:
    """G(q) = ∂U/∂q, (8,) (paper eq. (17))."""
    q, qd = _state(q)
    return rb.mass_matrix_and_bias(q, qd, _constants(params))[2]


_COMPLEX_STEP = 1e-30


def mass_matrix_derivatives(q, params: VehicleParams | None = None) -> np.ndarray:
    """∂M/∂q_i for i = 0..7, shape (8, 8, 8) with [i] = ∂M/∂q_i.

    Exact to rounding by the complex-step method, M(q + i h e_i) = M + i h ∂M/∂q_i + O(h²):
    there is no subtraction, so h can be tiny and no truncation error survives. M does not
    depend on position, so the first three slices are zero.
    """
    q, _ = _state(q)
    c = _constants(params)
    dM = np.zeros((8, 8, 8))
    for i in range(3, 8):
        qc = q.astype(np.complex128)
        qc[i] += 1j * _COMPLEX_STEP
        dM[i] = rb.mass_matrix(qc, c).imag / _COMPLEX_STEP
    return dM


def coriolis_matrix(q, qd, params: VehicleParams | None = None) -> np.ndarray:
    """C(q, q̇), (8, 8), from Christoffel symbols of the first kind (errata 3):

        c_kj = Σ_i ½ (∂m_kj/∂q_i + ∂m_ki/∂q_j − ∂m_ij/∂q_k) q̇_i

    With this choice Ṁ − 2C is skew-symmetric, and C q̇ + G equals :func:`bias`.
    """
    q, qd = _state(q, qd)
    dM = mass_matrix_derivatives(q, params)  # dM[i, k, j] = ∂m_kj/∂q_i
    term1 = np.einsum("ikj,i->kj", dM, qd)
    term2 = np.einsum("jki,i->kj", dM, qd)  # ∂m_ki/∂q_j
    term3 = np.einsum("kij,i->kj", dM, qd)  # ∂m_ij/∂q_k
    return 0.5 * (term1 + term2 - term3)


def kinetic_energy(q, qd, params: VehicleParams | None = None) -> float:
    """½ q̇ᵀ M(q) q̇ (paper eq. (14))."""
    q, qd = _state(q, qd)
    return 0.5 * float(qd @ rb.mass_matrix(q, _constants(params)) @ qd)


def potential_energy(q, params: VehicleParams | None = None) -> float:
    """U(q) = g Σ m_j z_j (paper eq. (12), z up, zero at Z = 0)."""
    q, _ = _state(q)
    return float(rb.potential_energy(q, _constants(params)))


def total_energy(q, qd, params: VehicleParams | None = None) -> float:
    return kinetic_energy(q, qd, params) + potential_energy(q, params)


def end_effector_position(q, params: VehicleParams | None = None) -> np.ndarray:
    """Tip of link 2 in W (m), shape (3,)."""
    q, _ = _state(q)
    c = _constants(params)
    R = rotation(q[3], q[4], q[5])
    r_ee = rb.link_geometry(q[6], q[7], c)[6]
    return q[0:3] + R @ r_ee


def body_moment_to_tau(q, M_B, params: VehicleParams | None = None) -> np.ndarray:
    """Euler-angle generalized force of a body-frame moment: τ_Φ = Wᵀ M_B (errata 4), (3,).

    ``params`` is accepted for a uniform signature; the map depends on the attitude only.
    """
    q, _ = _state(q)
    M_B = _vector("M_B", M_B, 3)
    if not np.isfinite(M_B).all():
        raise ValueError("M_B: must be finite")
    return rb.body_rate_matrix(q[3], q[4]).T @ M_B
