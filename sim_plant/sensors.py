"""Seeded sensor models of the plant: IMU, motion capture, GPS, barometer, magnetometer, encoders.

The sensors sample the plant's :class:`~sim_plant.state.TruthSample` (world W = NWU, body
B = FLU, SI units) and return typed, immutable samples. What they measure and with which
noise is configuration (:class:`SensorProfile`, ``PROFILES``); the models hold no numbers of
their own besides physical constants (ISA atmosphere, Earth radius) named below.

Models (docs/sensors.md has the derivations and the measured cost):

* IMU: ``gyro = ω_b + b_g + n_g``, ``accel = f_b + b_a + n_a``. ``f_b`` is the *specific
  force* (p̈ + g e₃ in B) — an accelerometer at rest reads +g up, not zero. The biases
  start at a seeded draw (σ ``*_bias_init``) and random-walk: at each sample
  ``b += σ_rw √Δt ξ`` with Δt the time since the previous IMU sample (one period when the
  suite is stepped regularly) and ξ ~ N(0, I).
* Motion capture: position + white noise; attitude = true attitude composed (on the body
  side) with a small random rotation ``Exp(r)``, r ~ N(0, σ² I) the axis-angle vector.
* GPS: white noise on position (horizontal and vertical σ per axis) and velocity; the noisy
  local position is projected to latitude/longitude around the home point with PX4's
  azimuthal-equidistant projection (``local_to_geodetic``/``geodetic_to_local``).
* Barometer: altitude AMSL = home + z + white noise, turned into pressure and temperature
  with the ISA troposphere.
* Magnetometer: ``Rᵀ m_W + n`` with a constant Earth field in W (NWU).
* Encoders: ``quantize(ζ + n)`` to steps of 2π/2^bits: noise first, then the quantizer,
  as in the real device whose output is an integer count.

Randomness: each sensor owns an ``np.random.Generator`` (PCG64) seeded from
``np.random.SeedSequence(seed).spawn(len(SENSOR_NAMES))[i]``, i its index in
``SENSOR_NAMES``. That tuple is append-only, so adding a sensor leaves the streams of the
others unchanged, and a sensor's stream does not depend on which other sensors a profile
has: the IMU of ``lab`` and of ``outdoor`` give bit-identical samples for the same seed.
"""

from __future__ import annotations

import math
import operator
import types
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ams_common.geodesy import (
    EARTH_RADIUS_M,
    geodetic_to_local,
    local_to_geodetic,
    reproject,
)
from ams_common.rotations import quat_exp, quat_from_rotation, quat_multiply, quat_normalize
from ams_common.typed_config import require, require_count, require_finite, require_positive
from sim_plant.state import TruthSample

__all__ = [
    "EARTH_RADIUS_M",
    "ISA_P0_PA",
    "PROFILES",
    "SENSOR_NAMES",
    "BaroConfig",
    "BaroSample",
    "EncoderConfig",
    "EncoderSample",
    "GpsConfig",
    "GpsSample",
    "ImuConfig",
    "ImuSample",
    "MagConfig",
    "MagSample",
    "MocapConfig",
    "MocapSample",
    "Sample",
    "SensorProfile",
    "SensorSuite",
    "altitude_to_pressure",
    "geodetic_to_local",
    "isa_temperature_c",
    "local_to_geodetic",
    "pressure_to_altitude",
    "profile",
]

# ---------------------------------------------------------------------------------------------
# Physical constants (not tunables: these define the models, they are not sensor properties)
# ---------------------------------------------------------------------------------------------

#: ISA sea-level pressure, Pa.
ISA_P0_PA = 101_325.0
#: ISA troposphere: p = P0 (1 − K h)^N with h in m (K = L/T0, N = g M/(R L)).
ISA_K_PER_M = 2.25577e-5
ISA_EXPONENT = 5.25588
#: ISA sea-level temperature, °C, and lapse rate, K/m (T = T0 − L h).
ISA_T0_C = 15.0
ISA_LAPSE_K_PER_M = 0.0065
#: Validity range of the ISA troposphere formulas, m AMSL (Dead Sea shore … tropopause).
ISA_MIN_ALT_M = -500.0
ISA_MAX_ALT_M = 11_000.0

