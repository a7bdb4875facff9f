"""The estimator task's façade: one object, fed measurement messages, asked for the state.

    est = Estimator(EstimatorConfig(), InitialGuess(position=(0, 0, 2)))
    est.update(imu)          # any ams_fc.topics measurement; an IMU sample predicts
    est.update(pose)         # aiding: gated update of the vehicle EKF
    est.update(encoders)     # arm filter
    state = est.state(t_us)  # VehicleState, with healthy/flags

No clock, no I/O: time comes from the messages' ``t_us`` and the caller's ``state(t_us)``,
so a recorded log replayed through :func:`ams_fc.estimation.replay.replay` gives exactly
what the live task gave. Measurements are fused in the order they arrive, at the time of
the latest IMU sample (no delay compensation: the drivers' samples are timestamped on the
IMU clock and arrive after the IMU sample of the same tick).

Bad input never raises: a message with NaN/inf, a wrong shape, a non-integer time or an
IMU time that does not increase is counted as ``invalid`` for its sensor and changes
nothing else. Only an object that is no measurement at all is a ``TypeError``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from ams_common.rotations import (
    euler_from_rotation,
    euler_rates,
    quat_normalize,
    rotation,
)
from ams_fc.estimation.arm import ArmEstimator
from ams_fc.estimation.config import EstimatorConfig, InitialGuess
from ams_fc.estimation.gating import Gate
from ams_fc.estimation.health import HealthMonitor, SensorStats
from ams_fc.estimation.vehicle_ekf import VehicleEkf
from ams_fc.topics import (
    BaroMeasurement,
    EncoderMeasurement,
    GpsMeasurement,
    ImuMeasurement,
    MagMeasurement,
    Measurement,
    PoseMeasurement,
    VehicleState,
)

__all__ = ["SENSORS", "Estimator", "Measurement"]

#: Sensor names of the counters, in the order of ``stats``.
SENSORS = ("imu", "pose", "gps", "baro", "mag", "encoders")

#: A pose quaternion whose norm is further than this from 1 is refused as invalid.
_QUAT_NORM_TOLERANCE = 1e-3
_US = 1e-6


def _vector(value: object, n: int) -> list[float] | None:
    """``value`` as a list of n finite numbers, or None if it is anything else."""
    try:
        v = value.tolist() if isinstance(value, np.ndarray) else list(value)
        if len(v) != n or not math.isfinite(sum(v)):  # sum: TypeError on non-numbers
            return None
    except (TypeError, ValueError):
        return None
    return v


def _is_time(t: object) -> bool:
    return isinstance(t, int | np.integer) and not isinstance(t, bool)


class Estimator:
    """Vehicle EKF (:class:`.VehicleEkf`) + arm filter (:class:`.ArmEstimator`) + health."""

    def __init__(
        self, config: EstimatorConfig | None = None, initial: InitialGuess | None = None
    ) -> None:
        self.config = config or EstimatorConfig()
        gate = Gate(self.config.gate.probability)
        self.ekf = VehicleEkf(self.config.ekf, gate)
        self.arm = ArmEstimator(self.config.arm, gate)
        self.health = HealthMonitor(self.config.health, SENSORS)
        self._dispatch = {
            ImuMeasurement: self.predict_imu,
            PoseMeasurement: self._update_pose,
            GpsMeasurement: self._update_gps,
            BaroMeasurement: self._update_baro,
            MagMeasurement: self._update_mag,
            EncoderMeasurement: self._update_encoders,
        }
        self.reset(initial)

    def reset(self, initial: InitialGuess | None = None) -> None:
        """Start over from ``initial`` (default ``InitialGuess()``): filters, clock, counters."""
        initial = initial or InitialGuess()
        self.ekf.reset(initial)
        self.arm.reset(initial)
        self.health.reset()
        self._pose_rejections = 0  # consecutive gated poses
        self._imu_t_us: int | None = None
        self._gyro = [0.0, 0.0, 0.0]  # the latest raw gyro sample, rad/s

    # -- input -----------------------------------------------------------------------------
    def predict_imu(self, imu: ImuMeasurement) -> bool:
        """Propagate the vehicle EKF to ``imu.t_us`` with this sample. False if invalid."""
        gyro, accel, t = _vector(imu.gyro, 3), _vector(imu.accel, 3), imu.t_us
        last = self._imu_t_us
        if gyro is None or accel is None or not _is_time(t) or (last is not None and t <= last):
            self.health.invalid("imu")
            return False
        self.ekf.predict(gyro, accel, 0.0 if last is None else (t - last) * _US)
        self._imu_t_us = int(t)
        self._gyro = gyro
        self.health.accepted_imu(int(t))
        return True

    def update(self, measurement: Measurement) -> bool:
        """Fuse any measurement message (IMU: :meth:`predict_imu`). True iff it was used."""
        handler = self._dispatch.get(type(measurement))
        if handler is None:
            raise TypeError(f"measurement: not a measurement message: {measurement!r}")
        return handler(measurement)

    def _fuse(self, sensor: str, t: object, result: tuple[bool, float] | None) -> bool:
        """Count the outcome of one aiding measurement; ``result`` None means invalid."""
        if result is None or not _is_time(t):
            self.health.invalid(sensor)
            return False
        accepted, nis = result
        self.health.gate_result(sensor, accepted, nis, int(t))
        return accepted

    def _update_pose(self, m: PoseMeasurement) -> bool:
        p, q = _vector(m.position, 3), _vector(m.quaternion, 4)
        ok = p is not None and q is not None
        ok = ok and abs(math.sqrt(sum(c * c for c in q)) - 1.0) < _QUAT_NORM_TOLERANCE
        result = self.ekf.update_pose(np.array(p), quat_normalize(q)) if ok else None
        accepted = self._fuse("pose", m.t_us, result)
        if result is not None:
            self._pose_rejections = 0 if accepted else self._pose_rejections + 1
            if self._pose_rejections >= self.config.ekf.pose.reset_after_rejections:
                self.ekf.reset_to_pose(np.array(p), quat_normalize(q))
                self._pose_rejections = 0
        return accepted

    def _update_gps(self, m: GpsMeasurement) -> bool:
        p, v = _vector(m.position, 3), _vector(m.velocity, 3)
        ok = p is not None and v is not None
        result = self.ekf.update_gps(np.array(p), np.array(v)) if ok else None
        return self._fuse("gps", m.t_us, result)

    def _update_baro(self, m: BaroMeasurement) -> bool:
        h = _vector([m.altitude], 1)
        result = self.ekf.update_baro(float(h[0])) if h is not None else None
        return self._fuse("baro", m.t_us, result)

    def _update_mag(self, m: MagMeasurement) -> bool:
        b = _vector(m.field, 3)
        ok = b is not None and math.hypot(*b) > 0.0
        result = self.ekf.update_mag(np.array(b)) if ok else None
        return self._fuse("mag", m.t_us, result)

    def _update_encoders(self, m: EncoderMeasurement) -> bool:
        z, t, last = _vector(m.angles, 2), m.t_us, self.arm.t_us
        ok = z is not None and _is_time(t) and (last is None or t >= last)
        result = self.arm.update(int(t), np.array(z)) if ok else None
        return self._fuse("encoders", t, result)

    # -- output ----------------------------------------------------------------------------
    def state(self, t_us: int) -> VehicleState:
        """The estimate (as of the latest IMU sample) published at ``t_us``, with health.

        ω_b = latest gyro − b̂_g; Φ̇ = W(Φ)⁻¹ ω_b; joint angles and rates from the arm filter.
        """
        ekf = self.ekf
        euler = euler_from_rotation(ekf.R)
        omega = np.array(self._gyro) - ekf.b_g
        flags = self.health.flags(t_us, *ekf.sigmas())
        return VehicleState(
            t_us=t_us,
            position=ekf.p.copy(),
            velocity=ekf.v.copy(),
            euler=euler,
            euler_rates=euler_rates(euler, omega),
            omega_body=omega,
            joint_angles=self.arm.angles,
            joint_rates=self.arm.rates,
            healthy=not flags,
            flags=flags,
        )

    @property
    def stats(self) -> Mapping[str, SensorStats]:
        """A snapshot of the per-sensor counters (accepted / gated / invalid, NIS)."""
        return {name: dataclasses.replace(s) for name, s in self.health.stats.items()}

    def nis(self, sensor: str) -> float:
        """NIS of the latest gate evaluation of ``sensor`` (NaN if none yet)."""
        return self.health.stats[sensor].last_nis

    def nees(
        self, position: np.ndarray, velocity: np.ndarray, euler: np.ndarray
    ) -> dict[str, float]:
        """NEES of position, velocity and attitude against a true state (for testing)."""
        R_true = rotation(*(float(a) for a in euler))
        return self.ekf.nees(np.asarray(position), np.asarray(velocity), R_true)
