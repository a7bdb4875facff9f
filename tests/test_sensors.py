"""Sensor models (sim_plant/sensors.py): statistics, geometry, rates, determinism, errors.

Truth samples are built by hand (no dynamics). Every random number comes from fixed seeds,
so the statistical tolerances below are checked once, not gambled on at every run; they are
still set several standard errors wide so that a changed seed would pass as well.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ams_common.typed_config import from_mapping, to_mapping
from sim_plant.sensors import (
    PROFILES,
    SENSOR_NAMES,
    BaroConfig,
    BaroSample,
    EncoderConfig,
    EncoderSample,
    GpsConfig,
    GpsSample,
    ImuConfig,
    ImuSample,
    MagConfig,
    MagSample,
    MocapConfig,
    MocapSample,
    SensorProfile,
    SensorSuite,
    altitude_to_pressure,
    geodetic_to_local,
    isa_temperature_c,
    local_to_geodetic,
    pressure_to_altitude,
    profile,
)
from sim_plant.state import TruthSample
from tests.helpers import rot_x, rot_y, rot_z

G = 9.81
DERANDOMIZED = settings(derandomize=True, max_examples=200, deadline=None)


# ------------------------------------------------------------------------------- helpers


def euler_to_rot(phi: float, theta: float, psi: float) -> np.ndarray:
    return rot_z(psi) @ rot_y(theta) @ rot_x(phi)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """log map of a rotation of angle < π/2 (enough for noise)."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = np.linalg.norm(v)
    return v if s == 0.0 else v * (math.asin(s) / s)


def make_truth(
    t_us: int = 0,
    *,
    position=(0.0, 0.0, 0.0),
    euler=(0.0, 0.0, 0.0),
    joints=(0.0, 0.0),
    velocity=(0.0, 0.0, 0.0),
    omega=(0.0, 0.0, 0.0),
    specific_force=(0.0, 0.0, G),
) -> TruthSample:
    q = np.array([*position, *euler, *joints], dtype=float)
    qd = np.array([*velocity, 0.0, 0.0, 0.0, 0.0, 0.0], dtype=float)
    return TruthSample(
        t_us=t_us,
        q=q,
        qd=qd,
        R=euler_to_rot(*euler),
        omega_body=np.array(omega, dtype=float),
        specific_force_body=np.array(specific_force, dtype=float),
        rotor_speeds=np.full(4, 800.0),
    )


def run(suite: SensorSuite, truths) -> list:
    out = []
    for truth in truths:
        out.extend(suite.sample(truth))
    return out


def steps(n: int, dt_us: int, t0: int = 0, **kwargs):
    """n truths, dt_us apart, sharing the same state."""
    base = make_truth(t0, **kwargs)
    return [dataclasses.replace(base, t_us=t0 + k * dt_us) for k in range(n)]


def sample_key(s) -> tuple:
    """A comparable form of a sample (arrays by their exact bytes)."""
    return tuple(
        getattr(s, f.name).tobytes() if isinstance(getattr(s, f.name), np.ndarray)
        else getattr(s, f.name)
        for f in dataclasses.fields(s)
    )  # fmt: skip


def assert_std(x: np.ndarray, sigma: float, rel: float = 0.03) -> None:
    """Per-column: std within rel of sigma, mean within 5 standard errors of zero."""
    x = np.asarray(x).reshape(len(x), -1)
    std = x.std(axis=0, ddof=1)
    assert np.allclose(std, sigma, rtol=rel), (std, sigma)
    assert np.all(np.abs(x.mean(axis=0)) < 5.0 * sigma / math.sqrt(len(x))), x.mean(axis=0)


# -------------------------------------------------------------- one long run, all sensors

N_STATS = 20_000
STATS_DT = 2_000  # µs: every sensor at 500 Hz below, so each step yields one of each
STATS_EULER = (0.2, -0.3, 1.0)
STATS_POS = (1.0, -2.0, 3.0)
STATS_VEL = (0.5, -0.2, 0.1)
STATS_OMEGA = (0.1, -0.2, 0.3)
STATS_SF = (0.3, -0.4, 9.7)


def fast(cfg):
    return dataclasses.replace(cfg, rate_hz=500.0)