#: Stream order of the per-sensor generators and order of the samples in a step.
#: Append-only: a new sensor goes at the end so the others keep their random streams.
SENSOR_NAMES = ("imu", "mocap", "gps", "baro", "mag", "encoders")

_US_PER_S = 1_000_000


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


def _check_rate(rate_hz: float, name: str = "rate_hz") -> None:
    """A rate must give a whole number of microseconds per period."""
    require_positive(rate_hz, name)
    period = _US_PER_S / rate_hz
    require(
        abs(period - round(period)) < 1e-9 * period and round(period) >= 1,
        name,
        f"1e6/rate_hz must be a whole number of microseconds, got {period!r} µs",
    )


def _period_us(rate_hz: float) -> int:
    return round(_US_PER_S / rate_hz)


@dataclass(frozen=True)
class ImuConfig:
    """Gyroscope + accelerometer at the body COM, axes along B.

    Noises are σ *per sample* and per axis (a discrete-time white sequence), so they do not
    change with the rate. The biases are random walks: σ_rw is the standard deviation
    growth rate, Var(b(t) − b(0)) = σ_rw² t. Defaults are those of a good consumer MEMS IMU
    (ICM-42688 class): 1e-4 rad/s/√s ≈ 0.34 °/h/√s gyro bias instability growth, 1e-3
    m/s²/√s accel; the turn-on biases are what is left after a factory/level calibration.
    """

    rate_hz: float = 500.0
    gyro_noise: float = 0.005  # rad/s, σ per sample and axis
    gyro_bias_rw: float = 1e-4  # rad/s/√s
    gyro_bias_init: float = 1e-3  # rad/s, σ of the turn-on bias, per axis
    accel_noise: float = 0.05  # m/s², σ per sample and axis
    accel_bias_rw: float = 1e-3  # m/s²/√s
    accel_bias_init: float = 0.01  # m/s², σ of the turn-on bias, per axis
    # Full scale, per axis: a reading beyond it is clipped there, as the sensor's ADC does
    # (±16 g and ±2000 °/s: the ICM-42688's widest ranges, PX4's HIL_SENSOR ranges). A flight
    # stays far inside them; a touchdown's impact reaches the accelerometer's.
    accel_range: float = 16.0 * 9.80665  # m/s²
    gyro_range: float = math.radians(2000.0)  # rad/s

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        for name in (
            "gyro_noise", "gyro_bias_rw", "gyro_bias_init",
            "accel_noise", "accel_bias_rw", "accel_bias_init",
        ):  # fmt: skip
            require_positive(getattr(self, name), name, allow_zero=True)
        require_positive(self.accel_range, "accel_range")
        require_positive(self.gyro_range, "gyro_range")


@dataclass(frozen=True)
class MocapConfig:
    """Motion capture pose of the body frame (position of the COM in W, attitude B→W)."""

    rate_hz: float = 100.0
    position_noise: float = 0.001  # m, σ per axis
    attitude_noise_deg: float = 0.1  # deg, σ of each component of the axis-angle error

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        require_positive(self.position_noise, "position_noise", allow_zero=True)
        require_positive(self.attitude_noise_deg, "attitude_noise_deg", allow_zero=True)


@dataclass(frozen=True)
class GpsConfig:
    """GNSS receiver: position and velocity with white noise, projected around home.

    The default home is PX4 SITL's (Zürich Irchel park). ``horizontal_noise`` is σ of *each*
    horizontal axis (north, west), so the horizontal error radius has RMS √2 σ.
    """

    rate_hz: float = 10.0
    horizontal_noise: float = 0.3  # m, σ per horizontal axis
    vertical_noise: float = 0.5  # m, σ
    velocity_noise: float = 0.1  # m/s, σ per axis
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0  # m AMSL of the world origin

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        require_positive(self.horizontal_noise, "horizontal_noise", allow_zero=True)
        require_positive(self.vertical_noise, "vertical_noise", allow_zero=True)
        require_positive(self.velocity_noise, "velocity_noise", allow_zero=True)
        require_finite(self.home_lat_deg, "home_lat_deg")
        require(-90.0 < self.home_lat_deg < 90.0, "home_lat_deg", "must be in (-90, 90)")
        require_finite(self.home_lon_deg, "home_lon_deg")
        require(-180.0 <= self.home_lon_deg <= 180.0, "home_lon_deg", "must be in [-180, 180]")
        _check_home_alt(self.home_alt_m)


