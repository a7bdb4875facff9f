"""Physical description of the aerial manipulator: Table I of the paper and docs/conventions.md.

One dataclass describes a vehicle. The plant holds the *truth* instance; the flight
controller holds its own *nominal* instance (``truth.with_mass_error(δ)`` in the scored
runs). They are separate objects on purpose: the uncertainty the adaptive laws must absorb
is exactly the difference between the two.

Units are SI throughout; vectors are in the body frame B (x forward, y left, z up).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ams_common.typed_config import require, require_positive


@dataclass(frozen=True)
class RotorParams:
    """Four rotors in PX4's quad-X layout (numbering and spin directions as PX4)."""

    arm_length: float = 0.25  # m, body COM to rotor hub
    k_f: float = 1.1e-5  # N/(rad/s)^2, thrust = k_f ω²
    km_over_kf: float = 0.016  # m, drag torque = k_m ω² with k_m = km_over_kf · k_f
    omega_min: float = 0.0  # rad/s
    omega_max: float = 1300.0  # rad/s
    tau_motor: float = 0.02  # s, first-order motor lag

    def __post_init__(self) -> None:
        require_positive(self.arm_length, "arm_length")
        require_positive(self.k_f, "k_f")
        require_positive(self.km_over_kf, "km_over_kf")
        require_positive(self.omega_min, "omega_min", allow_zero=True)
        require_positive(self.omega_max, "omega_max")
        require(self.omega_max > self.omega_min, "omega_max", "must exceed omega_min")
        require_positive(self.tau_motor, "tau_motor")

    @property
    def k_m(self) -> float:
        return self.km_over_kf * self.k_f


@dataclass(frozen=True)
class VehicleParams:
    """Quadrotor body + 2-link arm (paper Table I; docs/conventions.md for the rest)."""

    m_b: float = 2.8  # kg
    I_b: tuple[float, float, float] = (12e-3, 12e-3, 16e-3)  # kg m², principal, about the COM
    m1: float = 0.1  # kg
    m2: float = 0.1  # kg
    L1: float = 0.15  # m
    L2: float = 0.15  # m
    I1: float = 1.875e-4  # kg m², link 1 about its COM, perpendicular to the rod
    I2: float = 1.875e-4  # kg m², link 2 likewise
    I_axial: float = 0.0  # kg m², each link about its own axis (thin rod: ~0)
    arm_base: tuple[float, float, float] = (0.0, 0.0, -0.05)  # m, joint-1 axis in B
    g: float = 9.81  # m/s²
    joint_torque_limit: float = 2.0  # N m, each joint
    rotors: RotorParams = field(default_factory=RotorParams)

    def __post_init__(self) -> None:
        for name in ("m_b", "m1", "m2", "L1", "L2", "I1", "I2", "g", "joint_torque_limit"):
            require_positive(getattr(self, name), name)
        require_positive(self.I_b, "I_b")
        require_positive(self.I_axial, "I_axial", allow_zero=True)
        ixx, iyy, izz = self.I_b
        # A rigid body's principal moments obey the triangle inequality.
        require(
            ixx + iyy >= izz and iyy + izz >= ixx and izz + ixx >= iyy,
            "I_b",
            f"principal moments {self.I_b} violate the triangle inequality",
        )

    @property
    def total_mass(self) -> float:
        return self.m_b + self.m1 + self.m2

    def with_mass_error(self, delta: float) -> VehicleParams:
        """The controller's nominal copy: every mass scaled by (1 + δ) (paper §IV).

        Inertias are left as they are: the paper's uncertainty is in mass, and the inner
        loop learns its inertial parameters online anyway.
        """
        require(-1.0 < delta < 10.0, "mass_error", f"must be in (-1, 10), got {delta}")
        s = 1.0 + delta
        return dataclasses.replace(self, m_b=self.m_b * s, m1=self.m1 * s, m2=self.m2 * s)

    def with_payload(self, mass: float) -> VehicleParams:
        """The vehicle after the gripper takes a point payload of ``mass`` kg at the tip.

        Within the model's thin-rod links (COM at mid-length, docs/conventions.md) the payload
        joins link 2: its mass adds to m₂ and its inertia about the link's centre,
        mass · (L₂/2)², to I₂.
        """
        require(mass >= 0.0, "payload_mass", f"must be non-negative, got {mass}")
        return dataclasses.replace(
            self, m2=self.m2 + mass, I2=self.I2 + mass * (0.5 * self.L2) ** 2
        )

    def hover_rotor_speed(self) -> float:
        """ω at which four rotors carry the whole vehicle: m g = 4 k_f ω²."""
        return (self.total_mass * self.g / (4.0 * self.rotors.k_f)) ** 0.5