STATS_PROFILE = SensorProfile(
    imu=ImuConfig(),
    mocap=fast(MocapConfig()),
    gps=fast(GpsConfig()),
    baro=fast(BaroConfig()),
    mag=fast(MagConfig()),
    encoders=EncoderConfig(),
)


@pytest.fixture(scope="module")
def stats():
    suite = SensorSuite(STATS_PROFILE, seed=12345, physics_dt_us=STATS_DT)
    joint_rng = np.random.default_rng(7)  # the joints sweep the encoder grid
    base = make_truth(
        position=STATS_POS, euler=STATS_EULER, velocity=STATS_VEL,
        omega=STATS_OMEGA, specific_force=STATS_SF,
    )  # fmt: skip
    by_type: dict[type, list] = {}
    joints, biases = [], []
    for k in range(N_STATS):
        zeta = joint_rng.uniform(-1.5, 1.5, 2)
        q = base.q.copy()
        q[6:8] = zeta
        truth = dataclasses.replace(base, t_us=k * STATS_DT, q=q)
        samples = suite.sample(truth)
        assert [type(s) for s in samples] == [
            ImuSample, MocapSample, GpsSample, BaroSample, MagSample, EncoderSample,
        ]  # fmt: skip
        for s in samples:
            by_type.setdefault(type(s), []).append(s)
        joints.append(zeta)
        biases.append(np.concatenate(suite.imu_bias))
    return {"base": base, "samples": by_type, "joints": np.array(joints),
            "bias": np.array(biases)}  # fmt: skip


def test_gyro_and_accel_white_noise(stats):
    imu = stats["samples"][ImuSample]
    gyro = np.array([s.gyro for s in imu])
    accel = np.array([s.accel for s in imu])
    bias = stats["bias"]
    cfg = STATS_PROFILE.imu
    assert_std(gyro - STATS_OMEGA - bias[:, :3], cfg.gyro_noise)
    assert_std(accel - STATS_SF - bias[:, 3:], cfg.accel_noise)


def test_bias_increments_match_random_walk(stats):
    """Long run: b_{k+1} − b_k ~ N(0, σ_rw² Δt), independent (no drift, no memory)."""
    cfg = STATS_PROFILE.imu
    dt = STATS_DT * 1e-6
    inc = np.diff(stats["bias"], axis=0)
    assert_std(inc[:, :3], cfg.gyro_bias_rw * math.sqrt(dt))
    assert_std(inc[:, 3:], cfg.accel_bias_rw * math.sqrt(dt))
    # white increments: lag-1 correlation ≈ 0 (standard error 1/√N ≈ 0.007)
    for j in range(6):
        r = np.corrcoef(inc[1:, j], inc[:-1, j])[0, 1]
        assert abs(r) < 0.04


def test_bias_variance_grows_linearly_over_seeds():
    """Var(b(t) − b(0)) = σ_rw² t across independent seeds; Var(b(0)) = σ_init²."""
    cfg = ImuConfig(gyro_noise=0.0, accel_noise=0.0)  # the measurement is truth + bias
    prof = SensorProfile(imu=cfg, encoders=EncoderConfig(rate_hz=1.0))
    n_seeds, n_steps, dt_us = 300, 500, 2_000
    omega = (0.1, -0.2, 0.3)
    truths = steps(n_steps, dt_us, omega=omega)
    suite = SensorSuite(prof, seed=0, physics_dt_us=dt_us)
    gyro = np.empty((n_seeds, n_steps, 3))
    accel = np.empty((n_seeds, n_steps, 3))
    for seed in range(n_seeds):
        suite.reset(seed)
        imu = [s for s in run(suite, truths) if isinstance(s, ImuSample)]
        gyro[seed] = [s.gyro for s in imu]
        accel[seed] = [s.accel for s in imu]
    bg, ba = gyro - omega, accel - (0.0, 0.0, G)
    for b, sigma0, sigma_rw in ((bg, cfg.gyro_bias_init, cfg.gyro_bias_rw),
                                (ba, cfg.accel_bias_init, cfg.accel_bias_rw)):  # fmt: skip
        assert b[:, 0].std() == pytest.approx(sigma0, rel=0.10)
        for k in (50, 125, 250, 499):
            t = k * dt_us * 1e-6
            var = np.var(b[:, k] - b[:, 0])
            assert var == pytest.approx(sigma_rw**2 * t, rel=0.20), (k, var)