def _check_home_alt(home_alt_m: float) -> None:
    require_finite(home_alt_m, "home_alt_m")
    require(
        ISA_MIN_ALT_M <= home_alt_m <= ISA_MAX_ALT_M,
        "home_alt_m",
        f"must be in [{ISA_MIN_ALT_M}, {ISA_MAX_ALT_M}] m (ISA troposphere), got {home_alt_m}",
    )


@dataclass(frozen=True)
class BaroConfig:
    """Barometric altimeter: white noise on altitude, reported through the ISA model."""

    rate_hz: float = 50.0
    altitude_noise: float = 0.1  # m, σ
    home_alt_m: float = 488.0  # m AMSL of the world origin (must equal gps.home_alt_m)

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        require_positive(self.altitude_noise, "altitude_noise", allow_zero=True)
        _check_home_alt(self.home_alt_m)


@dataclass(frozen=True)
class MagConfig:
    """Three-axis magnetometer, axes along B.

    ``field_nwu_gauss`` is the Earth field in the world frame W (NWU). The default is
    Zürich's, as PX4 SITL: (N, E, D) = (0.21, 0.0, 0.42) G from the WMM, i.e. NWU
    (0.21, −0.0, −0.42) — pointing north and down. It is stored in W directly so that no
    NED/NWU flip happens outside the MAVLink bridge (docs/conventions.md).
    """

    rate_hz: float = 100.0
    noise_gauss: float = 0.005  # G, σ per axis (0.5 µT: a typical MEMS magnetometer)
    field_nwu_gauss: tuple[float, float, float] = (0.21, 0.0, -0.42)

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        require_positive(self.noise_gauss, "noise_gauss", allow_zero=True)
        require(
            isinstance(self.field_nwu_gauss, tuple) and len(self.field_nwu_gauss) == 3,
            "field_nwu_gauss",
            f"must be a 3-tuple, got {self.field_nwu_gauss!r}",
        )
        require_finite(self.field_nwu_gauss, "field_nwu_gauss")
        require(any(v != 0.0 for v in self.field_nwu_gauss), "field_nwu_gauss", "must not be zero")


#: Largest resolution accepted for an encoder (2^32 counts per turn is already far below
#: the noise of any real one).
_MAX_ENCODER_BITS = 32


@dataclass(frozen=True)
class EncoderConfig:
    """Absolute encoders on the two arm joints (same configuration for both)."""

    rate_hz: float = 500.0
    bits: int = 12  # counts per turn = 2^bits
    noise_deg: float = 0.02  # deg, σ of the angle before quantization

    def __post_init__(self) -> None:
        _check_rate(self.rate_hz)
        require_count(self.bits, "bits", 1, _MAX_ENCODER_BITS)
        require_positive(self.noise_deg, "noise_deg", allow_zero=True)

    @property
    def step_rad(self) -> float:
        """Quantization step, rad: 2π / 2^bits."""
        return 2.0 * math.pi / (1 << self.bits)