# PX4 quad-X: motor k sits at angle ANGLES[k] from +x (FLU, counter-clockwise seen from
# above) and spins SPIN[k] (+1 counter-clockwise seen from above, -1 clockwise).
# 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW (docs/conventions.md).
_ROTOR_ANGLES_DEG = (-45.0, 135.0, 45.0, -135.0)
ROTOR_SPIN = (1, 1, -1, -1)


def rotor_positions(rotors: RotorParams) -> np.ndarray:
    """Rotor hub positions in B (FLU), (4, 3), m, PX4 motor order."""
    a = np.deg2rad(_ROTOR_ANGLES_DEG)
    return rotors.arm_length * np.column_stack([np.cos(a), np.sin(a), np.zeros(4)])


def allocation_matrix(rotors: RotorParams) -> np.ndarray:
    """(4, 4) map from rotor thrusts [T₁..T₄] (N) to [U₁ (N), M_x, M_y, M_z (N m)] in B.

    Thrust acts along +z_B at each hub: M = r × (0, 0, T) = (y T, −x T, 0). A rotor spinning
    counter-clockwise seen from above is driven by a +z torque, so its reaction on the body
    is −k_m ω² = −(k_m/k_f) T about z_B.
    """
    r = rotor_positions(rotors)
    spin = np.asarray(ROTOR_SPIN, dtype=float)
    return np.vstack([np.ones(4), r[:, 1], -r[:, 0], -rotors.km_over_kf * spin])


def moment_authority(vehicle: VehicleParams) -> np.ndarray:
    """The rotors' moment authority about each body axis at hover, (3,) N m, FLU.

    Per axis a: the largest |M_a| the four rotors can produce about that axis alone — the
    collective thrust held at the weight m g, the other two moments zero, every rotor's
    thrust within [k_f ω_min², k_f ω_max²] — taken in the weaker of the two directions.
    A small linear program over the rotor thrusts (the map is :func:`allocation_matrix`),
    so it holds for any rotor layout and limits; for the symmetric quad-X it is the closed
    form 4 ΔT · lever, ΔT = min(T_max − T_hover, T_hover − T_min), lever = arm/√2 (roll,
    pitch) or k_m/k_f (yaw).
    """
    from scipy.optimize import linprog  # once per run: not worth scipy's import at start-up

    rotors = vehicle.rotors
    A = allocation_matrix(rotors)
    bounds = [(rotors.k_f * rotors.omega_min**2, rotors.k_f * rotors.omega_max**2)] * 4
    authority = np.empty(3)
    for axis in range(3):
        others = [1 + k for k in range(3) if k != axis]
        a_eq = A[[0, *others]]
        b_eq = [vehicle.total_mass * vehicle.g, 0.0, 0.0]
        reach = []
        for sign in (1.0, -1.0):  # maximise ±M_a
            lp = linprog(-sign * A[1 + axis], A_eq=a_eq, b_eq=b_eq, bounds=bounds)
            reach.append(max(-lp.fun, 0.0) if lp.status == 0 else 0.0)
        authority[axis] = min(reach)
    return authority