def test_accelerometer_measures_specific_force_at_rest():
    """Stationary and level, f_b = (0, 0, +g): the accelerometer reads +g up, not zero."""
    suite = SensorSuite(profile("lab"), seed=3, physics_dt_us=2_000)
    acc, bias = [], []
    for truth in steps(5_000, 2_000, specific_force=(0.0, 0.0, G)):
        for s in suite.sample(truth):
            if isinstance(s, ImuSample):
                acc.append(s.accel)
                bias.append(suite.imu_bias[1])
    acc, bias = np.array(acc), np.array(bias)
    assert np.allclose(acc.mean(axis=0), (0.0, 0.0, G), atol=0.06)  # bias σ 0.01, noise σ 0.05
    sigma = profile("lab").imu.accel_noise
    tol = 5 * sigma / math.sqrt(len(acc))
    assert np.all(np.abs((acc - bias).mean(axis=0) - (0.0, 0.0, G)) < tol)


def test_mocap_noise(stats):
    mocap = stats["samples"][MocapSample]
    cfg = STATS_PROFILE.mocap
    pos = np.array([s.position for s in mocap])
    assert_std(pos - STATS_POS, cfg.position_noise)
    R = stats["base"].R
    quats = np.array([s.quaternion for s in mocap])
    assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-12)
    assert np.all(quats[:, 0] >= 0.0)
    # error rotation on the body side: R_meas = R Exp(r), r ~ N(0, σ² I)
    r = np.array([rotation_vector(R.T @ quat_to_rot(qm)) for qm in quats])
    assert_std(r, math.radians(cfg.attitude_noise_deg))


