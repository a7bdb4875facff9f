"""Ground contact at the landing gear: unilateral spring–dampers with stick–slip friction.

The vehicle stands on four feet (points fixed in B). A foot below the ground plane
z = ``ground_z`` pushes back with

    F_n = max(0, k · depth − c · ż_foot)                     (never pulls: no sticking)
    F_t = −k_t (p_foot − anchor) − c_t v_t,  |F_t| ≤ μ F_n   (stick, else slip)

The anchor is where the foot touched down; while |F_t| would exceed μ F_n the foot slips
and the anchor is dragged along (:func:`update_anchors`, once per step), so the friction
is Coulomb's with a stiff static regime: a landed vehicle holds still under wind instead
of creeping, as a merely viscous (regularized) friction would let it.
The force enters the equations of motion through the foot's Jacobian,
τ = [F, Tᵀ ((R f) × F), 0] (paper eq. (9) with the foot in place of a COM).

The contact modes are stiff: a foot pressing or sliding against the body's small pitch
inertia has an effective mass of only 0.07–0.24 kg, so near the ground the plant divides
its step into ``substeps`` (|λ dt| must stay well inside RK4's stability region, < 2.8);
in flight the step is whole and costs nothing extra. With the defaults the vehicle sits on
the ground without sinking (0.37 mm static deflection) or bouncing (the normal damping is
near critical per foot). Only the feet touch the ground:
the arm is assumed to clear it (the default gear is taller than the arm hangs at ζ = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.typed_config import require, require_finite, require_positive

__all__ = [
    "ContactConfig",
    "contact_generalized_force",
    "lowest_foot_height",
    "new_anchors",
    "update_anchors",
]


@dataclass(frozen=True)
class ContactConfig:
    enabled: bool = True
    ground_z: float = 0.0  # m, height of the ground plane in W
    feet: tuple[tuple[float, float, float], ...] = (
        (0.15, -0.15, -0.40),
        (-0.15, 0.15, -0.40),
        (0.15, 0.15, -0.40),
        (-0.15, -0.15, -0.40),
    )  # m, foot points in B
    stiffness: float = 2.0e4  # N/m per foot, normal
    damping: float = 250.0  # N s/m per foot, normal (≈ critical for a quarter of the vehicle)
    friction: float = 0.8  # Coulomb coefficient
    tangential_stiffness: float = 5.0e3  # N/m per foot, while sticking
    tangential_damping: float = 30.0  # N s/m per foot
    substeps: int = 4  # RK4 sub-steps per physics step while a foot is near the ground
    near_ground: float = 0.05  # m: "near" = the lowest foot within this of the ground

    def __post_init__(self) -> None:
        require_finite(self.ground_z, "ground_z")
        require(len(self.feet) >= 3, "feet", "at least three feet are needed to stand")
        for i, foot in enumerate(self.feet):
            require_finite(foot, f"feet[{i}]")
        require_positive(self.stiffness, "stiffness")
        require_positive(self.damping, "damping", allow_zero=True)
        require_positive(self.friction, "friction", allow_zero=True)
        require_positive(self.tangential_stiffness, "tangential_stiffness")
        require_positive(self.tangential_damping, "tangential_damping", allow_zero=True)
        require(1 <= self.substeps <= 64, "substeps", f"must be in 1..64, got {self.substeps}")
        require_positive(self.near_ground, "near_ground", allow_zero=True)

    def packed(self) -> tuple[np.ndarray, np.ndarray]:
        """(feet (n, 3), [enabled, ground_z, k, c, μ, k_t, c_t]) for the kernels."""
        coeffs = np.array(
            [
                float(self.enabled),
                self.ground_z,
                self.stiffness,
                self.damping,
                self.friction,
                self.tangential_stiffness,
                self.tangential_damping,
            ]
        )
        return np.array(self.feet, dtype=np.float64), coeffs


def new_anchors(n_feet: int) -> np.ndarray:
    """(n, 2) anchors of feet not touching the ground (NaN: no anchor)."""
    return np.full((n_feet, 2), np.nan)


@njit(cache=True)
def lowest_foot_height(q, feet):
    """Height (W z) of the lowest foot, m."""
    R = rotation(q[3], q[4], q[5])
    lowest = np.inf
    for n in range(feet.shape[0]):
        f = feet[n]
        lowest = min(lowest, q[2] + R[2, 0] * f[0] + R[2, 1] * f[1] + R[2, 2] * f[2])
    return lowest


@njit(cache=True)
def _foot(q, qd, R, T, f):
    """World position and velocity of foot point f (B): p + R f, ṗ + ω × (R f)."""
    r = rb.mv(R, f)
    w = rb.mv(T, qd[3:6])
    return q[0:3] + r, qd[0:3] + rb.cross(w, r), r


@njit(cache=True)
def _foot_force(pos, vel, anchor, coeffs):
    """(F (3,), in contact) of one foot; F_t uses the anchor when there is one."""
    ground_z, k, c, mu, kt, ct = coeffs[1], coeffs[2], coeffs[3], coeffs[4], coeffs[5], coeffs[6]
    force = np.zeros(3)
    depth = ground_z - pos[2]
    if depth <= 0.0:
        return force, False
    fn = k * depth - c * vel[2]
    if fn <= 0.0:
        return force, True
    fx, fy = -ct * vel[0], -ct * vel[1]
    if np.isfinite(anchor[0]):
        fx -= kt * (pos[0] - anchor[0])
        fy -= kt * (pos[1] - anchor[1])
    ft = np.sqrt(fx * fx + fy * fy)
    if ft > mu * fn:  # slipping: Coulomb's limit
        fx *= mu * fn / ft
        fy *= mu * fn / ft
    force[0], force[1], force[2] = fx, fy, fn
    return force, True


@njit(cache=True)
def update_anchors(q, qd, R, T, feet, coeffs, anchors):
    """After a step: anchor feet that touched down, free those that left, drag slipping ones.

    A slipping foot's anchor is moved along the spring so that k_t |p − anchor| = μ F_n:
    the foot sticks again as soon as the load allows.
    """
    if coeffs[0] == 0.0:
        return
    mu, kt = coeffs[4], coeffs[5]
    for n in range(feet.shape[0]):
        pos, vel, _ = _foot(q, qd, R, T, feet[n])
        force, touching = _foot_force(pos, vel, anchors[n], coeffs)
        if not touching:
            anchors[n, 0] = np.nan
            anchors[n, 1] = np.nan
            continue
        if not np.isfinite(anchors[n, 0]):
            anchors[n, 0], anchors[n, 1] = pos[0], pos[1]
            continue
        dx, dy = pos[0] - anchors[n, 0], pos[1] - anchors[n, 1]
        stretch = np.sqrt(dx * dx + dy * dy)
        limit = mu * force[2] / kt
        if stretch > limit:
            anchors[n, 0] = pos[0] - dx * limit / stretch
            anchors[n, 1] = pos[1] - dy * limit / stretch


@njit(cache=True)
def contact_generalized_force(q, qd, R, T, feet, coeffs, anchors):
    """Generalized force (8,) of all feet in contact; zero when airborne or disabled."""
    tau = np.zeros(8)
    if coeffs[0] == 0.0:
        return tau
    for n in range(feet.shape[0]):
        pos, vel, r = _foot(q, qd, R, T, feet[n])
        force, _ = _foot_force(pos, vel, anchors[n], coeffs)
        fx, fy, fn = force[0], force[1], force[2]
        rx, ry, rz = r[0], r[1], r[2]
        tau[0] += fx
        tau[1] += fy
        tau[2] += fn
        # moment about the COM, (R f) × F, mapped to Euler rows by Tᵀ
        mx = ry * fn - rz * fy
        my = rz * fx - rx * fn
        mz = rx * fy - ry * fx
        for i in range(3):
            tau[3 + i] += T[0, i] * mx + T[1, i] * my + T[2, i] * mz
    return tau
