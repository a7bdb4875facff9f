"""Outer loop: model reference adaptive control of position (paper eqs. (19)–(33), errata 5–7).

Plant, in the project's z-up world frame (errata 5):

    Ẋ = F X + G_n Δ (u + D),   X = [p, ṗ] (6,),   G_n = [0; I/m_n],   Δ = m_n/m     (19)–(20)

with D = −m g e₃ + d (gravity and any slowly varying force). The reference model comes
from an LQR design on the nominal plant,

    K_xᵀ = −R⁻¹ G_nᵀ P_are,   F_m = F + G_n K_xᵀ,   K_rᵀ = −(H F_m⁻¹ G_n)⁻¹            (22)–(27)

and the reference input is generalized from the paper's position r to the trajectory
r = [r_p, ṙ_p, r̈_p] (9,): the columns of K_r for ṙ and r̈ make the desired trajectory an
exact solution of the reference model (X_m ≡ X_r when they start together), instead of a
model that lags a moving r. For constant r the position columns are exactly eq. (27).

Control and adaptive laws (the leakage is Narendra & Annaswamy's *e-modification*, errata 6):

    u = K̂_xᵀ X + K̂_rᵀ r + D̂                                                         (28)
    K̂̇_x = −Γ_x (X eᵀ P G_n + σ_x ‖e‖ K̂_x)                                           (29)
    K̂̇_r = −Γ_r (r eᵀ P G_n + σ_r ‖e‖ K̂_r)                                           (30)
    D̂̇  = −Γ_d ((eᵀ P G_n)ᵀ + σ_D ‖e‖ D̂)                                             (31)
    F_mᵀ P + P F_m = −Q                                                                (32)

e = X − X_m. Two corrections to the printed laws, both about the leakage:

- Sign: the paper prints "− σ‖e‖K̂" inside the bracket, which after the leading minus
  *grows* K̂ (anti-leakage); a leakage term must oppose the estimate for V̇ to gain the
  −σ‖e‖ tr(K̃ᵀK̂) term, so it is added here.
- Target (``leak_to``): leaking toward zero, as printed, caps what an estimate can learn:
  D̂ must reach −D ≈ m g e₃ ≈ 29 N, but with ePG ∝ e against σ‖e‖D̂ it settles where
  ‖P G_n‖ ≈ σ_D D̂, whatever the error (≈ 25 N with the defaults) — a steady sag under a
  mass error. Leaking toward the nominal design (K⁰, m_n g e₃) keeps the robustness of
  the e-modification without that bias. ``leak_to = "zero"`` gives the printed law.

D̂ learns −D: gravity compensation (m g e₃, errata 5) plus the mean disturbance; it
starts at m_n g e₃. Every estimate is also projected onto a box around its nominal value,
so it stays bounded.

Desired attitude (eq. (33), errata 7): the paper's small-angle formula, or an exact
inversion of the thrust direction b₃ = u/‖u‖ for the given ψ*.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numba import njit
from scipy.linalg import expm, solve_continuous_are, solve_continuous_lyapunov

from ams_common.typed_config import require, require_positive
from ams_fc.control.adaptive_laws import box_projection, e_modification_step
from ams_fc.control.input_transform import limit_force
from ams_fc.params import param

__all__ = [
    "MracConfig",
    "MracController",
    "MracDesign",
    "MracOutput",
    "desired_attitude",
    "first_order_hold",
]

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]


_AXES = ("x", "y", "z")
_STATE_LABELS = ("x", "y", "z", "vx", "vy", "vz")


@dataclass(frozen=True)
class MracConfig:
    # Defaults for real rotors (docs/firmware.md): the reference model and D̂'s learning rate
    # together make, about hover, a PID of poles −5.1 ± 4.4j and −2.2 rad/s (the D̂ law adds
    # an integral and a proportional part, Γ_d P G_n), inside the inner loop's 30 rad/s.
    # The earlier 6000/300 with Γ_d 1500 (−4.1 ± 3.6j, −1.1) missed pickup's Z floor; the
    # stiffer loop needed a touchdown that does not throw the arm (min_lift below, and the
    # commander's ground contact): tests/test_closed_loop.py lands it.
    Q_lqr: Vec6 = param(  # LQR state weights [p, ṗ]
        (10000.0, 10000.0, 10000.0, 800.0, 800.0, 800.0), "Reference-model LQR state weight",
        min=1e-3, max=1e6, labels=_STATE_LABELS,
    )  # fmt: skip
    R_lqr: Vec3 = param(  # LQR input weights (per N²)
        (1.0, 1.0, 1.0), "Reference-model LQR input weight", "1/N^2", min=1e-3, max=1e3,
        labels=_AXES,
    )  # fmt: skip
    Q_lyap: Vec6 = param(  # Q of eq. (32)
        (10.0, 10.0, 10.0, 1.0, 1.0, 1.0), "Lyapunov equation weight Q (eq. (32))",
        min=1e-3, max=1e4, labels=_STATE_LABELS,
    )  # fmt: skip
    Gamma_x: float = param(20.0, "State-gain adaptation rate Gamma_x", min=0.0, max=1e5)
    Gamma_r: float = param(20.0, "Reference-gain adaptation rate Gamma_r", min=0.0, max=1e5)
    Gamma_d: float = param(6000.0, "Disturbance adaptation rate Gamma_d", min=0.0, max=1e6)
    sigma_x: float = param(0.1, "e-modification of the state gains sigma_x", min=0.0, max=10.0)
    sigma_r: float = param(0.1, "e-modification of the reference gains sigma_r", min=0.0, max=10.0)
    # σ_D: the leak pulls D̂ toward the *nominal* weight, which is wrong by the mass error;
    # against the noise's ‖e‖ it holds D̂ off the true weight and the vehicle sags (Z RMS
    # 9 → 5 mm in scenario II when 0.01 → 0.001). The projection bounds D̂ anyway.
    sigma_D: float = param(0.001, "e-modification of the disturbance sigma_D", min=0.0, max=10.0)
    # projection: |K̂ − K⁰| ≤ radius · (|K⁰| + gain_floor)
    gain_radius: float = param(1.0, "Gain projection radius (relative)", min=0.01, max=100.0)
    gain_floor: float = param(1.0, "Gain projection floor", min=0.0, max=100.0)
    disturbance_max: float = param(  # N, |D̂ − m_n g e₃| per axis
        20.0, "Disturbance estimate bound per axis", "N", min=0.1, max=200.0
    )
    leak_to: Literal["nominal", "zero"] = param(  # what the e-modification pulls toward
        "nominal", "e-modification target: the nominal gains or zero"
    )
    attitude: Literal["exact", "small_angle"] = param(  # eq. (33) or its exact inversion
        "exact", "Attitude from the force: exact inversion or small angle (eq. (33))"
    )
    max_tilt_deg: float = param(35.0, "Maximum commanded tilt", "deg", min=5.0, max=80.0)
    # [MPC_THR_MIN] u's lift is floored at this fraction of the nominal weight before its
    # direction becomes the attitude (input_transform.limit_force): after a touchdown the
    # vertical loop asks to pull down, a force no attitude can point.
    min_lift: float = param(0.1, "Minimum lift (fraction of the weight)", min=0.01, max=0.99)

    def __post_init__(self) -> None:
        for name in ("Q_lqr", "R_lqr", "Q_lyap"):
            require_positive(getattr(self, name), name)
        for name in ("Gamma_x", "Gamma_r", "Gamma_d", "sigma_x", "sigma_r", "sigma_D"):
            require_positive(getattr(self, name), name, allow_zero=True)
        require_positive(self.gain_radius, "gain_radius")
        require_positive(self.gain_floor, "gain_floor", allow_zero=True)
        require_positive(self.disturbance_max, "disturbance_max")
        require(0.0 < self.max_tilt_deg < 90.0, "max_tilt_deg", "must be in (0, 90)")
        require(0.0 < self.min_lift < 1.0, "min_lift", "must be in (0, 1)")


@dataclass(frozen=True)
class MracDesign:
    """The nominal design: reference model and Lyapunov matrix (eqs. (22)–(27), (32))."""

    F: np.ndarray  # (6, 6)
    G_n: np.ndarray  # (6, 3)
    H: np.ndarray  # (3, 6)
    K_x: np.ndarray  # (6, 3), paper convention u = K_xᵀ X
    K_r: np.ndarray  # (9, 3), columns for [r_p, ṙ_p, r̈_p]
    F_m: np.ndarray  # (6, 6)
    G_m: np.ndarray  # (6, 9)
    P: np.ndarray  # (6, 6)

    @classmethod
    def build(cls, nominal_mass: float, config: MracConfig) -> MracDesign:
        F = np.zeros((6, 6))
        F[0:3, 3:6] = np.eye(3)
        G_n = np.vstack([np.zeros((3, 3)), np.eye(3) / nominal_mass])
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        Q, R = np.diag(config.Q_lqr), np.diag(config.R_lqr)
        P_are = solve_continuous_are(F, G_n, Q, R)
        K_x = -(np.linalg.solve(R, G_n.T @ P_are)).T  # u = K_xᵀ X = −R⁻¹ G_nᵀ P X
        F_m = F + G_n @ K_x.T
        K_r_pos_T = -np.linalg.inv(H @ np.linalg.solve(F_m, G_n))  # eq. (27)
        # ṙ and r̈ columns: make X_r = [r_p, ṙ_p] a solution of Ẋ_m = F_m X_m + G_m r.
        K_r_T = np.hstack([K_r_pos_T, -K_x[3:6].T, nominal_mass * np.eye(3)])
        G_m = G_n @ K_r_T
        P = solve_continuous_lyapunov(F_m.T, -np.diag(config.Q_lyap))
        return cls(F=F, G_n=G_n, H=H, K_x=K_x, K_r=K_r_T.T, F_m=F_m, G_m=G_m, P=P)


@dataclass(frozen=True, slots=True)
class MracOutput:
    force: np.ndarray  # (3,) N, u_MRAC in W
    euler_d: np.ndarray  # (3,) rad, [φ_d θ_d ψ*]
    accel_ref: np.ndarray  # (3,) m/s², the reference model's acceleration
    error: np.ndarray  # (6,) e = X − X_m


def desired_attitude(
    u: np.ndarray, yaw: float, method: Literal["exact", "small_angle"], max_tilt: float
) -> np.ndarray:
    """[φ_d θ_d ψ*] that point the thrust along u (eq. (33) or its exact inversion)."""
    return _desired_attitude(u, yaw, method == "small_angle", max_tilt)


@njit(cache=True)
def _desired_attitude(u, yaw, small_angle, max_tilt):
    cp, sp = np.cos(yaw), np.sin(yaw)
    norm = max(math.sqrt(np.dot(u, u)), 1e-6)  # np.linalg.norm's own formula
    if small_angle:
        # eq. (33): [θ_d, φ_d] = (1/U₁) [[cψ, sψ], [sψ, −cψ]] [u₁, u₂], U₁ = ‖u‖
        theta = (cp * u[0] + sp * u[1]) / norm
        phi = (sp * u[0] - cp * u[1]) / norm
    else:
        # R e₃ = b₃ with R = Rz(ψ) Ry(θ) Rx(φ): rotate b₃ by −ψ, then read off φ and θ.
        b = u / norm
        bx, by = cp * b[0] + sp * b[1], -sp * b[0] + cp * b[1]
        phi = np.arcsin(_clip(-by, 1.0))
        theta = np.arctan2(bx, b[2])
    return np.array([_clip(phi, max_tilt), _clip(theta, max_tilt), yaw])


@njit(cache=True)
def _clip(x: float, limit: float) -> float:
    """np.clip(x, −limit, limit) for a scalar (NaN stays NaN), without its ~5 µs of overhead."""
    return min(max(x, -limit), limit)


class MracKernelConstants(NamedTuple):
    """What the compiled step reads besides the state, by name (one argument to unbox)."""

    F_m_v: np.ndarray  # (3, 6) the velocity rows of F_m: the reference acceleration
    G_m_v: np.ndarray  # (3, 9) the velocity rows of G_m
    PG: np.ndarray  # (6, 3) P G_n of eqs. (29)–(31)
    Ad: np.ndarray  # (6, 6) the reference model over one step (first_order_hold)
    Bd: np.ndarray  # (6, 9)
    Bd1: np.ndarray  # (6, 9)
    K_x0: np.ndarray  # (6, 3) the nominal design: the leakage's anchors
    K_r0: np.ndarray  # (9, 3)
    D0: np.ndarray  # (3,) N, m_n g e₃
    K_x_lo: np.ndarray  # the projection boxes
    K_x_hi: np.ndarray
    K_r_lo: np.ndarray
    K_r_hi: np.ndarray
    D_lo: np.ndarray
    D_hi: np.ndarray
    gammas: tuple[float, float, float]  # Γ_x, Γ_r, Γ_d
    sigmas: tuple[float, float, float]  # σ_x, σ_r, σ_D
    leak_to_nominal: bool  # the leakage's target: the nominal design (else zero, as printed)
    min_lift: float  # N, the force's vertical floor (input_transform.limit_force)
    max_tilt: float  # rad
    small_angle: bool  # eq. (33) as printed (else its exact inversion)


class MracController:
    """The outer loop, stepped at a fixed rate dt (100 Hz by default)."""

    def __init__(self, nominal_mass: float, g: float, dt: float, config: MracConfig | None = None):
        require_positive(nominal_mass, "nominal_mass")
        require_positive(dt, "dt")
        self.config = c = config or MracConfig()
        self.design = d = MracDesign.build(nominal_mass, c)
        self.dt = dt
        self._gravity_comp = np.array([0.0, 0.0, nominal_mass * g])
        self._PG = d.P @ d.G_n  # (6, 3)
        Ad, Bd, Bd1 = first_order_hold(d.F_m, d.G_m, dt)
        self._K_x_radius = c.gain_radius * (np.abs(d.K_x) + c.gain_floor)
        self._K_r_radius = c.gain_radius * (np.abs(d.K_r) + c.gain_floor)
        lim = c.disturbance_max
        self._kernel_constants = MracKernelConstants(
            F_m_v=d.F_m[3:6].copy(), G_m_v=d.G_m[3:6].copy(), PG=self._PG,
            Ad=np.ascontiguousarray(Ad), Bd=np.ascontiguousarray(Bd),
            Bd1=np.ascontiguousarray(Bd1),
            K_x0=d.K_x, K_r0=d.K_r, D0=self._gravity_comp,
            K_x_lo=d.K_x - self._K_x_radius, K_x_hi=d.K_x + self._K_x_radius,
            K_r_lo=d.K_r - self._K_r_radius, K_r_hi=d.K_r + self._K_r_radius,
            D_lo=self._gravity_comp - lim, D_hi=self._gravity_comp + lim,
            gammas=(float(c.Gamma_x), float(c.Gamma_r), float(c.Gamma_d)),
            sigmas=(float(c.sigma_x), float(c.sigma_r), float(c.sigma_D)),
            leak_to_nominal=c.leak_to == "nominal", min_lift=float(c.min_lift * nominal_mass * g),
            max_tilt=float(np.deg2rad(c.max_tilt_deg)), small_angle=c.attitude == "small_angle",
        )  # fmt: skip
        self.reset()

    def reset(self) -> None:
        d = self.design
        self.K_x_hat = d.K_x.copy()
        self.K_r_hat = d.K_r.copy()
        self.D_hat = self._gravity_comp.copy()
        self.X_m: np.ndarray | None = None  # starts where the vehicle is (bumpless)

    def update(
        self,
        X: np.ndarray,
        r: np.ndarray,
        yaw: float,
        yaw_now: float | None = None,
        adapt: bool = True,
        r_next: np.ndarray | None = None,
    ) -> MracOutput:
        """X = [p, ṗ] (6,) estimated; r = [r_p, ṙ_p, r̈_p] (9,); ψ* (rad).

        ``r_next``: the reference one step ahead (9,), which the reference model is
        propagated toward (a first-order hold); without it r is held over the step, and
        X_m — which the adaptive laws make the vehicle follow — lags a moving reference by
        half a step (5 ms at 100 Hz: 1.5 mm on scenario I's 0.3 m/s circle).

        ``yaw_now``, the current ψ, is the yaw φ_d and θ_d are solved for: what has to be
        right is the thrust direction, and Euler angles point it only together with the
        yaw the vehicle actually has. While yaw tracks ψ* the two agree; when yaw cannot
        follow (too little yaw authority against a disturbance torque) solving for ψ* would
        tilt the thrust the wrong way — up to backwards at 180°. ``adapt=False`` holds the
        estimates (the reference model still runs).
        """
        if self.X_m is None:
            self.X_m = X.copy()
        u, euler_d, accel_ref, e, self.K_x_hat, self.K_r_hat, self.D_hat, self.X_m = _mrac_update(
            X, r, r if r_next is None else r_next, float(yaw),
            float(yaw if yaw_now is None else yaw_now), self.X_m, self.K_x_hat, self.K_r_hat,
            self.D_hat, self._kernel_constants, bool(adapt), self.dt,
        )  # fmt: skip
        return MracOutput(force=u, euler_d=euler_d, accel_ref=accel_ref, error=e)


@njit(cache=True)
def _mrac_update(X, r, r_next, yaw, yaw_now, X_m, K_x_hat, K_r_hat, D_hat, c, adapt, dt):
    """One step of :meth:`MracController.update`, compiled as one call (its Python around
    the step's kernel cost as much as the step): eqs. (28)–(31) and the reference model
    (:func:`_mrac_step`), the force limited to what the thrust can point along
    (``limit_force``), the attitude that points it (eq. (33), errata 7) solved at the
    current yaw, and ψ* as the commanded yaw. Returns (u, [φ_d θ_d ψ*], the reference
    acceleration, e, K̂_x⁺, K̂_r⁺, D̂⁺, X_m⁺)."""
    u, accel_ref, e, K_x, K_r, D, X_m = _mrac_step(
        X, r, r_next, X_m, K_x_hat, K_r_hat, D_hat, c, adapt, dt
    )
    u = limit_force(u, c.min_lift, c.max_tilt)
    euler_d = _desired_attitude(u, yaw_now, c.small_angle, c.max_tilt)
    euler_d[2] = yaw
    return u, euler_d, accel_ref, e, K_x, K_r, D, X_m


@njit(cache=True)
def _mrac_step(X, r, r_next, X_m, K_x_hat, K_r_hat, D_hat, c, adapt, dt):
    """Eqs. (28)–(31) with the projection, and one step of the reference model (26) with r
    going linearly to ``r_next`` over the step (exact for a ramp); returns
    (u, the reference acceleration, e, K̂_x⁺, K̂_r⁺, D̂⁺, X_m⁺) (the estimates unchanged
    unless ``adapt``).

    ``c``: the design's constants (:class:`MracKernelConstants`). Compiled because at
    100 Hz its few dozen small products were numpy's per-call overhead; ``@`` is the same
    BLAS, ‖e‖ is √(e·e) as np.linalg.norm computes it.
    """
    e = X - X_m
    u = K_x_hat.T @ X + K_r_hat.T @ r + D_hat  # eq. (28)
    accel_ref = c.F_m_v @ X_m + c.G_m_v @ r
    if adapt:
        ePG = e @ c.PG  # eᵀ P G_n, (3,)
        en = np.sqrt(np.dot(e, e))
        # the leakage's target: the nominal design, or zero as printed
        if c.leak_to_nominal:
            a_x, a_r, a_d = c.K_x0, c.K_r0, c.D0
        else:
            a_x, a_r, a_d = np.zeros_like(c.K_x0), np.zeros_like(c.K_r0), np.zeros_like(c.D0)
        K_x = e_modification_step(K_x_hat, np.outer(X, ePG), en, c.gammas[0], c.sigmas[0], a_x, dt)
        K_r = e_modification_step(K_r_hat, np.outer(r, ePG), en, c.gammas[1], c.sigmas[1], a_r, dt)
        D = e_modification_step(D_hat, ePG, en, c.gammas[2], c.sigmas[2], a_d, dt)
        # projection onto the boxes around the nominal design
        K_x_hat = box_projection(K_x, c.K_x_lo, c.K_x_hi)
        K_r_hat = box_projection(K_r, c.K_r_lo, c.K_r_hi)
        D_hat = box_projection(D, c.D_lo, c.D_hi)
    return u, accel_ref, e, K_x_hat, K_r_hat, D_hat, c.Ad @ X_m + c.Bd @ r + c.Bd1 @ (r_next - r)


def first_order_hold(
    F: np.ndarray, G: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_d, B_d, B_d1) of ẋ = F x + G r(s) with r going linearly from r_k to r_{k+1} over
    [0, dt]: x_{k+1} = A_d x_k + B_d r_k + B_d1 (r_{k+1} − r_k), exactly, where
    B_d = ∫₀^dt e^{F(dt−s)} G ds (the zero-order hold's) and B_d1 = ∫₀^dt e^{F(dt−s)} G s/dt ds.

    Both from one matrix exponential: the augmented state z = [x, r, ṙ] with ṙ constant
    obeys ż = [[F, G, 0], [0, 0, I], [0, 0, 0]] z, and the top-right block of its
    exponential multiplies ṙ = (r_{k+1} − r_k)/dt.
    """
    n, m = G.shape
    block = np.zeros((n + 2 * m, n + 2 * m))
    block[:n, :n] = F
    block[:n, n : n + m] = G
    block[n : n + m, n + m :] = np.eye(m)
    phi = expm(block * dt)
    return phi[:n, :n], phi[:n, n : n + m], phi[:n, n + m :] / dt