@dataclass(frozen=True)
class SensorProfile:
    """Which sensors the plant has and how they behave. ``None`` = sensor absent."""

    imu: ImuConfig = field(default_factory=ImuConfig)
    mocap: MocapConfig | None = None
    gps: GpsConfig | None = None
    baro: BaroConfig | None = None
    mag: MagConfig | None = None
    encoders: EncoderConfig = field(default_factory=EncoderConfig)

    def __post_init__(self) -> None:
        kinds = {
            "imu": ImuConfig, "mocap": MocapConfig, "gps": GpsConfig,
            "baro": BaroConfig, "mag": MagConfig, "encoders": EncoderConfig,
        }  # fmt: skip
        for name, kind in kinds.items():
            value = getattr(self, name)
            optional = name not in ("imu", "encoders")
            require(
                isinstance(value, kind) or (optional and value is None),
                name,
                f"must be a {kind.__name__}{' or None' if optional else ''}, got {value!r}",
            )
        if self.gps is not None and self.baro is not None:
            require(
                self.baro.home_alt_m == self.gps.home_alt_m,
                "baro.home_alt_m",
                f"must equal gps.home_alt_m ({self.gps.home_alt_m}), got {self.baro.home_alt_m}",
            )

    def configs(self) -> dict[str, object]:
        """The present sensors' configurations, in ``SENSOR_NAMES`` order."""
        return {n: getattr(self, n) for n in SENSOR_NAMES if getattr(self, n) is not None}


PROFILES: Mapping[str, SensorProfile] = types.MappingProxyType(
    {
        # docs/conventions.md, noise profile lab (default for scored runs).
        "lab": SensorProfile(imu=ImuConfig(), mocap=MocapConfig(), encoders=EncoderConfig()),
        # docs/conventions.md, profile outdoor: GPS, baro and magnetometer instead of mocap.
        "outdoor": SensorProfile(
            imu=ImuConfig(),
            gps=GpsConfig(),
            baro=BaroConfig(),
            mag=MagConfig(),
            encoders=EncoderConfig(),
        ),
    }
)


def profile(name: str) -> SensorProfile:
    """The named profile of ``PROFILES``; ``ValueError`` naming an unknown one."""
    try:
        return PROFILES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"profile: unknown sensor profile {name!r} (known: {', '.join(sorted(PROFILES))})"
        ) from None


# ---------------------------------------------------------------------------------------------
# Samples (immutable: frozen dataclasses holding read-only arrays)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ImuSample:
    t_us: int  # µs, simulated time of the measurement
    gyro: np.ndarray  # (3,) rad/s, body angular velocity in B, with bias and noise
    accel: np.ndarray  # (3,) m/s², specific force in B (reads +g up at rest), bias and noise


@dataclass(frozen=True, slots=True)
class MocapSample:
    t_us: int
    position: np.ndarray  # (3,) m, body COM in W
    quaternion: np.ndarray  # (4,) [w, x, y, z], unit, body→world (rotates B vectors into W), w ≥ 0


@dataclass(frozen=True, slots=True)
class GpsSample:
    t_us: int
    lat_deg: float  # deg, WGS-84 latitude of the noisy position
    lon_deg: float  # deg, longitude (east positive)
    alt_m: float  # m AMSL = home_alt_m + position_local[2]
    velocity: np.ndarray  # (3,) m/s in W (NWU)
    position_local: np.ndarray  # (3,) m in W, the noisy position that lat/lon/alt encode


@dataclass(frozen=True, slots=True)
class BaroSample:
    t_us: int
    pressure_pa: float  # Pa, ISA pressure at altitude_m
    temperature_c: float  # °C, ISA temperature at altitude_m
    altitude_m: float  # m AMSL, noisy (home_alt_m + z + noise)


@dataclass(frozen=True, slots=True)
class MagSample:
    t_us: int
    field_body: np.ndarray  # (3,) gauss, Earth field in B, with noise


@dataclass(frozen=True, slots=True)
class EncoderSample:
    t_us: int
    angles: np.ndarray  # (2,) rad, [ζ₁, ζ₂], multiples of the quantization step (not wrapped)


Sample = ImuSample | MocapSample | GpsSample | BaroSample | MagSample | EncoderSample


def _frozen(values: tuple[float, ...], _array=np.array) -> np.ndarray:
    """A read-only float array of ``values`` (samples are values: nobody edits them)."""
    a = _array(values)
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------------------------
# Atmosphere and geodesy (public: the flight controller's side needs the inverse maps)
# ---------------------------------------------------------------------------------------------


