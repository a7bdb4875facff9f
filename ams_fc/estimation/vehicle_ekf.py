"""Error-state (multiplicative) EKF of the vehicle: IMU strapdown prediction, aided updates.

Nominal state (kept outside the filter, propagated exactly by the strapdown equations):

    p ∈ ℝ³ (W), v ∈ ℝ³ (W), q ∈ S³ (B → W), b_g ∈ ℝ³ (B, rad/s), b_a ∈ ℝ³ (B, m/s²)

Filter state — filterpy's ``x`` — is the 15-D *error* δx = [δp δv δθ δb_g δb_a] with the
attitude error on the body side, R_true = R(q) Exp(δθ) (Solà 2017, §5 "local" errors).
Because the nominal absorbs every correction at once (*injection*) and δx is then *reset*
to zero, ``x`` is zero between updates and the filter never handles the unit-norm
constraint of q: a 3-D δθ with a 3×3 covariance is exactly as many degrees of freedom as
an attitude has. That is what makes the attitude NEES meaningful (a 4-D quaternion
covariance is singular, and additive Euler-angle errors are not a vector space).

Prediction over one IMU interval Δt, measured rates/forces averaged over the interval's two
samples (trapezoid, so that the attitude does not lag by Δt/2 on a rocking vehicle):

    ω = (ω̃ₖ₋₁ + ω̃ₖ)/2 − b_g,    f = (f̃ₖ₋₁ + f̃ₖ)/2 − b_a
    q⁺ = q ⊗ Exp(ω Δt)
    a  = ½ (R(q) + R(q⁺)) f + g,        g = (0, 0, −g)
    v⁺ = v + a Δt,    p⁺ = p + ½ (v + v⁺) Δt,    biases constant

Error dynamics, discretized to first order (F = I + A Δt, except the exact rotation block):

    δp⁺  = δp + Δt δv − ½Δt² R[f]× δθ − ½Δt² R δb_a
    δv⁺  = δv − Δt R[f]× δθ − Δt R δb_a + Δt n_a
    δθ⁺  = Exp(ω Δt)ᵀ δθ − Δt δb_g + Δt n_g
    δb⁺  = δb + n_b

    Q: δv ← N_a² Δt,  δp ← N_a² Δt³/4 (and the δp δv cross term N_a² Δt²/2),
       δθ ← N_g² Δt,  δb_g ← σ_rw,g² Δt,  δb_a ← σ_rw,a² Δt

with N the IMU noise densities (config.ImuNoiseConfig): a white sequence of per-sample σ at
rate 1/Δt has N² = σ² Δt. ``P ← F P Fᵀ + Q`` is computed here (filterpy's predict would also
propagate x, which is zero); the updates use :func:`.gating.gated_update`, i.e. filterpy's
``KalmanFilter.update`` behind a χ² gate. Measurement models (z, h, H, R) are at each
``update_*`` method; docs/estimator.md collects them.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter
from numba import njit

from ams_common.rotations import (
    Quaternion,
    quat_exp,
    quat_from_euler,
    quat_multiply,
    quat_normalize,
    quat_to_rotation,
    rotation_log,
    skew,
)
from ams_fc.estimation.config import InitialGuess, VehicleEkfConfig
from ams_fc.estimation.gating import Gate, gated_update

__all__ = ["ATT", "BA", "BG", "DIM_X", "POS", "VEL", "VehicleEkf"]

DIM_X = 15
POS, VEL, ATT, BG, BA = (slice(i, i + 3) for i in range(0, DIM_X, 3))
_FLOAT32_BELOW_ONE = 1.0 - 2.0**-23  # one float32 step under 1
_RESET_VELOCITY_SIGMA = 1.0  # m/s, after a reset to the pose

_I3 = np.eye(3)


def _selection(*blocks: slice) -> np.ndarray:
    """H that picks the given 3-blocks of δx, one after the other."""
    H = np.zeros((3 * len(blocks), DIM_X))
    for i, block in enumerate(blocks):
        H[3 * i : 3 * i + 3, block] = _I3
    return H


@njit(cache=True)
def _propagate(q, R0, p, v, b_g, b_a, gyro0, accel0, gyro1, accel1, dt, g, F, P, Q):
    """One IMU interval (module docstring): returns (q⁺, R(q⁺), v⁺, p⁺); writes F's
    state-dependent blocks and P ← F P Fᵀ + Q in place.

    Compiled because it runs per IMU sample on 3-vectors and 3×3 blocks, where numpy's
    per-call overhead was the cost. The rotation helpers are the Python ones (jitable),
    ``@`` is the same BLAS as numpy's, so the result is bit for bit the numpy one's.
    """
    wx = 0.5 * (gyro0[0] + gyro1[0]) - b_g[0]
    wy = 0.5 * (gyro0[1] + gyro1[1]) - b_g[1]
    wz = 0.5 * (gyro0[2] + gyro1[2]) - b_g[2]
    f_b = (
        0.5 * (accel0[0] + accel1[0]) - b_a[0],
        0.5 * (accel0[1] + accel1[1]) - b_a[1],
        0.5 * (accel0[2] + accel1[2]) - b_a[2],
    )
    f = np.array(f_b)
    dq = quat_exp(wx * dt, wy * dt, wz * dt)
    q1 = quat_normalize(quat_multiply(q, dq))
    R1 = quat_to_rotation(q1)
    a = 0.5 * ((R0 + R1) @ f) + g
    v1 = v + a * dt
    p1 = p + 0.5 * dt * (v + v1)

    F_va = R1 * (-dt)  # ∂δv⁺/∂δb_a = −R Δt
    F_vt = F_va @ skew(f_b)  # ∂δv⁺/∂δθ = −R [f]× Δt
    F[VEL, ATT] = F_vt
    F[VEL, BA] = F_va
    F[POS, ATT] = (0.5 * dt) * F_vt
    F[POS, BA] = (0.5 * dt) * F_va
    F[ATT, ATT] = quat_to_rotation(dq).T  # Exp(ω Δt)ᵀ
    P[:, :] = (F @ P) @ F.T
    P += Q
    return q1, R1, v1, p1


@njit(cache=True)
def _inject(p, v, q, b_g, b_a, dx, P):
    """The injection and reset of :meth:`VehicleEkf._inject_and_reset`, compiled (it follows
    every accepted update, 100–150 times a second): returns (p, v, q, R(q), b_g, b_a) ⊕ δx
    and P ← G P Gᵀ, symmetrized."""
    q1 = quat_normalize(quat_multiply(q, quat_exp(dx[6], dx[7], dx[8])))
    G = np.eye(3) - 0.5 * skew((dx[6], dx[7], dx[8]))
    P1 = P.copy()
    P1[ATT, :] = G @ np.ascontiguousarray(P1[ATT, :])
    P1[:, ATT] = np.ascontiguousarray(P1[:, ATT]) @ G.T
    return (p + dx[POS], v + dx[VEL], q1, quat_to_rotation(q1), b_g + dx[BG], b_a + dx[BA],
            0.5 * (P1 + P1.T))  # fmt: skip


class VehicleEkf:
    """The vehicle filter. ``kf`` is the filterpy filter of δx (``kf.x``, ``kf.P``); the
    nominal state is ``p``, ``v``, ``q``, ``b_g``, ``b_a``. One ``predict`` per IMU sample,
    one ``update_*`` per aiding measurement; each update returns ``(accepted, nis)``."""

    def __init__(self, config: VehicleEkfConfig, gate: Gate) -> None:
        self.config = config
        self.gate = gate
        self.kf = KalmanFilter(dim_x=DIM_X, dim_z=6)
        self.kf.x = np.zeros(DIM_X)
        self.F = np.eye(DIM_X)
        self.Q = np.zeros((DIM_X, DIM_X))
        self._dt = math.nan  # Δt that F's constant blocks and Q were built for
        self._g = np.array([0.0, 0.0, -config.gravity])
        # full scale to within a float32 rounding: the value the HIL_SENSOR wire carries
        self._accel_clip = config.imu.accel_clip * _FLOAT32_BELOW_ONE

        c = config
        self._H_pose = _selection(POS, ATT)
        self._R_pose = np.diag([c.pose.position_sigma**2] * 3 + [c.pose.attitude_sigma**2] * 3)
        self._H_gps = _selection(POS, VEL)
        self._R_gps = np.diag(
            [c.gps.horizontal_sigma**2] * 2
            + [c.gps.vertical_sigma**2]
            + [c.gps.velocity_sigma**2] * 3
        )
        self._H_baro = np.zeros((1, DIM_X))
        self._H_baro[0, 2] = 1.0
        self._R_baro = np.array([[c.baro.altitude_sigma**2]])
        mx, my, mz = c.mag.field_nwu
        h2 = mx * mx + my * my
        self._mag_heading_ref = math.atan2(my, mx)
        self._mag_world_jacobian = np.array([mz * mx / h2, mz * my / h2, -1.0])
        self._R_mag = np.array([[c.mag.field_sigma**2 / h2]])
        self.reset(InitialGuess())

    # -- state -----------------------------------------------------------------------------
    def reset(self, initial: InitialGuess) -> None:
        """Nominal ← the guess (biases zero); δx ← 0; P ← diag of the guess's σ²."""
        imu = self.config.imu
        self.p = np.array(initial.position, dtype=float)
        self.v = np.array(initial.velocity, dtype=float)
        self.q: Quaternion = quat_from_euler(*initial.euler)
        self.R = quat_to_rotation(self.q)
        self.b_g = np.zeros(3)
        self.b_a = np.zeros(3)
        sigmas = (
            [initial.position_sigma] * 3
            + [initial.velocity_sigma] * 3
            + list(initial.attitude_sigma)
            + [imu.gyro_bias_sigma] * 3
            + [imu.accel_bias_sigma] * 3
        )
        self.kf.x = np.zeros(DIM_X)
        self.kf.P = np.diag(np.square(sigmas))
        self.resets = 0  # resets to the pose after consecutive rejections
        self._imu_prev: tuple[list[float], list[float]] | None = None

    def sigmas(self) -> tuple[float, float, float]:
        """(largest position σ, largest attitude σ, largest σ of all): √ of P's diagonal.

        NaN if any diagonal entry is not a positive finite number (a broken P).
        """
        d = self.kf.P.diagonal().tolist()
        if not (min(d) > 0.0 and math.isfinite(sum(d))):
            return math.nan, math.nan, math.nan
        return math.sqrt(max(d[POS])), math.sqrt(max(d[ATT])), math.sqrt(max(d))

    # -- prediction ------------------------------------------------------------------------
    def predict(self, gyro: list[float], accel: list[float], dt: float) -> None:
        """Strapdown propagation of the nominal and P ← F P Fᵀ + Q over ``dt`` seconds.

        ``gyro`` (rad/s) and ``accel`` (specific force, m/s²) are the raw body-frame sample
        that ends the interval; the previous one starts it (the first sample after a reset
        stands for both). ``dt == 0`` only records the sample.
        """
        sample = (tuple(gyro), tuple(accel))
        prev = self._imu_prev or sample
        self._imu_prev = sample
        if dt <= 0.0:
            return
        if dt != self._dt:
            self._set_dt(dt)
        self.q, self.R, self.v, self.p = _propagate(
            self.q, self.R, self.p, self.v, self.b_g, self.b_a, *prev, *sample, dt, self._g,
            self.F, self.kf.P, self.Q,
        )  # fmt: skip
        clip = self._accel_clip
        if max(map(abs, (*prev[1], *sample[1]))) >= clip:  # one test per sample in flight
            axes = zip(prev[1], sample[1], strict=True)
            self._clipped_noise([max(abs(a0), abs(a1)) >= clip for a0, a1 in axes], dt)

    def _clipped_noise(self, clipped: list[bool], dt: float) -> None:
        """PX4 EKF2's rule for a clipped accelerometer axis (covariance.cpp): over this
        interval the axis's specific force is known only to ±σ_c (``accel_clipped_noise``),
        so its process noise is σ_c² Δt² on δv instead of N_a² Δt. Added to P as the
        difference, in the body axes the accelerometer measures (R = R(q⁺)):

            ΔQ_vv = R diag(d) Rᵀ,   d_i = σ_c² Δt² − N_a² Δt on a clipped axis, else 0,

        with Q's own Δt weights on δp (ΔQ_vv Δt²/4) and on the δp δv cross term (ΔQ_vv Δt/2).
        An interval without a clipped sample is not touched: flights below full scale are
        bit for bit those of the plain filter."""
        imu = self.config.imu
        excess = imu.accel_clipped_noise**2 * dt * dt - imu.accel_noise_density**2 * dt
        d = np.array([excess if c else 0.0 for c in clipped])
        dQ = (self.R * d) @ self.R.T  # R diag(d) Rᵀ
        P = self.kf.P
        P[VEL, VEL] += dQ
        P[POS, POS] += dQ * (dt * dt / 4.0)
        P[POS, VEL] += dQ * (dt / 2.0)
        P[VEL, POS] += dQ * (dt / 2.0)

    def _set_dt(self, dt: float) -> None:
        """The blocks of F and Q that depend on Δt only (rebuilt when Δt changes)."""
        imu = self.config.imu
        self.F[POS, VEL] = dt * _I3
        self.F[ATT, BG] = -dt * _I3
        Q = self.Q
        na2 = imu.accel_noise_density**2
        Q[POS, POS] = na2 * dt**3 / 4.0 * _I3
        Q[POS, VEL] = Q[VEL, POS] = na2 * dt**2 / 2.0 * _I3
        Q[VEL, VEL] = na2 * dt * _I3
        Q[ATT, ATT] = imu.gyro_noise_density**2 * dt * _I3
        Q[BG, BG] = imu.gyro_bias_random_walk**2 * dt * _I3
        Q[BA, BA] = imu.accel_bias_random_walk**2 * dt * _I3
        self._dt = dt

    # -- updates ---------------------------------------------------------------------------
    def update_pose(self, position: np.ndarray, quaternion: Quaternion) -> tuple[bool, float]:
        """Motion capture, 6-D: z = (p̃, R̃) with R̃ = R_true Exp(r), r ~ N(0, σ_att² I).

        y = [p̃ − p, Log(R(q)ᵀ R̃)] ≈ [δp, δθ + r],   H = [I 0 0 0 0; 0 0 I 0 0],
        R = diag(σ_pos² I₃, σ_att² I₃).
        """
        y = np.empty(6)
        y[0:3] = position - self.p
        y[3:6] = rotation_log(self.R.T @ quat_to_rotation(quaternion))
        return self._update(y, self._H_pose, self._R_pose)

    def reset_to_pose(self, position: np.ndarray, quaternion: Quaternion) -> None:
        """Position and attitude ← the pose, with the pose's σ; the velocity keeps its value
        with σ 1 m/s (it is not measured: fusion re-learns it); the biases are kept.
        Cross-covariances of the reset states are dropped: after the reset they are what the
        pose says, independently."""
        c = self.config.pose
        self._inject_and_reset()
        self.p = np.array(position, dtype=float)
        self.q = quat_normalize(quaternion)
        self.R = quat_to_rotation(self.q)
        P = self.kf.P
        for block, sigma in ((POS, c.position_sigma), (VEL, _RESET_VELOCITY_SIGMA),
                             (ATT, c.attitude_sigma)):  # fmt: skip
            P[block, :] = 0.0
            P[:, block] = 0.0
            P[block, block] = sigma**2 * _I3
        self.resets += 1

    def update_gps(self, position: np.ndarray, velocity: np.ndarray) -> tuple[bool, float]:
        """GPS in the local frame, 6-D: y = [p̃ − p, ṽ − v],  H = [I 0 0 0 0; 0 I 0 0 0],
        R = diag(σ_h², σ_h², σ_v², σ_vel² I₃)."""
        y = np.empty(6)
        y[0:3] = position - self.p
        y[3:6] = velocity - self.v
        return self._update(y, self._H_gps, self._R_gps)

    def update_baro(self, altitude: float) -> tuple[bool, float]:
        """Barometric altitude above home, 1-D: y = h̃ − p_z,  H = e₃ᵀ on δp,  R = σ_baro²."""
        y = np.array([altitude - self.p[2]])
        return self._update(y, self._H_baro, self._R_baro)

    def update_mag(self, field_body: np.ndarray) -> tuple[bool, float]:
        """Heading from the magnetometer, 1-D (model: :meth:`mag_innovation`)."""
        return self._update(*self.mag_innovation(field_body), self._R_mag)

    def mag_innovation(self, field_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y (1,), H (1, 15)) of a magnetometer reading (G, body frame).

        The measured field is brought to W with the estimated attitude, m̂ = R(q) m̃_b, and
        its horizontal direction α(m̂) = atan2(m̂_y, m̂_x) is compared with that of the
        reference field m_W:   y = wrap(α(m̂) − α(m_W)).
        With R_true = Exp(δθ_W) R(q), δθ_W = R(q) δθ, to first order
            α(m̂) = α(m_W) + (m_z (m_x δθ_W,x + m_y δθ_W,y) / |m_h|² − δθ_W,z) + noise,
        so H = [0 0 h_W R(q) 0 0] with h_W = (m_z m_x/|m_h|², m_z m_y/|m_h|², −1): tilt
        errors leak into the heading through the vertical field (that term is not an
        approximation to drop: it is 2× the yaw term in Zürich). The noise is the
        per-axis σ_m seen across the horizontal field: R = σ_m² / |m_h|².
        """
        m = self.R @ field_body
        heading = math.atan2(float(m[1]), float(m[0]))
        y = np.array([math.remainder(heading - self._mag_heading_ref, 2.0 * math.pi)])
        H = np.zeros((1, DIM_X))
        H[0, ATT] = self._mag_world_jacobian @ self.R
        return y, H

    def _update(self, y: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[bool, float]:
        """Gated update of δx with innovation ``y`` (δx = 0, so z = y), then inject+reset."""
        accepted, nis = gated_update(self.kf, y, H, R, self.gate.threshold(len(y)))
        if accepted:
            self._inject_and_reset()
        return accepted, nis

    def _inject_and_reset(self) -> None:
        """Nominal ← nominal ⊕ δx; δx ← 0; P ← G P Gᵀ with G = blkdiag(I, I, I − ½[δθ]×, I, I)
        (Solà 2017 eqs. (282)–(287): the attitude error is re-expressed about the new q)."""
        self.p, self.v, self.q, self.R, self.b_g, self.b_a, self.kf.P = _inject(
            self.p, self.v, self.q, self.b_g, self.b_a, self.kf.x, self.kf.P
        )
        self.kf.x = np.zeros(DIM_X)

    # -- consistency -----------------------------------------------------------------------
    def errors(
        self, position: np.ndarray, velocity: np.ndarray, R_true: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The true errors in the filter's coordinates: δp, δv, δθ = Log(R(q)ᵀ R_true)."""
        return {
            "position": position - self.p,
            "velocity": velocity - self.v,
            "attitude": rotation_log(self.R.T @ R_true),
        }

    def nees(
        self, position: np.ndarray, velocity: np.ndarray, R_true: np.ndarray
    ) -> dict[str, float]:
        """NEES εᵀ P⁻¹ ε of position, velocity and attitude (3 dof each) against the truth."""
        P = self.kf.P
        blocks = {"position": POS, "velocity": VEL, "attitude": ATT}
        return {
            name: float(e @ np.linalg.solve(P[blocks[name], blocks[name]], e))
            for name, e in self.errors(position, velocity, R_true).items()
        }