def test_gps_noise_and_encoding(stats):
    gps = stats["samples"][GpsSample]
    cfg = STATS_PROFILE.gps
    local = np.array([s.position_local for s in gps])
    err = local - STATS_POS
    assert_std(err[:, :2], cfg.horizontal_noise)
    assert_std(err[:, 2], cfg.vertical_noise)
    assert_std(np.array([s.velocity for s in gps]) - STATS_VEL, cfg.velocity_noise)
    home = (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
    for s in gps[:500]:
        assert s.alt_m == pytest.approx(cfg.home_alt_m + s.position_local[2], abs=1e-9)
        back = geodetic_to_local(s.lat_deg, s.lon_deg, s.alt_m, *home)
        assert np.allclose(back, s.position_local, atol=1e-6)


def test_baro_noise_and_isa_round_trip(stats):
    baro = stats["samples"][BaroSample]
    cfg = STATS_PROFILE.baro
    alt = np.array([s.altitude_m for s in baro])
    assert_std(alt - (cfg.home_alt_m + STATS_POS[2]), cfg.altitude_noise)
    for s in baro[:500]:
        assert pressure_to_altitude(s.pressure_pa) == pytest.approx(s.altitude_m, abs=1e-6)
        assert s.temperature_c == pytest.approx(isa_temperature_c(s.altitude_m))


def test_mag_noise(stats):
    mag = stats["samples"][MagSample]
    cfg = STATS_PROFILE.mag
    expected = stats["base"].R.T @ np.array(cfg.field_nwu_gauss)
    assert_std(np.array([s.field_body for s in mag]) - expected, cfg.noise_gauss)


def test_encoder_noise_on_the_grid(stats):
    enc = np.array([s.angles for s in stats["samples"][EncoderSample]])
    cfg = STATS_PROFILE.encoders
    step = cfg.step_rad
    codes = enc / step
    assert np.allclose(codes, np.round(codes), rtol=0.0, atol=1e-9)
    # truth spread over the cells: error = noise + independent uniform quantization error
    sigma = math.radians(cfg.noise_deg)
    assert_std(enc - stats["joints"], math.sqrt(sigma**2 + step**2 / 12.0))


# ---------------------------------------------------------------------------- encoders


def test_encoder_quantization_step_without_noise():
    cfg = EncoderConfig(noise_deg=0.0)
    step = 2.0 * math.pi / 4096
    assert cfg.step_rad == pytest.approx(step)
    suite = SensorSuite(SensorProfile(encoders=cfg), seed=1, physics_dt_us=2_000)
    truth_angles = np.linspace(-0.1, 0.1, 5_001)
    base = make_truth()
    out = []
    for k, a in enumerate(truth_angles):
        q = base.q.copy()
        q[6:8] = (a, -a)
        for s in suite.sample(dataclasses.replace(base, t_us=k * 2_000, q=q)):
            if isinstance(s, EncoderSample):
                out.append(s.angles)
    out = np.array(out)
    assert np.all(np.abs(out[:, 0] - truth_angles) <= step / 2 + 1e-12)
    assert np.all(np.abs(out[:, 1] + truth_angles) <= step / 2 + 1e-12)
    levels = np.unique(out[:, 0])
    assert np.allclose(np.diff(levels), step, rtol=1e-9)
    assert len(levels) == pytest.approx(0.2 / step, abs=2)


def test_encoder_noise_moves_to_neighbour_codes_at_the_gaussian_rate():
    """Truth on a code: the reading leaves it iff |n| > step/2; P = erfc(step / (2√2 σ))."""
    cfg = EncoderConfig()
    step, sigma = cfg.step_rad, math.radians(cfg.noise_deg)
    suite = SensorSuite(SensorProfile(encoders=cfg), seed=5, physics_dt_us=2_000)
    truths = steps(20_000, 2_000, joints=(17 * step, -230 * step))
    enc = np.array([s.angles for s in run(suite, truths) if isinstance(s, EncoderSample)])
    off = np.round((enc - truths[0].q[6:8]) / step)
    assert set(np.unique(off)) <= {-2.0, -1.0, 0.0, 1.0, 2.0}
    expected = math.erfc(step / (2.0 * math.sqrt(2.0) * sigma))
    assert np.mean(off != 0.0) == pytest.approx(expected, rel=0.10)
    assert np.mean(off) == pytest.approx(0.0, abs=0.01)


# ------------------------------------------------------------------------ geometry / maps


def zero_noise_suite(**sensors) -> SensorSuite:
    prof = SensorProfile(
        imu=ImuConfig(
            gyro_noise=0.0, gyro_bias_init=0.0, gyro_bias_rw=0.0,
            accel_noise=0.0, accel_bias_init=0.0, accel_bias_rw=0.0,
        ),
        encoders=EncoderConfig(noise_deg=0.0),
        **sensors,
    )  # fmt: skip
    return SensorSuite(prof, seed=0)


def only(samples, kind):
    (s,) = [s for s in samples if isinstance(s, kind)]
    return s


def test_zero_noise_imu_is_truth():
    suite = zero_noise_suite()
    s = only(suite.sample(make_truth(omega=(0.1, 0.2, -0.3), specific_force=(1.0, 2.0, 3.0))),
             ImuSample)  # fmt: skip
    assert s.gyro.tolist() == [0.1, 0.2, -0.3]
    assert s.accel.tolist() == [1.0, 2.0, 3.0]


def test_mag_field_rotates_with_attitude():
    field = (0.21, 0.0, -0.42)  # NWU: north and down
    suite = zero_noise_suite(mag=MagConfig(noise_gauss=0.0, field_nwu_gauss=field))
    level = only(suite.sample(make_truth(0)), MagSample).field_body
    assert np.allclose(level, field, atol=1e-15)
    # yaw +90° (NWU: turned left, nose west): north is now on the right, i.e. −y_B
    west = only(suite.sample(make_truth(10_000, euler=(0.0, 0.0, math.pi / 2))), MagSample)
    assert np.allclose(west.field_body, (0.0, -0.21, -0.42), atol=1e-15)
    # roll 180° (upside down): "down" is now +z_B, north still +x_B
    inverted = only(suite.sample(make_truth(20_000, euler=(math.pi, 0.0, 0.0))), MagSample)
    assert np.allclose(inverted.field_body, (0.21, 0.0, 0.42), atol=1e-15)


def test_mocap_quaternion_convention():
    suite = zero_noise_suite(mocap=MocapConfig(position_noise=0.0, attitude_noise_deg=0.0))
    s = only(suite.sample(make_truth(0, position=(1.0, 2.0, 3.0), euler=(0, 0, math.pi / 2))),
             MocapSample)  # fmt: skip
    assert s.position.tolist() == [1.0, 2.0, 3.0]
    assert np.allclose(s.quaternion, (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))


@DERANDOMIZED
@given(
    phi=st.floats(-math.pi, math.pi),
    theta=st.floats(-1.5, 1.5),
    psi=st.floats(-math.pi, math.pi),
)
def test_mocap_quaternion_reproduces_any_rotation(phi, theta, psi):
    suite = zero_noise_suite(mocap=MocapConfig(position_noise=0.0, attitude_noise_deg=0.0))
    truth = make_truth(0, euler=(phi, theta, psi))
    q = only(suite.sample(truth), MocapSample).quaternion
    assert q[0] >= 0.0
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(quat_to_rot(q), truth.R, atol=1e-12)


def test_samples_are_immutable():
    s = only(SensorSuite(profile("lab"), seed=0).sample(make_truth()), ImuSample)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.gyro = np.zeros(3)  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        s.gyro[0] = 1.0


HOME = (47.397742, 8.545594, 488.0)


@DERANDOMIZED
@given(
    x=st.floats(-10_000, 10_000),
    y=st.floats(-10_000, 10_000),
    z=st.floats(-100, 1_000),
)
def test_gps_local_geodetic_round_trip(x, y, z):
    lat, lon, alt = local_to_geodetic((x, y, z), *HOME)
    back = geodetic_to_local(lat, lon, alt, *HOME)
    assert np.allclose(back, (x, y, z), atol=1e-6, rtol=0)  # well within a millimetre


def test_gps_directions_and_scale():
    lat0, lon0, alt0 = HOME
    assert local_to_geodetic((0.0, 0.0, 0.0), *HOME) == (lat0, lon0, alt0)
    # 1 km north: Δlat = 1000 / R in radians
    lat, lon, _ = local_to_geodetic((1_000.0, 0.0, 0.0), *HOME)
    assert lat - lat0 == pytest.approx(math.degrees(1_000.0 / 6_371_000.0), rel=1e-6)
    assert lon == pytest.approx(lon0, abs=1e-12)
    # 1 km *west* (+y in NWU): the longitude decreases by 1000 / (R cos lat0)
    lat, lon, alt = local_to_geodetic((0.0, 1_000.0, 5.0), *HOME)
    dlon = math.degrees(1_000.0 / (6_371_000.0 * math.cos(math.radians(lat0))))
    assert lon0 - lon == pytest.approx(dlon, rel=1e-6)
    assert alt == alt0 + 5.0


def test_isa_reference_values():
    assert altitude_to_pressure(0.0) == 101_325.0
    # US Standard Atmosphere 1976 table: 500 m → 95 461 Pa, 1000 m → 89 875 Pa, 8.5 °C
    assert altitude_to_pressure(500.0) == pytest.approx(95_461.0, abs=5.0)
    assert altitude_to_pressure(1_000.0) == pytest.approx(89_875.0, abs=5.0)
    assert isa_temperature_c(1_000.0) == pytest.approx(8.5)
    with pytest.raises(ValueError, match="altitude_m"):
        altitude_to_pressure(50_000.0)
    with pytest.raises(ValueError, match="pressure_pa"):
        pressure_to_altitude(0.0)


@DERANDOMIZED
@given(h=st.floats(-500.0, 11_000.0))
def test_isa_round_trip(h):
    assert pressure_to_altitude(altitude_to_pressure(h)) == pytest.approx(h, abs=1e-6)


def test_baro_reports_home_plus_height():
    suite = zero_noise_suite(baro=BaroConfig(altitude_noise=0.0))
    s = only(suite.sample(make_truth(0, position=(0.0, 0.0, 12.0))), BaroSample)
    assert s.altitude_m == 500.0
    assert s.pressure_pa == altitude_to_pressure(500.0)


# ---------------------------------------------------------------------------------- rates


def count(samples) -> dict[type, int]:
    out: dict[type, int] = {}
    for s in samples:
        out[type(s)] = out.get(type(s), 0) + 1
    return out


def test_lab_rates_over_one_second():
    suite = SensorSuite(profile("lab"), seed=0, physics_dt_us=1_000)
    truths = steps(1_000, 1_000)
    samples = run(suite, truths)
    assert count(samples) == {ImuSample: 500, MocapSample: 100, EncoderSample: 500}
    assert [type(s) for s in suite.sample(make_truth(1_000_000))] == [
        ImuSample, MocapSample, EncoderSample,
    ]  # fmt: skip
    assert dict(suite.periods_us) == {"imu": 2_000, "mocap": 10_000, "encoders": 2_000}


def test_outdoor_rates_over_one_second():
    suite = SensorSuite(profile("outdoor"), seed=0, physics_dt_us=1_000)
    samples = run(suite, steps(1_000, 1_000))
    assert count(samples) == {
        ImuSample: 500, GpsSample: 10, BaroSample: 50, MagSample: 100, EncoderSample: 500,
    }  # fmt: skip
    assert [type(s) for s in suite.sample(make_truth(1_000_000))] == [
        ImuSample, GpsSample, BaroSample, MagSample, EncoderSample,
    ]  # fmt: skip


def test_samples_carry_the_truth_time_and_nothing_when_not_due():
    suite = SensorSuite(profile("outdoor"), seed=0)
    for truth in steps(200, 1_000, t0=1_000):
        samples = suite.sample(truth)
        assert all(s.t_us == truth.t_us for s in samples)
        if truth.t_us % 2_000:
            assert samples == []


# --------------------------------------------------------------------------- determinism


def keys(suite: SensorSuite, truths, kinds=None) -> list[tuple]:
    return [sample_key(s) for s in run(suite, truths) if kinds is None or isinstance(s, kinds)]


def test_same_seed_same_samples_different_seed_different():
    truths = steps(300, 1_000, omega=(0.1, 0.0, 0.0), joints=(0.3, 0.5))
    for name in PROFILES:
        a = run(SensorSuite(profile(name), seed=42), truths)
        b = run(SensorSuite(profile(name), seed=42), truths)
        c = run(SensorSuite(profile(name), seed=43), truths)
        assert [sample_key(s) for s in a] == [sample_key(s) for s in b]
        assert [type(s) for s in a] == [type(s) for s in c]
        # every noisy reading differs; an encoder reading often stays on the same code
        for x, y in zip(a, c, strict=True):
            if not isinstance(x, EncoderSample):
                assert sample_key(x) != sample_key(y)
        enc_a = [sample_key(s) for s in a if isinstance(s, EncoderSample)]
        enc_c = [sample_key(s) for s in c if isinstance(s, EncoderSample)]
        assert enc_a != enc_c


def test_reset_reproduces():
    truths = steps(300, 1_000)
    suite = SensorSuite(profile("outdoor"), seed=9)
    first = keys(suite, truths)
    suite.reset()
    assert keys(suite, truths) == first
    suite.reset(10)
    other = keys(suite, truths)
    assert other != first
    suite.reset(9)
    assert suite.seed == 9
    assert keys(suite, truths) == first
    assert keys(SensorSuite(profile("outdoor"), seed=10), truths) == other


def test_streams_are_independent_of_the_other_sensors_and_of_the_physics_step():
    """IMU and encoders of `lab` and `outdoor` agree bit for bit (their streams are theirs),
    and stepping at 1 ms or 2 ms gives the same samples."""
    kinds = (ImuSample, EncoderSample)
    lab = keys(SensorSuite(profile("lab"), seed=7, physics_dt_us=1_000), steps(1_000, 1_000), kinds)
    outdoor = keys(SensorSuite(profile("outdoor"), seed=7, physics_dt_us=2_000),
                   steps(500, 2_000), kinds)  # fmt: skip
    assert lab == outdoor
    assert len(lab) == 1_000


# ------------------------------------------------------------------------- configuration


def test_profiles_follow_the_spec():
    lab, outdoor = profile("lab"), profile("outdoor")
    assert (lab.mocap.rate_hz, lab.mocap.position_noise, lab.mocap.attitude_noise_deg) == (
        100.0, 0.001, 0.1,
    )  # fmt: skip
    assert (lab.imu.rate_hz, lab.imu.gyro_noise, lab.imu.accel_noise) == (500.0, 0.005, 0.05)
    assert lab.imu.gyro_bias_rw > 0.0
    assert (lab.encoders.rate_hz, lab.encoders.bits, lab.encoders.noise_deg) == (500.0, 12, 0.02)
    assert lab.gps is None and lab.baro is None and lab.mag is None
    assert outdoor.mocap is None
    assert (outdoor.gps.rate_hz, outdoor.gps.horizontal_noise, outdoor.gps.vertical_noise) == (
        10.0, 0.3, 0.5,
    )  # fmt: skip
    assert (outdoor.baro.rate_hz, outdoor.baro.altitude_noise) == (50.0, 0.1)
    assert outdoor.mag.rate_hz == 100.0
    assert outdoor.imu == lab.imu and outdoor.encoders == lab.encoders


def test_profiles_round_trip_through_mappings():
    for name in PROFILES:
        assert from_mapping(SensorProfile, to_mapping(profile(name))) == profile(name)
    over = from_mapping(SensorProfile, {"imu": {"rate_hz": 250}}, partial=True)
    assert over.imu.rate_hz == 250.0 and over.mocap is None
    with pytest.raises(ValueError, match=r"^imu\.gyro_noise: "):
        from_mapping(SensorProfile, {"imu": {"gyro_noise": -1.0}}, partial=True)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: ImuConfig(gyro_noise=-0.1), "gyro_noise"),
        (lambda: ImuConfig(accel_bias_rw=math.nan), "accel_bias_rw"),
        (lambda: ImuConfig(rate_hz=0.0), "rate_hz"),
        (lambda: ImuConfig(rate_hz=300.0), "rate_hz"),  # 3333.3 µs: not a whole µs
        (lambda: MocapConfig(attitude_noise_deg=-1.0), "attitude_noise_deg"),
        (lambda: MocapConfig(position_noise=math.inf), "position_noise"),
        (lambda: GpsConfig(home_lat_deg=91.0), "home_lat_deg"),
        (lambda: GpsConfig(home_lon_deg=200.0), "home_lon_deg"),
        (lambda: GpsConfig(home_alt_m=20_000.0), "home_alt_m"),
        (lambda: GpsConfig(vertical_noise=-1.0), "vertical_noise"),
        (lambda: BaroConfig(altitude_noise=-0.1), "altitude_noise"),
        (lambda: MagConfig(field_nwu_gauss=(0.0, 0.0, 0.0)), "field_nwu_gauss"),
        (lambda: MagConfig(noise_gauss=-1.0), "noise_gauss"),
        (lambda: EncoderConfig(bits=0), "bits"),
        (lambda: EncoderConfig(bits=True), "bits"),
        (lambda: EncoderConfig(bits=12.0), "bits"),
        (lambda: EncoderConfig(noise_deg=-0.02), "noise_deg"),
        (lambda: SensorProfile(imu=None), "imu"),
        (lambda: SensorProfile(mocap="vicon"), "mocap"),
        (
            lambda: SensorProfile(gps=GpsConfig(home_alt_m=400.0), baro=BaroConfig()),
            "baro.home_alt_m",
        ),
        (lambda: profile("indoor"), "profile"),
        (lambda: SensorSuite(profile("lab"), seed=-1), "seed"),
        (lambda: SensorSuite(profile("lab"), seed=1.5), "seed"),
        (lambda: SensorSuite(profile("lab"), seed=True), "seed"),
        (lambda: SensorSuite(profile("lab"), seed=None), "seed"),
        (lambda: SensorSuite(profile("lab"), seed=0, physics_dt_us=0), "physics_dt_us"),
        (lambda: SensorSuite(profile("lab"), seed=0, physics_dt_us=1e3), "physics_dt_us"),
        (lambda: SensorSuite(profile("lab"), seed=0, physics_dt_us=3_000), "imu.rate_hz"),
        (lambda: SensorSuite(profile("outdoor"), seed=0, physics_dt_us=4_000), "imu.rate_hz"),
        (lambda: SensorSuite("lab", seed=0), "profile"),
    ],
)
def test_bad_configuration_names_the_field(make, field):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        make()


