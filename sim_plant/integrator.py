"""The plant's ODE — rigid body, rotors, joint actuators, contact, drag — and its RK4 step.

State x, shape (20,): [q (8), q̇ (8), ω_rotor (4)] in m, rad, rad/s.
Input u, shape (15,), held constant over a step (zero-order hold):

    u[0:4]   INPUT_ROTORS: rotor speed commands (rad/s), PX4 motor order
             INPUT_WRENCH: [U₁ (N), U₂ U₃ U₄ (N m, body moments)] (the paper's inputs)
    u[4:6]   joint torques τ₁, τ₂ (N m)
    u[6:9]   external force on the body COM, W (N)       — the scored disturbance
    u[9:12]  external moment on the body, B (N m)        — the scored disturbance
    u[12:15] wind velocity at the vehicle, W (m/s)       — physical wind, through drag

With INPUT_ROTORS the commands pass through the actuator models: speed commands clamped
to [ω_min, ω_max], first-order motor lag τ_m ω̇ = ω_cmd − ω, thrust k_f ω², drag torque
k_m ω², joint torques clamped to ±limit. With INPUT_WRENCH (the `paper` fidelity) U and τ_ζ
are applied exactly as given and the rotor states stay frozen.

Generalized force (docs/conventions.md, eq. (13)):
    τ = [R e₃ U₁ + F_ext + F_drag,  Wᵀ (M_B + M_ext),  τ_ζ] + τ_contact     (errata 4)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ams_common import generated_dynamics as generated
from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.typed_config import require_positive
from ams_common.vehicle import VehicleParams, allocation_matrix
from sim_plant.contact import ContactConfig, contact_generalized_force, update_anchors

__all__ = [
    "INPUT_ROTORS",
    "INPUT_WRENCH",
    "N_INPUT",
    "N_STATE",
    "AeroConfig",
    "PlantConstants",
    "derivative",
    "rk4_step",
]

N_STATE = 20
N_INPUT = 15
INPUT_ROTORS = 0
INPUT_WRENCH = 1

# Layout of PlantConstants.actuators (read by the kernels by index).
_KF, _WMIN, _WMAX, _TAUM, _JLIM, _DLIN, _DQUAD = range(7)


@dataclass(frozen=True)
class AeroConfig:
    """Isotropic body drag F = −c_lin v_rel − c_quad |v_rel| v_rel, v_rel = ṗ − v_wind.

    Off in the scored runs (the paper has no drag; its disturbance is a force/torque);
    on for users who fly through the physical Dryden wind field.
    """

    linear: float = 0.0  # N s/m
    quadratic: float = 0.0  # N s²/m² (≈ ½ ρ C_d A)

    def __post_init__(self) -> None:
        require_positive(self.linear, "linear", allow_zero=True)
        require_positive(self.quadratic, "quadratic", allow_zero=True)


@dataclass(frozen=True)
class PlantConstants:
    """Everything the kernels need, packed once per configuration."""

    body: np.ndarray  # (N_PARAMS,) see rigid_body.PARAM_FIELDS
    allocation: np.ndarray  # (4, 4) thrusts -> [U1, Mx, My, Mz]
    actuators: np.ndarray  # (7,) k_f, ω_min, ω_max, τ_m, joint limit, drag lin, drag quad
    feet: np.ndarray  # (n, 3) foot points in B
    contact: np.ndarray  # (7,) see ContactConfig.packed

    @classmethod
    def build(
        cls, vehicle: VehicleParams, contact: ContactConfig, aero: AeroConfig
    ) -> PlantConstants:
        r = vehicle.rotors
        feet, coeffs = contact.packed()
        return cls(
            body=rb.pack(vehicle),
            allocation=allocation_matrix(r),
            actuators=np.array(
                [
                    r.k_f,
                    r.omega_min,
                    r.omega_max,
                    r.tau_motor,
                    vehicle.joint_torque_limit,
                    aero.linear,
                    aero.quadratic,
                ]
            ),
            feet=feet,
            contact=coeffs,
        )


@njit(cache=True)
def derivative(x, u, mode, anchors, body, allocation, actuators, feet, contact):
    """ẋ (20,) for state x under input u; ẋ[8:11] is p̈, which the accelerometer needs."""
    q = x[0:8]
    qd = x[8:16]
    omega = x[16:20]
    rb.check_state(q, qd)
    dx = np.zeros(N_STATE)
    wrench = np.zeros(4)  # U1, Mx, My, Mz
    tau_j = np.empty(2)
    if mode == INPUT_ROTORS:
        lo, hi, tau_m, jlim = actuators[_WMIN], actuators[_WMAX], actuators[_TAUM], actuators[_JLIM]
        for k in range(4):
            cmd = min(max(u[k], lo), hi)
            dx[16 + k] = (cmd - omega[k]) / tau_m
            thrust = actuators[_KF] * omega[k] * omega[k]
            for r in range(4):
                wrench[r] += allocation[r, k] * thrust
        for k in range(2):
            tau_j[k] = min(max(u[4 + k], -jlim), jlim)
    else:
        wrench[:] = u[0:4]
        tau_j[:] = u[4:6]

    R = rotation(q[3], q[4], q[5])
    T = rb.euler_rate_matrix(q[4], q[5])
    W = rb.body_rate_matrix(q[3], q[4])
    tau = contact_generalized_force(q, qd, R, T, feet, contact, anchors)
    vrel = qd[0:3] - u[12:15]
    speed = np.sqrt(vrel[0] ** 2 + vrel[1] ** 2 + vrel[2] ** 2)
    drag = -(actuators[_DLIN] + actuators[_DQUAD] * speed) * vrel
    for i in range(3):
        tau[i] += R[i, 2] * wrench[0] + u[6 + i] + drag[i]
        moment = wrench[1 + i] + u[9 + i]
        for j in range(3):
            tau[3 + j] += W[i, j] * moment  # Wᵀ M_B
    tau[6] += tau_j[0]
    tau[7] += tau_j[1]

    dx[0:8] = qd
    # q̈ = M⁻¹ (τ − C q̇ − G) by the generated, allocation-free kernel (docs/model.md)
    generated.forward_dynamics_into(q, qd, tau, body, dx[8:16])
    return dx


@njit(cache=True)
def rk4_step(x, u, mode, dt, anchors, body, allocation, actuators, feet, contact):
    """One classical Runge–Kutta step of length dt with u held (zero-order hold).

    The feet's friction anchors (n, 2) are held over the step too and updated in place
    after it (:func:`sim_plant.contact.update_anchors`).
    """
    a = (anchors, body, allocation, actuators, feet, contact)
    k1 = derivative(x, u, mode, *a)
    k2 = derivative(x + 0.5 * dt * k1, u, mode, *a)
    k3 = derivative(x + 0.5 * dt * k2, u, mode, *a)
    k4 = derivative(x + dt * k3, u, mode, *a)
    x_next = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    q, qd = x_next[0:8], x_next[8:16]
    if np.isfinite(x_next).all():
        R = rotation(q[3], q[4], q[5])
        T = rb.euler_rate_matrix(q[4], q[5])
        update_anchors(q, qd, R, T, feet, contact, anchors)
    return x_next
