"""Inner loop: nonlinear adaptive control of attitude + arm (paper eqs. (34)–(40), errata 8).

For α = [φ θ ψ ζ₁ ζ₂] and a desired α_d (with α̇_d, α̈_d from the command filter):

    α̃ = α − α_d,   s = α̃̇ + v,   v = sat(Λ α̃)                          eq. (36)
    α̇_r = α̇_d − v,   α̈_r = α̈_d − v̇                                   eq. (37)
    u_AMS = Y'(α, α̇, α̇_r, α̈_r) θ̂ − K_D s                               eq. (39)
    θ̂̇ = −Γ_θ Y'ᵀ s                                                       eq. (40)

with the exact regressor of :mod:`ams_fc.control.regressor` (θ: the eight inertial
parameters the 5-DOF dynamics are truly linear in, errata 8). Beyond the paper:

- The reference velocity's feedback part is saturated per axis, v = sat(Λ α̃) at
  ``rate_max`` (v̇ = Λ α̃̇ inside the limit, 0 on it) — PX4's ``MC_*RATE_MAX`` in this law's
  terms. Inside the limit this is the paper's law. A large error (a heading knocked away by
  a torque the rotors cannot answer, errata 4's wrapped yaw error jumping by 2π) then asks
  for at most ``rate_max`` back, the short way, instead of a rate Λ·π that flips sign with
  the wrap: spinning at 14 rad/s, the unsaturated P term alternated between braking and
  driving the spin, and the vehicle turned four more times before it stopped. The
  sliding-variable dynamics below do not change, so neither does the argument.
- ``joint_bandwidth`` (> 0): the joints' block of K_D is ω_ζ M̂_ζζ(ζ), the nominal arm's
  joint-space inertia at the current pose times a bandwidth, instead of diag(K_D₄, K_D₅).
  The arm's inertia is nearly singular — with joint 1 free the elbow's effective inertia
  M₇₇ − M₆₇²/M₆₆ is a fifth of M₇₇ — so a diagonal K_D puts the arm's fast mode
  (an eigenvalue of M⁻¹K_D) at 270–400 rad/s, where the arm filter's lag and the 2 ms
  period make it ring: the elbow's limit cycle on 12-bit encoders, hanging at ζ ≈ 0. Shaped
  by M̂_ζζ every joint mode sits at ω_ζ. ω_ζ M̂_ζζ is symmetric positive definite, so
  V̇ = −sᵀ K_D(α) s ≤ 0 below holds as for a constant K_D.
- ``estimate_disturbance``: five constant-torque columns join the regressor, so the law
  also learns a slowly varying generalized torque d̂ (θ̂̇ = −Γ_d s for those): the scored
  disturbance torque and what the model leaves out act through the same channel. This is
  the inner-loop counterpart of the outer loop's D̂.
- ``coupling_feedforward``: the body's desired translational acceleration enters Y'
  (the arm's reaction to the body's own motion, M_αp p̈, is linear in θ as well); on by
  the `paper` fidelity's profile, off on the rotors (their delay margin, the field below).
- e-modification (σ‖s‖(θ̂ − θ_nominal), as in the outer loop) and projection: θ̂ is kept in
  a box around the nominal values (and d̂ within ±d_max), the standard projection operator
  for a diagonal Γ, so estimates stay physical and bounded whatever the excitation.

The update is Lyapunov-based: with V = ½ sᵀ M₅ s + ½ θ̃ᵀ Γ⁻¹ θ̃ and the skew symmetry of
Ṁ₅ − 2C₅ (errata 3), V̇ = −sᵀ K_D s ≤ 0 (paper §III-B).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.typed_config import require, require_positive
from ams_common.vehicle import VehicleParams
from ams_fc.control.adaptive_laws import box_projection, e_modification_step
from ams_fc.control.regressor import N_THETA, THETA_NAMES, regressor, theta_of
from ams_fc.params import param

__all__ = ["InnerLoopConfig", "InnerLoopOutput", "NonlinearAdaptiveController"]

Vec5 = tuple[float, float, float, float, float]
_AXES = ("roll", "pitch", "yaw", "joint 1", "joint 2")  # [φ θ ψ ζ₁ ζ₂]
_AXIAL = THETA_NAMES.index("I_axial")


@dataclass(frozen=True)
class InnerLoopConfig:
    """Gains per axis [φ θ ψ ζ₁ ζ₂]; adaptation per parameter (THETA_NAMES order)."""

    # Defaults for real rotors (docs/firmware.md, "The adaptive stack on the actuators it
    # drives"): with the motor lag compensated (ams_fc.control.motor_lag) the body axes meet
    # the margin rule of tools/loop_margins.py — phase margin ≥ 30°, gain margin ≥ 8 dB
    # with 3 ms of loop delay: crossovers of 78 (roll), 74 (pitch, yaw) rad/s — and the
    # whole stack flies 5 ms of added loop delay within 2× (tools/delay_tolerance.py): a HIL
    # wire's 2 ms of jitter each way on top of a real-time link's own 1–2 ms. Roll and pitch
    # at K_D 1.8, Λ 30 (crossover 110 rad/s) met the rule but diverged at 4 ms
    # (docs/network_faults.md). The slowly varying disturbance torque is left to d̂, an
    # integral on s (Gamma_d). Without actuator dynamics (the `paper` fidelity) other gains
    # apply: tools/params/paper.toml. The joints are damped through the arm's inertia
    # (joint_bandwidth, module doc).
    Lambda: Vec5 = param(  # 1/s, Λ_s (eq. (36))
        (20.0, 20.0, 15.0, 25.0, 30.0), "Sliding-surface gain Lambda_s (eq. (36))", "1/s",
        min=0.1, max=200.0, labels=_AXES,
    )  # fmt: skip
    # the limit of sat(Λ α̃): PX4's MC_ROLLRATE_MAX … MC_YAWRATE_MAX (the baseline's values),
    # and the joints' own
    rate_max: Vec5 = param(
        (6.0, 6.0, 3.0, 8.0, 8.0), "Reference-velocity feedback limit (sat of Lambda_s error)",
        "rad/s", min=0.1, max=50.0, labels=_AXES,
    )  # fmt: skip
    K_D: Vec5 = param(  # N m s, K_D (eq. (39))
        (1.2, 1.2, 1.1, 0.1, 0.03), "Damping gain K_D (eq. (39))", "N m s",
        min=1e-4, max=50.0, labels=_AXES,
    )  # fmt: skip
    # ω_ζ: > 0 replaces K_D's joint entries by ω_ζ M̂_ζζ(ζ) (see the module doc); 0 keeps the
    # paper's diagonal K_D for the joints. 50 rather than 60: with the body's loops the arm's
    # mode at 60 rad/s took part in the divergence at 6 ms of delay.
    joint_bandwidth: float = param(
        50.0,
        "Joint damping bandwidth (K_D joint block = bandwidth x arm inertia; 0: diagonal)",
        "rad/s",
        min=0.0,
        max=500.0,
    )
    Gamma: tuple[float, ...] = param(  # Γ_θ (eq. (40))
        (2e-5, 2e-5, 2e-5, 1e-6, 1e-6, 1e-7, 2e-3, 2e-3),
        "Inertia-parameter adaptation rate Gamma_theta (eq. (40))", min=0.0, max=1.0,
        labels=THETA_NAMES,
    )  # fmt: skip
    theta_min_ratio: float = param(  # projection box: [ratio · nominal, …]
        0.25, "Projection box lower side (fraction of nominal theta)", min=0.01, max=0.99
    )
    theta_max_ratio: float = param(  # … and the upper side
        4.0, "Projection box upper side (multiple of nominal theta)", min=1.01, max=100.0
    )
    axial_inertia_max: float = param(  # kg m², box for I_axial (nominal 0)
        1e-4, "Projection bound of the axial inertia I_axial", "kg m^2", min=0.0, max=1.0
    )
    estimate_disturbance: bool = param(True, "Estimate the disturbance torques d_hat")
    # The joints' rates: a 0.2 kg payload taken by the gripper is a step of gravity torque
    # that d̂ is the fastest to answer, but d̂̇ = −Γ_d s is an integral on s and acts as a
    # stiffness Γ_d / M̂: for the elbow at 1.0 (M₇₇ = 7.5e-4 kg m²) 1300 s⁻², as stiff as
    # the joint loop's own ω_ζ Λ_ζ, and the arm diverged with 6 ms of loop delay. The elbow
    # at 0.5 (its Λ 30 instead of 25 answers the payload instead) and the shoulder at 1.0
    # (its M₆₆ is 7.6× the elbow's: 180 s⁻²) fly 5 ms within 2× and keep pickup's ζ in its
    # goal; docs/network_faults.md has the search.
    Gamma_d: Vec5 = param(  # adaptation rate of d̂
        (10.0, 10.0, 1.0, 1.0, 0.5), "Disturbance adaptation rate Gamma_d", min=0.0,
        max=1e4, labels=_AXES,
    )  # fmt: skip
    disturbance_max: Vec5 = param(  # N m, |d̂| ≤ d_max
        (5.0, 5.0, 5.0, 2.0, 2.0), "Disturbance estimate bound |d_hat|", "N m", min=0.01,
        max=100.0, labels=_AXES,
    )  # fmt: skip
    # Off on the rotors: with 6 ms of loop delay the body's desired acceleration in Y'
    # coupled the body's and the arm's loops into divergence, and the five-seed sweep meets
    # the same goals without it. The `paper` fidelity keeps it (tools/params/paper.toml).
    coupling_feedforward: bool = param(False, "Feed forward the arm-body coupling torques")
    # e-modification of eq. (40), toward the nominal θ (as in the outer loop, errata 6):
    # without it noise and unmodelled torques make θ̂ wander to the walls of its box.
    sigma: float = param(0.5, "e-modification of the inertia estimates sigma", min=0.0, max=100.0)

    def __post_init__(self) -> None:
        for name in ("Lambda", "rate_max", "K_D", "Gamma_d", "disturbance_max"):
            require_positive(getattr(self, name), name, allow_zero=name == "Gamma_d")
        require_positive(self.joint_bandwidth, "joint_bandwidth", allow_zero=True)
        require(len(self.Gamma) == N_THETA, "Gamma", f"needs {N_THETA} entries")
        require_positive(self.Gamma, "Gamma", allow_zero=True)
        require(0.0 < self.theta_min_ratio < 1.0, "theta_min_ratio", "must be in (0, 1)")
        require(self.theta_max_ratio > 1.0, "theta_max_ratio", "must exceed 1")
        require_positive(self.axial_inertia_max, "axial_inertia_max", allow_zero=True)
        require_positive(self.sigma, "sigma", allow_zero=True)


@dataclass(frozen=True, slots=True)
class InnerLoopOutput:
    tau: np.ndarray  # (5,) generalized forces on [φ θ ψ ζ₁ ζ₂] (N m)
    s: np.ndarray  # (5,) the sliding variable
    error: np.ndarray  # (5,) α − α_d (rad), yaw wrapped


@njit(cache=True)
def _wrap(angle: float) -> float:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


class LawConstants(NamedTuple):
    """What the compiled law reads besides the state, by name (one argument to unbox)."""

    Lambda: np.ndarray  # (5,) 1/s, Λ_s
    rate_max: np.ndarray  # (5,) rad/s, the saturation of v = sat(Λ α̃)
    K_D: np.ndarray  # (5,) N m s
    joint_bandwidth: float  # 1/s, ω_ζ of the joints' inertia-shaped damping (0: off)
    Gamma: np.ndarray  # (8,) Γ_θ, diagonal
    Gamma_d: np.ndarray  # (5,) d̂'s rates
    d_max: np.ndarray  # (5,) N m, |d̂| ≤ d_max
    sigma: float  # e-modification of θ̂
    theta_nominal: np.ndarray  # (8,) θ⁰, the anchor of the e-modification
    theta_lo: np.ndarray  # (8,) θ̂'s projection box
    theta_hi: np.ndarray  # (8,)
    estimate_disturbance: bool
    coupling_feedforward: bool  # p̈_d enters Y' (else the 5-DOF model, p̈ = 0)
    geometry: np.ndarray  # rb.pack(nominal vehicle)


@njit(cache=True)
def law_step(alpha, alpha_dot, alpha_d, alpha_d_dot, alpha_d_ddot, p_ddot, dt, adapt,
              theta_hat, d_hat, law):  # fmt: skip
    """Eqs. (36)–(40) as in the module docstring, with the constants ``law``
    (:class:`LawConstants`); returns (τ, s, α̃, θ̂⁺, d̂⁺).

    Compiled because it runs at 500 Hz on 5-vectors, where numpy's per-call overhead is
    the whole cost; ``adaptive``'s compiled inner-loop step calls it. The operations and
    their order are numpy's (``@`` is the same BLAS gemv, the norm is √(s·s) as
    ``np.linalg.norm`` computes it), so results are the same to the last bit.
    """
    p_coupled = np.zeros(3)  # p̈ of the model: the desired one, or 0 (the 5-DOF model)
    if law.coupling_feedforward:
        for i in range(3):
            p_coupled[i] = p_ddot[i]
    err = alpha - alpha_d
    err[2] = _wrap(err[2])
    err_dot = alpha_dot - alpha_d_dot
    v = law.Lambda * err
    v_dot = law.Lambda * err_dot
    for i in range(v.shape[0]):  # v = sat(Λ α̃): constant, so v̇ = 0, on the limit
        if abs(v[i]) > law.rate_max[i]:
            v[i] = law.rate_max[i] if v[i] > 0.0 else -law.rate_max[i]
            v_dot[i] = 0.0
    s = err_dot + v
    v_r = alpha_d_dot - v
    a_r = alpha_d_ddot - v_dot
    Y = regressor(alpha, alpha_dot, v_r, a_r, p_coupled, law.geometry)
    tau = Y @ theta_hat - law.K_D * s
    if law.joint_bandwidth > 0.0:  # K_D's joint block ω_ζ M̂_ζζ(ζ): M_ζζ depends on ζ alone
        q = np.zeros(8)
        q[6:8] = alpha[3:5]
        M = rb.mass_matrix(q, law.geometry)
        for i in range(3, 5):  # α index i is q index 3 + i
            damping = M[3 + i, 6] * s[3] + M[3 + i, 7] * s[4]  # (M̂_ζζ s_ζ)_i
            tau[i] += law.K_D[i] * s[i] - law.joint_bandwidth * damping
    if law.estimate_disturbance:
        tau = tau + d_hat
    if adapt:
        if law.estimate_disturbance:
            d_hat = box_projection(d_hat - dt * law.Gamma_d * s, -law.d_max, law.d_max)
        # eq. (40) with the e-modification, then projection onto the box (valid for a
        # diagonal Γ)
        theta = e_modification_step(
            theta_hat,
            Y.T @ s,
            np.sqrt(np.dot(s, s)),
            law.Gamma,
            law.sigma,
            law.theta_nominal,
            dt,
        )
        theta_hat = box_projection(theta, law.theta_lo, law.theta_hi)
    return tau, s, err, theta_hat, d_hat


class NonlinearAdaptiveController:
    def __init__(self, nominal: VehicleParams, config: InnerLoopConfig | None = None) -> None:
        self.config = config or InnerLoopConfig()
        c = self.config
        self._geometry = rb.pack(nominal)
        self._Lambda = np.array(c.Lambda)
        self._rate_max = np.array(c.rate_max)
        self._K_D = np.array(c.K_D)
        self._Gamma = np.array(c.Gamma)
        self._Gamma_d = np.array(c.Gamma_d)
        self._d_max = np.array(c.disturbance_max)
        self.theta_nominal = theta_of(nominal)
        self._theta_lo = c.theta_min_ratio * self.theta_nominal
        self._theta_hi = c.theta_max_ratio * self.theta_nominal
        self._theta_lo[_AXIAL] = 0.0  # nominal 0 for thin rods: a box around 0 is [0, max]
        self._theta_hi[_AXIAL] = max(c.axial_inertia_max, self.theta_nominal[_AXIAL])
        self.constants = LawConstants(
            self._Lambda, self._rate_max, self._K_D, float(c.joint_bandwidth), self._Gamma,
            self._Gamma_d, self._d_max, float(c.sigma), self.theta_nominal, self._theta_lo,
            self._theta_hi, bool(c.estimate_disturbance), bool(c.coupling_feedforward),
            self._geometry,
        )  # fmt: skip
        self.reset()

    def reset(self) -> None:
        self.theta_hat = self.theta_nominal.copy()
        self.d_hat = np.zeros(5)

    @property
    def projection_box(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(θ_lo, θ_hi, d_max): the sets the projections keep θ̂ and |d̂| inside."""
        return self._theta_lo.copy(), self._theta_hi.copy(), self._d_max.copy()

    def update(
        self,
        alpha: np.ndarray,
        alpha_dot: np.ndarray,
        alpha_d: np.ndarray,
        alpha_d_dot: np.ndarray,
        alpha_d_ddot: np.ndarray,
        p_ddot: np.ndarray,
        dt: float,
        adapt: bool = True,
    ) -> InnerLoopOutput:
        """One control step; all vectors (5,) except p_ddot (3,), the desired p̈ in W (read
        only with ``coupling_feedforward``).

        ``adapt=False`` freezes θ̂ and d̂ for this step: while the actuators saturate, the
        tracking error no longer measures a model error, and adapting on it winds the
        estimates up (the adaptive counterpart of integrator anti-windup).
        """
        tau, s, err, self.theta_hat, self.d_hat = law_step(
            alpha, alpha_dot, alpha_d, alpha_d_dot, alpha_d_ddot, p_ddot, float(dt), bool(adapt),
            self.theta_hat, self.d_hat, self.constants,
        )  # fmt: skip
        return InnerLoopOutput(tau=tau, s=s, error=err)