def altitude_to_pressure(altitude_m: float) -> float:
    """ISA troposphere: p = 101325 (1 − 2.25577e-5 h)^5.25588, h in m AMSL → Pa."""
    base = 1.0 - ISA_K_PER_M * altitude_m
    if not base > 0.0:  # also catches NaN; a negative base would give a complex power
        raise ValueError(f"altitude_m: {altitude_m!r} m is outside the ISA model")
    return ISA_P0_PA * base**ISA_EXPONENT


def pressure_to_altitude(pressure_pa: float) -> float:
    """Inverse of :func:`altitude_to_pressure`: Pa → m AMSL."""
    if not pressure_pa > 0.0:
        raise ValueError(f"pressure_pa: must be positive, got {pressure_pa!r}")
    return (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT)) / ISA_K_PER_M


def isa_temperature_c(altitude_m: float) -> float:
    """ISA troposphere temperature, °C, at ``altitude_m`` m AMSL."""
    return ISA_T0_C - ISA_LAPSE_K_PER_M * altitude_m


# ---------------------------------------------------------------------------------------------
# Sensor models. Each draws its normals into a preallocated buffer in one call, works on
# Python floats (cheaper than numpy for 3-vectors) and allocates only the sample it returns.
# ---------------------------------------------------------------------------------------------


def _clipped(v: tuple[float, float, float], full_scale: float) -> tuple[float, float, float]:
    """Each axis clipped to ±full_scale (a reading within it is returned as it is)."""
    lo = -full_scale
    return (
        min(max(v[0], lo), full_scale),
        min(max(v[1], lo), full_scale),
        min(max(v[2], lo), full_scale),
    )


class _Imu:
    __slots__ = ("_bias", "_buf", "_rng", "_sa", "_sg", "_t_prev", "_wa", "_wg", "cfg")

    def __init__(self, cfg: ImuConfig) -> None:
        self.cfg = cfg
        self._sg, self._sa = cfg.gyro_noise, cfg.accel_noise
        self._wg, self._wa = cfg.gyro_bias_rw, cfg.accel_bias_rw
        self._buf = np.empty(12)  # [n_g (3), n_a (3), ξ_g (3), ξ_a (3)]

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        b = rng.standard_normal(6).tolist()  # turn-on biases: the stream's first 6 draws
        gi, ai = self.cfg.gyro_bias_init, self.cfg.accel_bias_init
        self._bias = [gi * b[0], gi * b[1], gi * b[2], ai * b[3], ai * b[4], ai * b[5]]
        self._t_prev = -1

    def sample(self, truth: TruthSample, t: int) -> ImuSample:
        self._rng.standard_normal(out=self._buf)
        z = self._buf.tolist()
        b = self._bias
        if self._t_prev >= 0:  # random walk over the time since the previous sample
            r = math.sqrt((t - self._t_prev) / _US_PER_S)
            wg, wa = self._wg * r, self._wa * r
            b[0] += wg * z[6]
            b[1] += wg * z[7]
            b[2] += wg * z[8]
            b[3] += wa * z[9]
            b[4] += wa * z[10]
            b[5] += wa * z[11]
        self._t_prev = t
        w0, w1, w2 = truth.omega_body.tolist()
        f0, f1, f2 = truth.specific_force_body.tolist()
        sg, sa = self._sg, self._sa
        rg, ra = self.cfg.gyro_range, self.cfg.accel_range
        gyro = (w0 + b[0] + sg * z[0], w1 + b[1] + sg * z[1], w2 + b[2] + sg * z[2])
        accel = (f0 + b[3] + sa * z[3], f1 + b[4] + sa * z[4], f2 + b[5] + sa * z[5])
        return ImuSample(t, _frozen(_clipped(gyro, rg)), _frozen(_clipped(accel, ra)))

    @property
    def bias(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self._bias[:3]), np.array(self._bias[3:])