def test_unknown_profile_is_named():
    with pytest.raises(ValueError, match=r"'indoor'.*known: lab, outdoor"):
        profile("indoor")


def test_period_must_divide_physics_step_message():
    prof = SensorProfile(mocap=MocapConfig(rate_hz=400.0))  # 2500 µs
    with pytest.raises(ValueError, match=r"^mocap\.rate_hz: period 2500 µs .* physics_dt_us=2000"):
        SensorSuite(prof, seed=0, physics_dt_us=2_000)
    assert SensorSuite(prof, seed=0, physics_dt_us=500).periods_us["mocap"] == 2_500


def with_array(truth: TruthSample, name: str, index, value) -> TruthSample:
    a = getattr(truth, name).copy()
    a[index] = value
    return dataclasses.replace(truth, **{name: a})


@pytest.mark.parametrize(
    ("name", "index", "value"),
    [
        ("q", 3, math.nan),
        ("q", 7, math.inf),
        ("qd", 0, math.nan),
        ("R", (1, 2), math.nan),
        ("omega_body", 2, -math.inf),
        ("specific_force_body", 0, math.nan),
        ("rotor_speeds", 1, math.nan),
    ],
)
def test_non_finite_truth_is_refused(name, index, value):
    suite = SensorSuite(profile("outdoor"), seed=0)
    bad = with_array(make_truth(0), name, index, value)
    with pytest.raises(ValueError, match=rf"^truth\.{name}: must be finite"):
        suite.sample(bad)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("R", np.eye(3).ravel()),
        ("q", np.zeros(6)),
        ("omega_body", [0.0, 0.0, 0.0]),
        ("specific_force_body", np.array(["a", "b", "c"])),
    ],
)
def test_malformed_truth_is_refused(name, value):
    suite = SensorSuite(profile("lab"), seed=0)
    with pytest.raises(ValueError, match=rf"^truth\.{name}: "):
        suite.sample(dataclasses.replace(make_truth(0), **{name: value}))


