"""Joint angles and rates of the 2-DOF arm from the joint encoders: one linear Kalman filter.

State x = [ζ₁ ζ₂ ζ̇₁ ζ̇₂] with a white-noise-acceleration model (Bar-Shalom et al. 2001,
§6.2.2): ζ̈ is white with spectral density q (``ArmConfig.accel_density``), so over Δt

    F = [[I, Δt I], [0, I]],     Q = q [[Δt³/3 I, Δt²/2 I], [Δt²/2 I, Δt I]]

Encoders measure the angles, z = [ζ̃₁ ζ̃₂] = Δ round((ζ + n)/Δ), H = [I 0]. The quantizer's
error is uniform on ±Δ/2, variance Δ²/12, and (dithered by n) independent of the noise, so

    R = (Δ²/12 + σ²) I₂          (Widrow & Kollár, *Quantization Noise*, 2008, ch. 4)

The filter runs on the encoder clock: each reading first predicts from the previous
reading's time, then updates through the χ² gate (:mod:`.gating`). After
``reinit_after_rejections`` gated readings in a row the filter restarts from the last two
readings by two-point differencing (Bar-Shalom et al. 2001, §5.5.3), per joint

    x = [zₖ, (zₖ − zₖ₋₁)/Δt],     P = [[r, r/Δt], [r/Δt, 2r/Δt²]],     r = R₁₁

**Steady state.** F, Q, H and R depend on Δt alone, and the encoders read at a fixed rate:
the filter is time-invariant, and its Riccati recursion P⁺ ↦ (I − K H)(F P⁺ Fᵀ + Q)(…)ᵀ +
K R Kᵀ converges to a fixed point P⁺_ss with a constant gain K_ss (Anderson & Moore,
*Optimal Filtering*, 1979, §4.4). Once an accepted update leaves P⁺ equal to the previous
one at the same Δt (to ``_STEADY_RTOL``; in floating point the recursion reaches its fixed
point in a few hundred readings), the filter keeps K_ss, S_ss⁻¹ and P⁻_ss, P⁺_ss and runs
filterpy's steady-state forms,

    x ← F x  (``predict_steadystate``),     x ← x + K_ss (z − H x)  (``update_steadystate``)

gating on ε = yᵀ S_ss⁻¹ y: the same estimate as the full form's at a fraction of its cost
(no S to invert; the full update is most of the estimator task's). Whatever would move P
off the fixed point — a new Δt, a gated reading (a prediction without update), a restart —
puts the fixed point's covariance back in ``kf.P`` and returns to the full form.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter, update_steadystate

from ams_fc.estimation.config import ArmConfig, InitialGuess
from ams_fc.estimation.gating import Gate, gated_update

__all__ = ["ArmEstimator"]

_US = 1e-6
#: P⁺ is at its fixed point when no element moved by more than this × max |P⁺| in a step.
_STEADY_RTOL = 1e-12


class _SteadyState(NamedTuple):
    """The fixed point of the Riccati recursion at one Δt (see the module docstring)."""

    K: np.ndarray  # (4, 2) K_ss
    SI: np.ndarray  # (2, 2) S_ss⁻¹
    P_prior: np.ndarray  # (4, 4) P⁻_ss, rad², rad²/s, rad²/s²
    P_post: np.ndarray  # (4, 4) P⁺_ss


class ArmEstimator:
    """``kf`` holds x (4,) and P (4, 4); ``update(t_us, angles)`` per encoder reading."""

    def __init__(self, config: ArmConfig, gate: Gate) -> None:
        self.config = config
        self.kf = KalmanFilter(dim_x=4, dim_z=2)
        self.kf.H = np.hstack([np.eye(2), np.zeros((2, 2))])
        self.kf.R = config.encoder_variance * np.eye(2)
        self._threshold = gate.threshold(2)
        self._dt = math.nan  # Δt that kf.F and kf.Q were built for
        self.reset(InitialGuess())

    def reset(self, initial: InitialGuess) -> None:
        self.kf.x = np.array([*initial.joint_angles, 0.0, 0.0])
        self.kf.P = np.diag([initial.joint_angle_sigma**2] * 2 + [initial.joint_rate_sigma**2] * 2)
        self.t_us: int | None = None  # time of the last reading (the filter's time)
        self._previous: tuple[int, np.ndarray] | None = None  # (t_us, z) of the last reading
        self._rejections = 0  # consecutive gated readings
        self.reinitializations = 0
        self._steady: _SteadyState | None = None  # the fixed point, while the filter is at it
        self._last_P: np.ndarray | None = None  # P⁺ of the previous accepted full update

    @property
    def steady(self) -> bool:
        """True while the filter runs its steady-state form (module docstring)."""
        return self._steady is not None

    @property
    def angles(self) -> np.ndarray:
        return self.kf.x[0:2].copy()

    @property
    def rates(self) -> np.ndarray:
        return self.kf.x[2:4].copy()

    def update(self, t_us: int, angles: np.ndarray) -> tuple[bool, float]:
        """Predict to ``t_us`` (≥ the previous reading's time), then the gated update."""
        predicted = self.t_us is not None and t_us > self.t_us
        if predicted:
            dt = (t_us - self.t_us) * _US
            if dt != self._dt:
                self._leave_steady_state(prior=False)
                self._set_dt(dt)
        self.t_us = t_us
        if self._steady is not None and predicted:
            accepted, nis = self._steady_update(angles)
        else:
            if predicted:
                self.kf.predict()
            else:  # a second reading at the same time: an update the recursion does not have
                self._leave_steady_state(prior=False)
            accepted, nis = gated_update(self.kf, angles, self.kf.H, self.kf.R, self._threshold)
            self._track_convergence(accepted and predicted)
        self._rejections = 0 if accepted else self._rejections + 1
        previous, self._previous = self._previous, (t_us, angles)
        # The restart differentiates two readings: a second one at the same time (a link
        # that reorders or repeats) waits for the next newer reading, which then has this one.
        if (
            self._rejections >= self.config.reinit_after_rejections
            and previous is not None
            and previous[0] < t_us
        ):
            self._reinitialize(angles, *previous, t_us)
        return accepted, nis

    def _steady_update(self, z: np.ndarray) -> tuple[bool, float]:
        """Predict and update with the fixed point's gain; a gated reading leaves it."""
        kf, steady = self.kf, self._steady
        kf.predict_steadystate()
        y = z - kf.H.dot(kf.x)
        nis = float(y.dot(steady.SI.dot(y)))
        if not nis <= self._threshold:  # also rejects NaN
            self._leave_steady_state(prior=True)
            return False, nis
        kf.x = update_steadystate(kf.x, z, steady.K, kf.H)
        return True, nis

    def _track_convergence(self, accepted: bool) -> None:
        """Enter the steady state when an accepted update left P⁺ where the last one did."""
        last, P = self._last_P, self.kf.P
        self._last_P = P if accepted else None
        moved = math.inf if last is None else float(np.max(np.abs(P - last)))
        if accepted and moved <= _STEADY_RTOL * float(np.max(np.abs(P))):
            kf = self.kf
            self._steady = _SteadyState(kf.K.copy(), kf.SI.copy(), kf.P_prior.copy(), P)

    def _leave_steady_state(self, prior: bool) -> None:
        """Back to the full form with the fixed point's covariance: P⁻_ss after a prediction
        that was not followed by an update (``prior``), else P⁺_ss."""
        if self._steady is not None:
            self.kf.P = (self._steady.P_prior if prior else self._steady.P_post).copy()
            self._steady = None
        self._last_P = None

    def _reinitialize(self, z: np.ndarray, t_prev: int, z_prev: np.ndarray, t_us: int) -> None:
        self._leave_steady_state(prior=False)
        dt = (t_us - t_prev) * _US
        r, I2 = self.config.encoder_variance, np.eye(2)
        self.kf.x = np.concatenate([z, (z - z_prev) / dt])
        self.kf.P = r * np.block([[I2, I2 / dt], [I2 / dt, 2.0 * I2 / dt**2]])
        self._rejections = 0
        self.reinitializations += 1

    def _set_dt(self, dt: float) -> None:
        q, I2 = self.config.accel_density, np.eye(2)
        self.kf.F = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
        self.kf.Q = q * np.block(
            [[dt**3 / 3.0 * I2, dt**2 / 2.0 * I2], [dt**2 / 2.0 * I2, dt * I2]]
        )
        self._dt = dt
