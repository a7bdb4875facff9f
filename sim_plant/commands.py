"""Actuator commands the plant accepts, validated at the boundary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ams_common.typed_config import all_finite

__all__ = ["RotorCommand", "WrenchCommand", "as_vector"]


def as_vector(name: str, value: object, n: int) -> np.ndarray:
    """``value`` as a finite float64 array of shape (n,), else ``ValueError`` naming it."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"{name}: must be finite, got {arr}")
    return arr


@dataclass(frozen=True, slots=True)
class RotorCommand:
    """`firmware` fidelity: what motor controllers and joint servos are told.

    Speeds outside [ω_min, ω_max] and torques beyond the joint limit are clamped by the
    actuator models, as real hardware would; only malformed values are refused.
    """

    rotor_speeds: np.ndarray  # (4,) rad/s, PX4 motor order
    joint_torques: np.ndarray  # (2,) N m

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor_speeds", as_vector("rotor_speeds", self.rotor_speeds, 4))
        object.__setattr__(self, "joint_torques", as_vector("joint_torques", self.joint_torques, 2))


@dataclass(frozen=True, slots=True)
class WrenchCommand:
    """`paper` fidelity: the paper's inputs U₁…U₄, τ₁, τ₂ applied directly (eq. (18))."""

    thrust: float  # U₁, N, along +z_B
    moments: np.ndarray  # (3,) [U₂ U₃ U₄], N m, body frame
    joint_torques: np.ndarray  # (2,) N m

    def __post_init__(self) -> None:
        object.__setattr__(self, "thrust", float(as_vector("thrust", [self.thrust], 1)[0]))
        object.__setattr__(self, "moments", as_vector("moments", self.moments, 3))
        object.__setattr__(self, "joint_torques", as_vector("joint_torques", self.joint_torques, 2))