def test_bad_times_are_refused():
    suite = SensorSuite(profile("lab"), seed=0, physics_dt_us=1_000)
    suite.sample(make_truth(2_000))
    with pytest.raises(ValueError, match=r"^truth\.t_us: must increase"):
        suite.sample(make_truth(2_000))
    with pytest.raises(ValueError, match=r"^truth\.t_us: must increase"):
        suite.sample(make_truth(1_000))
    with pytest.raises(ValueError, match=r"^truth\.t_us: 3500 is not a multiple"):
        suite.sample(make_truth(3_500))
    with pytest.raises(ValueError, match=r"^truth\.t_us: must be non-negative"):
        SensorSuite(profile("lab"), seed=0).sample(make_truth(-2_000))
    with pytest.raises(ValueError, match=r"^truth: must be a TruthSample"):
        suite.sample(None)
    with pytest.raises(ValueError, match=r"^truth\.t_us: must be an integer"):
        suite.sample(make_truth(4_000.0))
    assert suite.sample(make_truth(np.int64(4_000)))  # numpy integers are fine
    suite.reset()
    assert suite.sample(make_truth(0))  # the clock starts over


def test_sensor_names_are_append_only():
    """The seed stream index of each sensor is its position here: never reorder."""
    assert SENSOR_NAMES[:6] == ("imu", "mocap", "gps", "baro", "mag", "encoders")


def test_the_imu_clips_at_its_full_scale():
    """A reading beyond ±accel_range / ±gyro_range is clipped there, per axis, as the ADC
    does (a touchdown's impact; PX4's HIL_SENSOR ranges are the defaults); within range the
    reading is untouched."""
    cfg = profile("lab").imu
    suite = SensorSuite(profile("lab"), seed=3, physics_dt_us=2_000)
    spin = (0.0, -2.0 * cfg.gyro_range, 1.0)  # y beyond the gyro's full scale
    for truth in steps(3, 2_000, specific_force=(0.0, 3.0 * cfg.accel_range, G), omega=spin):
        for s in suite.sample(truth):
            if isinstance(s, ImuSample):
                assert s.accel[1] == cfg.accel_range and s.gyro[1] == -cfg.gyro_range
                assert abs(s.accel[2] - G) < 1.0 and abs(s.gyro[2] - 1.0) < 0.1
    assert cfg.accel_range == pytest.approx(16 * 9.80665) and cfg.gyro_range == pytest.approx(
        math.radians(2000.0)
    )