class _Mocap:
    __slots__ = ("_buf", "_rng", "_sa", "_sp", "cfg")

    def __init__(self, cfg: MocapConfig) -> None:
        self.cfg = cfg
        self._sp = cfg.position_noise
        self._sa = math.radians(cfg.attitude_noise_deg)
        self._buf = np.empty(6)  # [n_p (3), r (3)]

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def sample(self, truth: TruthSample, t: int) -> MocapSample:
        self._rng.standard_normal(out=self._buf)
        z = self._buf.tolist()
        x, y, zz = truth.q[0:3].tolist()
        sp = self._sp
        position = _frozen((x + sp * z[0], y + sp * z[1], zz + sp * z[2]))
        # δq = Exp(r), r the body-frame axis-angle error; q_meas = q ⊗ δq (R_meas = R Exp(r)),
        # unit and with the canonical sign w ≥ 0 (the same attitude, the same quaternion).
        sa = self._sa
        dq = quat_exp(sa * z[3], sa * z[4], sa * z[5])
        q = quat_normalize(quat_multiply(quat_from_rotation(truth.R.tolist()), dq))
        return MocapSample(t, position, _frozen(q))


class _Gps:
    __slots__ = ("_alt0", "_buf", "_c0", "_lat0", "_lon0", "_rng", "_s0", "_sh", "_sv", "_svel")

    def __init__(self, cfg: GpsConfig) -> None:
        self._sh, self._sv = cfg.horizontal_noise, cfg.vertical_noise
        self._svel = cfg.velocity_noise
        self._lat0, self._lon0 = math.radians(cfg.home_lat_deg), math.radians(cfg.home_lon_deg)
        self._s0, self._c0 = math.sin(self._lat0), math.cos(self._lat0)
        self._alt0 = cfg.home_alt_m
        self._buf = np.empty(6)  # [n_pos (3), n_vel (3)]

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def sample(self, truth: TruthSample, t: int) -> GpsSample:
        self._rng.standard_normal(out=self._buf)
        z = self._buf.tolist()
        x, y, zz = truth.q[0:3].tolist()
        vx, vy, vz = truth.qd[0:3].tolist()
        sh, sv, svel = self._sh, self._sv, self._svel
        px, py, pz = x + sh * z[0], y + sh * z[1], zz + sv * z[2]
        lat, lon = reproject(px, -py, self._lat0, self._lon0, self._s0, self._c0)
        velocity = _frozen((vx + svel * z[3], vy + svel * z[4], vz + svel * z[5]))
        return GpsSample(
            t, math.degrees(lat), math.degrees(lon), self._alt0 + pz, velocity,
            _frozen((px, py, pz)),
        )  # fmt: skip


class _Baro:
    __slots__ = ("_alt0", "_rng", "_s", "cfg")

    def __init__(self, cfg: BaroConfig) -> None:
        self.cfg = cfg
        self._s, self._alt0 = cfg.altitude_noise, cfg.home_alt_m

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def sample(self, truth: TruthSample, t: int) -> BaroSample:
        h = self._alt0 + float(truth.q[2]) + self._s * self._rng.standard_normal()
        base = 1.0 - ISA_K_PER_M * h
        if not base > 0.0:
            raise ValueError(f"truth.q: altitude {h} m AMSL is outside the ISA model")
        return BaroSample(t, ISA_P0_PA * base**ISA_EXPONENT, ISA_T0_C - ISA_LAPSE_K_PER_M * h, h)


class _Mag:
    __slots__ = ("_buf", "_m", "_rng", "_s")

    def __init__(self, cfg: MagConfig) -> None:
        self._s = cfg.noise_gauss
        self._m = tuple(float(v) for v in cfg.field_nwu_gauss)
        self._buf = np.empty(3)

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def sample(self, truth: TruthSample, t: int) -> MagSample:
        self._rng.standard_normal(out=self._buf)
        z0, z1, z2 = self._buf.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = truth.R.tolist()
        mx, my, mz = self._m
        s = self._s
        return MagSample(
            t,
            _frozen((  # Rᵀ m_W + n
                r00 * mx + r10 * my + r20 * mz + s * z0,
                r01 * mx + r11 * my + r21 * mz + s * z1,
                r02 * mx + r12 * my + r22 * mz + s * z2,
            )),
        )  # fmt: skip


