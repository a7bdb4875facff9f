"""Reference trajectories of the scenarios: quintic climbs, circles with smooth phase ramps,
and the arm's joint references by planar inverse kinematics.

Every trajectory is a pure function of time returning a :class:`Reference` with analytic
first and second derivatives (the outer loop's feed-forward needs r̈, the inner loop ζ̈_d).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tools.linalg import solve

__all__ = [
    "CircleTiming",
    "Reference",
    "ee_circle_joint_reference",
    "planar_ik",
    "quintic",
    "ramped_phase",
]


@dataclass(frozen=True, slots=True)
class Reference:
    """Position r (3,) in W with ṙ, r̈; joint angles ζ_d (2,) with ζ̇_d, ζ̈_d; yaw ψ*."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    joints: np.ndarray
    joint_rates: np.ndarray
    joint_accelerations: np.ndarray
    yaw: float = 0.0


def quintic(t: float, duration: float) -> tuple[float, float, float]:
    """s(t), ṡ, s̈ of the rest-to-rest quintic 10τ³ − 15τ⁴ + 6τ⁵, τ = t/T (clamped)."""
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    x = t / duration
    s = x**3 * (10 - 15 * x + 6 * x**2)
    ds = 30 * x**2 * (1 - x) ** 2 / duration
    dds = 60 * x * (1 - 3 * x + 2 * x**2) / duration**2
    return s, ds, dds


@dataclass(frozen=True)
class CircleTiming:
    """Phase φ(t) of a circle: rate ramps 0 → Ω over ``ramp`` s, holds, ramps back to 0.

    The ramp is a smoothstep in the *rate* (3x² − 2x³), so φ̈ is continuous and starts and
    ends at zero: the circle's acceleration is continuous throughout. The cruise time is
    chosen so that exactly ``laps`` turns are made.
    """

    period: float
    laps: int
    ramp: float

    @property
    def rate(self) -> float:
        return 2.0 * np.pi / self.period

    @property
    def duration(self) -> float:
        # φ_total = Ω (ramp/2 + cruise + ramp/2) = 2π laps
        return self.laps * self.period + self.ramp


def ramped_phase(t: float, timing: CircleTiming) -> tuple[float, float, float]:
    """φ, φ̇, φ̈ at time t since the circle's start (clamped to [0, duration])."""
    w, T, D = timing.rate, timing.ramp, timing.duration
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= D:
        return 2.0 * np.pi * timing.laps, 0.0, 0.0

    def up(tau: float) -> tuple[float, float, float]:
        # rate w·(3x² − 2x³), x = tau/T; its integral and derivative
        x = tau / T
        return w * T * (x**3 - 0.5 * x**4), w * (3 * x**2 - 2 * x**3), w * 6 * x * (1 - x) / T

    if t < T:
        return up(t)
    if t <= D - T:
        return w * T / 2 + w * (t - T), w, 0.0
    p, v, a = up(D - t)  # the ramp down mirrors the ramp up
    return 2.0 * np.pi * timing.laps - p, v, -a


def planar_ik(x: float, z: float, L1: float, L2: float, elbow_up: bool = True) -> np.ndarray:
    """ζ = (ζ₁, ζ₂) placing the tip at (x, z) relative to joint 1 in the arm's plane.

    Link directions are (sin ζ, −cos ζ) with ζ the absolute angle (docs/conventions.md);
    ``elbow_up`` picks the branch ζ₂ < 0. Raises ValueError if the point is out of reach.
    """
    d = -z  # distance below the joint
    c2 = (x * x + d * d - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    if not -1.0 <= c2 <= 1.0:
        raise ValueError(f"ik: point ({x:.3f}, {z:.3f}) m is out of the arm's reach")
    z2 = -np.arccos(c2) if elbow_up else np.arccos(c2)
    z1 = np.arctan2(x, d) - np.arctan2(L2 * np.sin(z2), L1 + L2 * np.cos(z2))
    return np.array([z1, z2])


def _tip_jacobian(zeta: np.ndarray, L1: float, L2: float) -> np.ndarray:
    """d(x, z)/dζ of the tip (x, z) = (L₁ s₁ + L₂ s₁₂, −L₁ c₁ − L₂ c₁₂)."""
    a1, a12 = zeta[0], zeta[0] + zeta[1]
    return np.array(
        [
            [L1 * np.cos(a1) + L2 * np.cos(a12), L2 * np.cos(a12)],
            [L1 * np.sin(a1) + L2 * np.sin(a12), L2 * np.sin(a12)],
        ]
    )


def ee_circle_joint_reference(
    centre: tuple[float, float],
    radius: float,
    phase: tuple[float, float, float],
    L1: float,
    L2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ζ_d, ζ̇_d, ζ̈_d for a tip moving on a circle in the arm's plane (x fwd, z up of B).

    The tip is at centre + radius (sin φ, −cos φ): φ = 0 is the lowest point.
    ζ̇ = J⁻¹ ẋ and ζ̈ = J⁻¹ (ẍ − J̇ ζ̇) from the planar Jacobian.
    """
    phi, dphi, ddphi = phase
    s, c = np.sin(phi), np.cos(phi)
    p = np.array([centre[0] + radius * s, centre[1] - radius * c])
    dp = radius * np.array([c, s]) * dphi
    ddp = radius * (np.array([-s, c]) * dphi**2 + np.array([c, s]) * ddphi)
    zeta = planar_ik(p[0], p[1], L1, L2)
    J = _tip_jacobian(zeta, L1, L2)
    zeta_dot = solve(J, dp)
    a1d, a12d = zeta_dot[0], zeta_dot[0] + zeta_dot[1]
    a1, a12 = zeta[0], zeta[0] + zeta[1]
    # J̇ ζ̇: differentiate each column along the motion
    Jdot_zd = np.array(
        [
            -L1 * np.sin(a1) * a1d * zeta_dot[0] - L2 * np.sin(a12) * a12d * a12d,
            L1 * np.cos(a1) * a1d * zeta_dot[0] + L2 * np.cos(a12) * a12d * a12d,
        ]
    )
    zeta_ddot = solve(J, ddp - Jdot_zd)
    return zeta, zeta_dot, zeta_ddot
