"""Configuration of the state estimator: frozen dataclasses, validated on construction.

Every number the filters use lives here, with its unit. The defaults describe the `lab` and
`outdoor` sensor profiles of the simulator (docs/sensors.md); a real vehicle overrides them
from its datasheets, e.g. through ``ams_common.typed_config.with_overrides``. Errors are
``ValueError("<field>: <message>")`` like every configuration of the project.

Noise conventions:

* IMU white noise is given as a *noise density* N (unit/√Hz). A sensor sampled at f Hz
  with per-sample standard deviation σ has N = σ / √f (:func:`noise_density`); the filter's
  discrete process noise over a step Δt is then N² Δt (docs/estimator.md, "Q").
* Bias random walks are σ_rw in unit/√s: Var(b(t) − b(0)) = σ_rw² t.
* Measurement noises are standard deviations per sample and axis (the R matrices).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ams_common.typed_config import require, require_count, require_finite, require_positive
from ams_fc.params import param

__all__ = [
    "ArmConfig",
    "BaroNoiseConfig",
    "EstimatorConfig",
    "GateConfig",
    "GpsNoiseConfig",
    "HealthConfig",
    "ImuNoiseConfig",
    "InitialGuess",
    "MagConfig",
    "PoseNoiseConfig",
    "VehicleEkfConfig",
    "noise_density",
]


def noise_density(sigma_per_sample: float, rate_hz: float) -> float:
    """N = σ / √f: the white-noise density of a sensor with per-sample σ sampled at f Hz."""
    require_positive(sigma_per_sample, "sigma_per_sample", allow_zero=True)
    require_positive(rate_hz, "rate_hz")
    return sigma_per_sample / math.sqrt(rate_hz)


# The simulator's IMU (docs/sensors.md): 500 Hz, σ 0.005 rad/s and 0.05 m/s² per sample.
_LAB_IMU_RATE_HZ = 500.0


@dataclass(frozen=True)
class ImuNoiseConfig:
    """IMU noise model of the prediction step (process noise Q)."""

    gyro_noise_density: float = param(
        0.005 / math.sqrt(_LAB_IMU_RATE_HZ), "Gyro noise density", "rad/s/sqrt(Hz)",
        min=1e-6, max=1.0,
    )  # fmt: skip
    accel_noise_density: float = param(
        0.05 / math.sqrt(_LAB_IMU_RATE_HZ), "Accelerometer noise density", "m/s^2/sqrt(Hz)",
        min=1e-5, max=10.0,
    )  # fmt: skip
    gyro_bias_random_walk: float = param(
        1e-4, "Gyro bias random walk", "rad/s/sqrt(s)", min=0.0, max=1.0
    )
    accel_bias_random_walk: float = param(
        1e-3, "Accelerometer bias random walk", "m/s^2/sqrt(s)", min=0.0, max=10.0
    )
    gyro_bias_sigma: float = param(  # σ of the turn-on bias per axis (initial P)
        1e-3, "Initial gyro bias sigma", "rad/s", min=1e-6, max=1.0
    )
    accel_bias_sigma: float = param(
        0.01, "Initial accelerometer bias sigma", "m/s^2", min=1e-5, max=10.0
    )
    # A reading at the accelerometer's full scale is clipped: the true specific force on that
    # axis is unknown beyond it (a touchdown's impact reaches 16 g for a few ms). PX4's EKF2
    # then takes the axis's process noise as BADACC_BIAS_PNOISE (4.9 m/s², covariance.cpp)
    # for that interval, so that the aiding sensors correct the velocity instead of being
    # gated against a prediction that is confidently wrong (vehicle_ekf.py).
    accel_clip: float = param(  # the IMU's range: 16 g, the HIL_SENSOR wire's and PX4's
        16.0 * 9.80665, "Accelerometer range: a reading at it is clipped", "m/s^2",
        min=1.0, max=2000.0,
    )  # fmt: skip
    accel_clipped_noise: float = param(
        4.9, "Accelerometer noise on a clipped axis (PX4 BADACC_BIAS_PNOISE)", "m/s^2",
        min=0.01, max=100.0,
    )  # fmt: skip

    def __post_init__(self) -> None:
        for name in (
            "gyro_noise_density", "accel_noise_density", "gyro_bias_sigma", "accel_bias_sigma",
            "accel_clip", "accel_clipped_noise",
        ):  # fmt: skip
            require_positive(getattr(self, name), name)
        for name in ("gyro_bias_random_walk", "accel_bias_random_walk"):
            require_positive(getattr(self, name), name, allow_zero=True)


@dataclass(frozen=True)
class PoseNoiseConfig:
    """Motion capture: position σ per axis and attitude σ per axis-angle component.

    ``reset_after_rejections`` consecutive gated poses reset position and attitude to the
    pose (as PX4's EKF2 resets on failed fusion): motion capture measures the pose directly,
    so a filter that rejects it that long has lost track (an impact outside the IMU model,
    say), and gating alone would keep it lost for good.
    """

    position_sigma: float = param(0.001, "Motion capture position sigma", "m", min=1e-5, max=10.0)
    attitude_sigma: float = param(
        math.radians(0.1), "Motion capture attitude sigma", "rad", min=1e-5, max=1.0
    )
    # after the health monitor's `rejecting:pose` flag (10 in a row): flagged, then reset
    reset_after_rejections: int = param(  # 0.2 s at 100 Hz
        20, "Consecutive gated poses before a reset to the pose", min=1, max=10000
    )

    def __post_init__(self) -> None:
        require_positive(self.position_sigma, "position_sigma")
        require_positive(self.attitude_sigma, "attitude_sigma")
        require_count(self.reset_after_rejections, "reset_after_rejections")


@dataclass(frozen=True)
class GpsNoiseConfig:
    """GPS fix in the local frame: σ per horizontal axis, vertical, and velocity per axis."""

    horizontal_sigma: float = param(0.3, "GPS horizontal position sigma", "m", min=0.01, max=100.0)
    vertical_sigma: float = param(0.5, "GPS vertical position sigma", "m", min=0.01, max=100.0)
    velocity_sigma: float = param(0.1, "GPS velocity sigma", "m/s", min=0.001, max=10.0)

    def __post_init__(self) -> None:
        require_positive(self.horizontal_sigma, "horizontal_sigma")
        require_positive(self.vertical_sigma, "vertical_sigma")
        require_positive(self.velocity_sigma, "velocity_sigma")


@dataclass(frozen=True)
class BaroNoiseConfig:
    altitude_sigma: float = param(0.1, "Barometric altitude sigma", "m", min=0.001, max=100.0)

    def __post_init__(self) -> None:
        require_positive(self.altitude_sigma, "altitude_sigma")


@dataclass(frozen=True)
class MagConfig:
    """Magnetometer: σ per axis and the Earth field in W (NWU) that the heading refers to.

    The default field is Zürich's (WMM (N, E, D) = (0.21, 0, 0.42) G written in NWU), the
    simulator's. Only its horizontal part defines north, so it must not be vertical.
    """

    field_sigma: float = param(0.005, "Magnetometer sigma", "gauss", min=1e-5, max=1.0)
    field_nwu: tuple[float, float, float] = param(
        (0.21, 0.0, -0.42), "Earth magnetic field (world NWU)", "gauss", min=-1.0, max=1.0,
        labels=("north", "west", "up"),
    )  # fmt: skip

    def __post_init__(self) -> None:
        require_positive(self.field_sigma, "field_sigma")
        require(
            isinstance(self.field_nwu, tuple) and len(self.field_nwu) == 3,
            "field_nwu",
            f"must be a 3-tuple, got {self.field_nwu!r}",
        )
        require_finite(self.field_nwu, "field_nwu")
        horizontal = math.hypot(self.field_nwu[0], self.field_nwu[1])
        require(
            horizontal > 10.0 * self.field_sigma,
            "field_nwu",
            f"horizontal part {horizontal} G must exceed 10 field_sigma to define a heading",
        )


@dataclass(frozen=True)
class VehicleEkfConfig:
    """Everything the vehicle EKF needs: the IMU model, the aiding sensors' noises, g."""

    imu: ImuNoiseConfig = field(default_factory=ImuNoiseConfig)
    pose: PoseNoiseConfig = field(default_factory=PoseNoiseConfig)
    gps: GpsNoiseConfig = field(default_factory=GpsNoiseConfig)
    baro: BaroNoiseConfig = field(default_factory=BaroNoiseConfig)
    mag: MagConfig = field(default_factory=MagConfig)
    gravity: float = param(9.81, "Gravity (along -z world)", "m/s^2", min=9.7, max=9.9)

    def __post_init__(self) -> None:
        require_positive(self.gravity, "gravity")


@dataclass(frozen=True)
class ArmConfig:
    """Joint encoders and the white-noise-acceleration model of the two joints.

    ``accel_density`` q is the spectral density of the joint acceleration modelled as white
    noise (rad²/s³): over Δt the rate gains variance q Δt. It sets the bandwidth of the
    filter (larger: follows faster motion, filters less). ``reinit_after_rejections``
    consecutive gated readings restart the filter from the reading: an encoder measures the
    state directly, so a filter that disagrees with it that long has lost track (a motion
    far outside the model), and gating alone would keep it lost.
    """

    encoder_bits: int = param(
        12, "Joint encoder resolution (counts per turn 2^bits)", "bit", min=4, max=24
    )
    encoder_sigma: float = param(  # before quantization
        math.radians(0.02), "Joint encoder noise sigma", "rad", min=0.0, max=0.1
    )
    accel_density: float = param(  # closed-loop joint accelerations reach 10³ rad/s²
        200.0, "Joint acceleration noise density", "rad^2/s^3", min=1e-3, max=1e6
    )
    reinit_after_rejections: int = param(
        10, "Consecutive gated encoder readings before a restart", min=1, max=10000
    )

    def __post_init__(self) -> None:
        require_count(self.encoder_bits, "encoder_bits", 1, 32)
        require_positive(self.encoder_sigma, "encoder_sigma", allow_zero=True)
        require_positive(self.accel_density, "accel_density")
        require_count(self.reinit_after_rejections, "reinit_after_rejections")

    @property
    def encoder_step(self) -> float:
        """Quantization step Δ = 2π / 2^bits, rad."""
        return 2.0 * math.pi / (1 << self.encoder_bits)

    @property
    def encoder_variance(self) -> float:
        """R per joint: Δ²/12 (uniform quantization error) + σ² (noise before it), rad²."""
        return self.encoder_step**2 / 12.0 + self.encoder_sigma**2


@dataclass(frozen=True)
class GateConfig:
    """Innovation gate: accept a measurement iff its NIS ≤ χ²_dof⁻¹(probability)."""

    probability: float = param(
        0.999, "Innovation gate probability (chi-square quantile)", min=0.5, max=0.999999
    )

    def __post_init__(self) -> None:
        require_finite(self.probability, "probability")
        require(0.0 < self.probability < 1.0, "probability", "must be in (0, 1)")


@dataclass(frozen=True)
class HealthConfig:
    """When the estimate is reported unhealthy (``VehicleState.flags``)."""

    imu_timeout_s: float = param(  # no IMU sample for longer → "no_imu"
        0.05, "IMU timeout (flag no_imu)", "s", min=0.004, max=5.0
    )
    aiding_timeout_s: float = param(  # no accepted pose/GPS update for longer → "no_aiding"
        0.5, "Aiding timeout (flag no_aiding)", "s", min=0.01, max=10.0
    )
    encoder_timeout_s: float = param(  # no accepted encoder update → "no_encoders"
        0.05, "Encoder timeout (flag no_encoders)", "s", min=0.004, max=5.0
    )
    max_consecutive_rejections: int = param(  # that many in a row → "rejecting:<sensor>"
        10, "Consecutive rejections that flag a sensor", min=1, max=10000
    )
    position_sigma_max: float = param(  # largest position σ of a converged estimate
        0.5, "Largest position sigma of a converged estimate", "m", min=0.001, max=100.0
    )
    attitude_sigma_max: float = param(  # largest attitude σ of a converged estimate
        0.05, "Largest attitude sigma of a converged estimate", "rad", min=1e-4, max=1.0
    )
    covariance_sigma_limit: float = param(  # any σ (SI units) above → "covariance"
        1e3, "Largest sigma of any state (flag covariance)", min=1.0, max=1e9
    )

    def __post_init__(self) -> None:
        for name in (
            "imu_timeout_s", "aiding_timeout_s", "encoder_timeout_s",
            "position_sigma_max", "attitude_sigma_max", "covariance_sigma_limit",
        ):  # fmt: skip
            require_positive(getattr(self, name), name)
        require_count(self.max_consecutive_rejections, "max_consecutive_rejections")


@dataclass(frozen=True)
class InitialGuess:
    """Where the filters start and how uncertain that is (the initial x and P).

    Attitude σ are per component of the attitude error (body axes: ≈ roll, pitch, yaw near
    level). The biases start at zero with the σ of ``ImuNoiseConfig``.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, NWU
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s, NWU
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad, [φ θ ψ]
    joint_angles: tuple[float, float] = (0.0, 0.0)  # rad
    position_sigma: float = 1.0  # m, per axis
    velocity_sigma: float = 0.5  # m/s, per axis
    attitude_sigma: tuple[float, float, float] = (0.1, 0.1, 0.5)  # rad
    joint_angle_sigma: float = 0.5  # rad
    joint_rate_sigma: float = 1.0  # rad/s

    def __post_init__(self) -> None:
        for name, n in (("position", 3), ("velocity", 3), ("euler", 3), ("joint_angles", 2)):
            value = getattr(self, name)
            require(
                isinstance(value, tuple) and len(value) == n,
                name,
                f"must be a {n}-tuple, got {value!r}",
            )
            require_finite(value, name)
        require(abs(self.euler[1]) < 0.5 * math.pi, "euler", "θ must be in (−90°, 90°)")
        for name in ("position_sigma", "velocity_sigma", "joint_angle_sigma", "joint_rate_sigma"):
            require_positive(getattr(self, name), name)
        require(
            isinstance(self.attitude_sigma, tuple) and len(self.attitude_sigma) == 3,
            "attitude_sigma",
            f"must be a 3-tuple, got {self.attitude_sigma!r}",
        )
        require_positive(self.attitude_sigma, "attitude_sigma")


@dataclass(frozen=True)
class EstimatorConfig:
    ekf: VehicleEkfConfig = field(default_factory=VehicleEkfConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    health: HealthConfig = field(default_factory=HealthConfig)