class _Encoders:
    __slots__ = ("_buf", "_rng", "_s", "_step")

    def __init__(self, cfg: EncoderConfig) -> None:
        self._s = math.radians(cfg.noise_deg)
        self._step = cfg.step_rad
        self._buf = np.empty(2)

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def sample(self, truth: TruthSample, t: int) -> EncoderSample:
        self._rng.standard_normal(out=self._buf)
        z0, z1 = self._buf.tolist()
        a0, a1 = truth.q[6:8].tolist()
        s, step = self._s, self._step
        # Noise first, then the quantizer: the reading is an integer count (round half up).
        c0 = math.floor((a0 + s * z0) / step + 0.5)
        c1 = math.floor((a1 + s * z1) / step + 0.5)
        return EncoderSample(t, _frozen((c0 * step, c1 * step)))


_MODELS: dict[str, type] = {
    "imu": _Imu, "mocap": _Mocap, "gps": _Gps, "baro": _Baro, "mag": _Mag, "encoders": _Encoders,
}  # fmt: skip

_TRUTH_SHAPES = (
    ("q", (8,)), ("qd", (8,)), ("R", (3, 3)), ("omega_body", (3,)),
    ("specific_force_body", (3,)), ("rotor_speeds", (4,)),
)  # fmt: skip


def _truth_is_sane(truth: TruthSample) -> bool:
    """Fast check (≈1.5 µs): right shapes and no NaN/inf anywhere in ``truth``."""
    try:
        q, qd, R = truth.q, truth.qd, truth.R
        w, f, rs = truth.omega_body, truth.specific_force_body, truth.rotor_speeds
        if (
            q.shape != (8,) or qd.shape != (8,) or R.shape != (3, 3)
            or w.shape != (3,) or f.shape != (3,) or rs.shape != (4,)
        ):  # fmt: skip
            return False
        # A NaN or inf anywhere makes the sum non-finite (only absurd magnitudes ≳1e307
        # overflow falsely; the slow check below lets those through).
        total = sum(q.tolist()) + sum(qd.tolist()) + sum(R.ravel().tolist())
        total += sum(w.tolist()) + sum(f.tolist()) + sum(rs.tolist())
        return math.isfinite(total)
    except (AttributeError, TypeError):
        return False


def _check_truth(truth: TruthSample) -> None:
    """Slow, precise check behind :func:`_truth_is_sane`: raise naming the bad field."""
    require(isinstance(truth, TruthSample), "truth", f"must be a TruthSample, got {truth!r}")
    for name, shape in _TRUTH_SHAPES:
        value = getattr(truth, name)
        require(
            isinstance(value, np.ndarray) and value.shape == shape,
            f"truth.{name}",
            f"must be a numpy array of shape {shape}, got {getattr(value, 'shape', value)!r}",
        )
        require(
            value.dtype.kind in "fiu",
            f"truth.{name}",
            f"must hold real numbers, got dtype {value.dtype}",
        )
        bad = np.flatnonzero(~np.isfinite(value))
        require(
            bad.size == 0,
            f"truth.{name}",
            f"must be finite, got {value.ravel()[bad[:1]].tolist()} at flat index "
            f"{bad[:1].tolist()}",
        )


# ---------------------------------------------------------------------------------------------
# The suite
# ---------------------------------------------------------------------------------------------


class SensorSuite:
    """All sensors of one profile, sampled on the physics clock.

    ``sample(truth)`` is called once per physics step with strictly increasing
    ``truth.t_us`` (a multiple of ``physics_dt_us``); it returns the samples due at that
    instant — those whose period divides ``t_us`` — in ``SENSOR_NAMES`` order. Every sensor
    is due at t = 0. Each period must be a multiple of ``physics_dt_us``.
    """

    __slots__ = (
        "_last_t", "_models", "_schedule", "_seed", "_tick",
        "periods_us", "physics_dt_us", "profile",
    )  # fmt: skip

    def __init__(self, profile: SensorProfile, seed: int, physics_dt_us: int = 1000) -> None:
        require(
            isinstance(profile, SensorProfile),
            "profile",
            f"must be a SensorProfile, got {profile!r}",
        )
        require(
            isinstance(physics_dt_us, int) and not isinstance(physics_dt_us, bool)
            and physics_dt_us > 0,
            "physics_dt_us",
            f"must be a positive integer (µs), got {physics_dt_us!r}",
        )  # fmt: skip
        self.profile = profile
        self.physics_dt_us = physics_dt_us
        periods: dict[str, int] = {}
        for name, cfg in profile.configs().items():
            period = _period_us(cfg.rate_hz)
            require(
                period % physics_dt_us == 0,
                f"{name}.rate_hz",
                f"period {period} µs ({cfg.rate_hz} Hz) is not a multiple of "
                f"physics_dt_us={physics_dt_us}",
            )
            periods[name] = period
        self.periods_us: Mapping[str, int] = types.MappingProxyType(periods)
        self._tick = math.gcd(*periods.values())  # nothing is due unless t_us % tick == 0
        self._models = {name: _MODELS[name](cfg) for name, cfg in profile.configs().items()}
        self._schedule = tuple((periods[n], m.sample) for n, m in self._models.items())
        self._seed = None  # so that reset(None) below is refused rather than "reused"
        self.reset(seed)

    @property
    def seed(self) -> int:
        """The seed of the current run (the last ``reset``)."""
        return self._seed

    def reset(self, seed: int | None = None) -> None:
        """Start over: fresh generators from ``seed`` (default: the current seed), turn-on
        biases redrawn, the clock forgotten. Same seed → the same samples, bit for bit."""
        if seed is None:
            seed = self._seed
        require(
            isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0,
            "seed",
            f"must be a non-negative integer, got {seed!r}",
        )
        self._seed = int(seed)
        children = np.random.SeedSequence(self._seed).spawn(len(SENSOR_NAMES))
        for name, model in self._models.items():
            model.reset(np.random.Generator(np.random.PCG64(children[SENSOR_NAMES.index(name)])))
        self._last_t = -1

    def any_due(self, t_us: int) -> bool:
        """Whether any sensor samples at ``t_us`` — so the caller can skip building a truth."""
        return not t_us % self._tick and any(not t_us % period for period, _ in self._schedule)

    def sample(self, truth: TruthSample) -> list[Sample]:
        """The samples due at ``truth.t_us``, in ``SENSOR_NAMES`` order (maybe none)."""
        try:
            t = truth.t_us
        except AttributeError:
            _check_truth(truth)  # raises: not a TruthSample
            raise
        if type(t) is not int:
            t = self._bad_time(t)
        if t <= self._last_t or t % self.physics_dt_us:
            self._bad_time(t)
        if t % self._tick:
            self._last_t = t
            return []
        if not _truth_is_sane(truth):
            _check_truth(truth)  # raises, naming the field (unless only a sum overflowed)
        self._last_t = t
        return [sample(truth, t) for period, sample in self._schedule if not t % period]

    def _bad_time(self, t: object) -> int:
        try:
            t = operator.index(t)
        except TypeError:
            raise ValueError(f"truth.t_us: must be an integer (µs), got {t!r}") from None
        require(t >= 0, "truth.t_us", f"must be non-negative, got {t}")
        require(
            t > self._last_t,
            "truth.t_us",
            f"must increase from call to call (previous {self._last_t}, got {t}); "
            "reset() to start over",
        )
        require(
            t % self.physics_dt_us == 0,
            "truth.t_us",
            f"{t} is not a multiple of physics_dt_us={self.physics_dt_us}",
        )
        return t

    @property
    def imu_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """The IMU's current true biases (gyro (3,) rad/s, accel (3,) m/s²), copies.

        For diagnostics and scoring (an estimator's bias estimate against the truth); the
        flight controller never sees this.
        """
        return self._models["imu"].bias
