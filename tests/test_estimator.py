"""Estimator (ams_fc/estimation) on recorded sensor logs: consistency, convergence, gating,
health, bad input, arm filter, replay. HIL-ready: nothing here imports the plant.

The logs (tests/data/sensor_log_seed*.npz, written by tools/record_sensor_log.py; format in
docs/estimator.md) hold one 6 s flight per seed with the samples of both sensor profiles
and the truth at every IMU sample time (= every tick). Everything is seeded, so each
statistical check runs on fixed numbers; the bounds are the textbook χ² intervals
(Bar-Shalom, Li, Kirubarajan 2001, §5.4), not tuned to the data.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from ams_common.rotations import (
    euler_from_rotation,
    quat_exp,
    quat_from_euler,
    quat_multiply,
    quat_to_rotation,
    rotation,
    rotation_log,
)
from ams_common.typed_config import from_mapping
from ams_fc.estimation import (
    LAB_SENSORS,
    OUTDOOR_SENSORS,
    ArmConfig,
    Estimator,
    EstimatorConfig,
    GateConfig,
    InitialGuess,
    MagConfig,
    Measurement,
    PoseNoiseConfig,
    measurements_from_log,
    noise_density,
    replay,
    ticks,
)
from ams_fc.estimation.gating import Gate
from ams_fc.estimation.vehicle_ekf import ATT, DIM_X, POS, VEL, VehicleEkf
from ams_fc.topics import (
    BaroMeasurement,
    EncoderMeasurement,
    GpsMeasurement,
    ImuMeasurement,
    MagMeasurement,
    PoseMeasurement,
    VehicleState,
)

DATA = Path(__file__).parent / "data"
LOG_PATHS = sorted(DATA.glob("sensor_log_seed*.npz"))
PROFILES = {"lab": LAB_SENSORS, "outdoor": OUTDOOR_SENSORS}
EVERY = 10  # consistency is evaluated every 10th tick (50 Hz)
DERANDOMIZED = settings(derandomize=True, max_examples=100, deadline=None)

#: Initial σ of the consistency runs; the initial errors are drawn from them, so the NEES is
#: χ²-distributed from the first tick on.
CONSISTENCY_SIGMAS = {
    "position_sigma": 0.1,
    "velocity_sigma": 0.1,
    "attitude_sigma": (0.02, 0.02, 0.05),
}


# ------------------------------------------------------------------------------- helpers


@functools.cache
def load_log(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


@dataclasses.dataclass(frozen=True)
class Truth:
    """The truth of a log as float64, one row per tick."""

    t_us: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    euler_rates: np.ndarray
    joint_angles: np.ndarray
    joint_rates: np.ndarray

    @classmethod
    def of(cls, log: dict[str, np.ndarray]) -> Truth:
        q, qd = log["truth_q"].astype(float), log["truth_qd"].astype(float)
        return cls(
            t_us=log["truth_t_us"],
            position=q[:, 0:3],
            velocity=qd[:, 0:3],
            euler=q[:, 3:6],
            euler_rates=qd[:, 3:6],
            joint_angles=q[:, 6:8],
            joint_rates=qd[:, 6:8],
        )

    def row(self, t_us: int) -> int:
        i = int(np.searchsorted(self.t_us, t_us))
        assert self.t_us[i] == t_us
        return i


def guess_near_truth(
    truth: Truth,
    rng: np.random.Generator | None = None,
    *,
    position_offset: Iterable[float] = (0.0, 0.0, 0.0),
    velocity_offset: Iterable[float] = (0.0, 0.0, 0.0),
    yaw_offset: float = 0.0,
    **sigmas,
) -> InitialGuess:
    """The truth at t = 0, minus errors drawn from ``sigmas`` (if ``rng``) and offsets.

    The attitude error δθ is the filter's: truth = guess · Exp(δθ).
    """
    base = InitialGuess(**sigmas)
    dp, dv, dth = np.zeros(3), np.zeros(3), np.zeros(3)
    if rng is not None:
        dp = rng.normal(0.0, base.position_sigma, 3)
        dv = rng.normal(0.0, base.velocity_sigma, 3)
        dth = rng.normal(0.0, base.attitude_sigma)
    q = quat_multiply(quat_from_euler(*truth.euler[0]), quat_exp(*(-dth)))
    euler = euler_from_rotation(quat_to_rotation(q)) + np.array([0.0, 0.0, yaw_offset])
    return dataclasses.replace(
        base,
        position=tuple(truth.position[0] - dp + np.asarray(position_offset)),
        velocity=tuple(truth.velocity[0] - dv + np.asarray(velocity_offset)),
        euler=tuple(euler),
        joint_angles=tuple(truth.joint_angles[0]),
    )


def live(
    est: Estimator,
    measurements: list[Measurement],
    on_tick: Callable[[int, VehicleState], None] = lambda t, s: None,
) -> list[VehicleState]:
    """What the firmware task does each tick: every new message, then publish the state."""
    states = []
    for t_us, group in ticks(measurements):
        for m in group:
            if isinstance(m, ImuMeasurement):
                est.predict_imu(m)
            else:
                est.update(m)
        states.append(est.state(t_us))
        on_tick(t_us, states[-1])
    return states


def snapshot(est: Estimator) -> list:
    e = est.ekf
    return [e.p, e.v, np.array(e.q), e.b_g, e.b_a, e.kf.x, e.kf.P, est.arm.kf.x, est.arm.kf.P]


def assert_unchanged(before: list, after: list) -> None:
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)


def attitude_error(state: VehicleState, truth: Truth, i: int) -> np.ndarray:
    """Log(R̂ᵀ R_true), rad."""
    return rotation_log(rotation(*state.euler).T @ rotation(*truth.euler[i]))


def run_until(est: Estimator, measurements: list[Measurement], t_end_us: int) -> list:
    """Feed the ticks up to ``t_end_us`` (inclusive); return the remaining messages."""
    n = next((k for k, m in enumerate(measurements) if m.t_us > t_end_us), len(measurements))
    live(est, measurements[:n])
    return measurements[n:]


# --------------------------------------------------------------------------- the logs


def test_logs_are_there_and_small():
    assert len(LOG_PATHS) >= 20
    assert sum(p.stat().st_size for p in LOG_PATHS) < 15e6
    assert all(p.stat().st_size < 2e6 for p in LOG_PATHS)
    log = load_log(LOG_PATHS[0])
    np.testing.assert_array_equal(log["truth_t_us"], log["imu_t_us"])
    for sensor in ("mocap", "gps", "baro", "mag", "encoders"):
        assert np.isin(log[f"{sensor}_t_us"], log["imu_t_us"]).all()


# ----------------------------------------------------------------------- consistency


# The recorded logs move the arm smoothly (joint accelerations of a few rad/s²); the
# firmware's default joint-acceleration density is set for closed-loop flight, where the
# joints accelerate at 10³ rad/s². Consistency is a property of the filter *with the process
# noise of the data*, so these runs use the density the logs call for.
LOG_MODEL = from_mapping(EstimatorConfig, {"arm": {"accel_density": 10.0}}, partial=True)


@pytest.fixture(scope="module", params=sorted(PROFILES))
def consistency(request) -> dict:
    """Every seeded log replayed in one profile, initial errors drawn from P₀."""
    profile = request.param
    nees, nis, evaluated, gated = [], {}, {}, {}
    arm_angle_err, arm_rate_err, true_rates, euler_rate_err = [], [], [], []
    reinits = 0
    for k, path in enumerate(LOG_PATHS):
        log = load_log(path)
        truth = Truth.of(log)
        guess = guess_near_truth(truth, np.random.default_rng(1000 + k), **CONSISTENCY_SIGMAS)
        est = Estimator(LOG_MODEL, initial=guess)
        run_nees = []

        def on_tick(t_us: int, state: VehicleState, est=est, truth=truth, out=run_nees) -> None:
            i = truth.row(t_us)
            if i % EVERY == 0:
                n = est.nees(truth.position[i], truth.velocity[i], truth.euler[i])
                out.append([n["position"], n["velocity"], n["attitude"]])
                arm_angle_err.append(state.joint_angles - truth.joint_angles[i])
                arm_rate_err.append(state.joint_rates - truth.joint_rates[i])
                true_rates.append(truth.joint_rates[i])
                euler_rate_err.append(state.euler_rates - truth.euler_rates[i])

        live(est, measurements_from_log(log, PROFILES[profile]), on_tick)
        nees.append(run_nees)
        for name, s in est.stats.items():
            if s.nis_count:
                nis.setdefault(name, []).append(s.mean_nis)
                evaluated[name] = evaluated.get(name, 0) + s.nis_count
                gated[name] = gated.get(name, 0) + s.gated
        reinits += est.arm.reinitializations
    return {
        "profile": profile,
        "nees": np.array(nees),  # (runs, evaluated ticks, 3)
        "nis": {k: np.array(v) for k, v in nis.items()},  # per run: mean NIS
        "evaluated": evaluated,
        "gated": gated,
        "arm_angle_err": np.array(arm_angle_err),
        "arm_rate_err": np.array(arm_rate_err),
        "true_rates": np.array(true_rates),
        "euler_rate_err": np.array(euler_rate_err),
        "reinits": reinits,
    }


def chi2_interval(runs: int, dof: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided interval of the average of ``runs`` independent χ²(dof) variables."""
    a = 0.5 * (1.0 - confidence)
    lo, hi = chi2.ppf([a, 1.0 - a], runs * dof)
    return lo / runs, hi / runs


@pytest.mark.sitl  # replays 40 recorded flights (tests/conftest.py)
def test_nees_consistent(consistency):
    """ANEES over the runs, per tick, inside the 95 % χ²(N·3)/N interval; its time average too.

    The per-tick ANEES should be inside ≈ 95 % of the time; ≥ 90 % is required (the ticks
    are correlated, so the observed fraction scatters more than a binomial).
    """
    nees = consistency["nees"]
    runs = nees.shape[0]
    assert runs >= 20
    lo, hi = chi2_interval(runs, 3)
    anees = nees.mean(axis=0)  # (ticks, 3)
    for j, name in enumerate(("position", "velocity", "attitude")):
        inside = np.mean((anees[:, j] >= lo) & (anees[:, j] <= hi))
        mean = anees[:, j].mean()
        assert lo <= mean <= hi, f"{consistency['profile']} {name}: ANEES {mean:.2f}"
        assert inside >= 0.90, f"{consistency['profile']} {name}: {inside:.0%} inside"


@pytest.mark.sitl  # replays 40 recorded flights (tests/conftest.py)
def test_nis_consistent(consistency):
    """Each sensor's NIS (mean per run, averaged over runs) inside the χ²(N·m)/N interval,
    and the gate rejects about 1 − p of the measurements, not more."""
    dof = {"pose": 6, "gps": 6, "baro": 1, "mag": 1, "encoders": 2}
    expected = {"lab": {"pose", "encoders"}, "outdoor": {"gps", "baro", "mag", "encoders"}}
    nis = consistency["nis"]
    assert set(nis) == expected[consistency["profile"]]
    for sensor, per_run in nis.items():
        lo, hi = chi2_interval(len(per_run), dof[sensor])
        assert lo <= per_run.mean() <= hi, f"{sensor}: ANIS {per_run.mean():.2f}"
        fraction = consistency["gated"][sensor] / consistency["evaluated"][sensor]
        assert fraction < 5.0 * (1.0 - GateConfig().probability), f"{sensor}: {fraction:.2%}"


@pytest.mark.sitl  # replays 40 recorded flights (tests/conftest.py)
def test_arm_estimator_beats_the_encoder(consistency):
    """Joint angles: RMS error below the encoder's own σ (noise + quantization). Rates: RMS
    error under 0.15 rad/s and a third of the motion's RMS rate — a finite difference of two
    readings would have √2 σ / Δt ≈ 0.4 rad/s — and correlated > 0.95 with the truth. No
    restart of the filter on these smooth runs."""
    encoder_sigma = math.sqrt(ArmConfig().encoder_variance)
    angle_err, rate_err = consistency["arm_angle_err"], consistency["arm_rate_err"]
    true_rates = consistency["true_rates"]
    rms_angle = np.sqrt(np.mean(angle_err**2, axis=0))
    rms_rate = np.sqrt(np.mean(rate_err**2, axis=0))
    rms_motion = np.sqrt(np.mean(true_rates**2, axis=0))
    assert (rms_angle < encoder_sigma).all(), (rms_angle, encoder_sigma)
    assert (rms_rate < 0.15).all() and (rms_rate < rms_motion / 3.0).all(), rms_rate
    for j in range(2):
        assert np.corrcoef(true_rates[:, j] + rate_err[:, j], true_rates[:, j])[0, 1] > 0.95
    assert consistency["reinits"] == 0


@pytest.mark.sitl  # replays 40 recorded flights (tests/conftest.py)
def test_euler_rates_follow_the_truth(consistency):
    """Φ̇ = W⁻¹ (ω̃ − b̂_g): error ≈ the gyro's 0.005 rad/s white noise, no bias."""
    err = consistency["euler_rate_err"]
    assert (np.sqrt(np.mean(err**2, axis=0)) < 0.008).all()
    assert (np.abs(err.mean(axis=0)) < 0.001).all()


# ----------------------------------------------------------------------- convergence


@pytest.mark.parametrize(
    ("profile", "position_tol", "yaw_tol_deg"), [("lab", 0.005, 0.3), ("outdoor", 0.3, 3.0)]
)
def test_converges_from_a_wrong_initial_state(profile, position_tol, yaw_tol_deg):
    """1.5 m position, 0.3 m/s velocity and 20° yaw off, default P₀: converged within 3 s."""
    log = load_log(LOG_PATHS[0])
    truth = Truth.of(log)
    guess = guess_near_truth(
        truth, position_offset=(1.0, -1.0, 0.5), velocity_offset=(0.3, 0.0, 0.0),
        yaw_offset=math.radians(20.0),
    )  # fmt: skip
    est = Estimator(initial=guess)
    assert "not_converged" in est.state(0).flags
    states = live(est, measurements_from_log(log, PROFILES[profile]))
    late = [(truth.row(s.t_us), s) for s in states if s.t_us >= 3_000_000]
    assert late
    for i, s in late:
        assert np.abs(s.position - truth.position[i]).max() < position_tol
        assert math.degrees(abs(attitude_error(s, truth, i)[2])) < yaw_tol_deg
        assert s.healthy, s.flags
    assert est.stats["gps" if profile == "outdoor" else "pose"].gated == 0


# ------------------------------------------------------------------------ outliers


_YAW_10DEG = quat_exp(0.0, 0.0, math.radians(10.0))
OUTLIERS = {
    "pose 1 m": ("lab", PoseMeasurement,
                 lambda m: PoseMeasurement(m.t_us, m.position + [1.0, 0.0, 0.0], m.quaternion)),
    "pose 10°": ("lab", PoseMeasurement,
                 lambda m: PoseMeasurement(m.t_us, m.position, np.array(
                     quat_multiply(tuple(m.quaternion), _YAW_10DEG)))),
    "gps 5 m": ("outdoor", GpsMeasurement,
                lambda m: GpsMeasurement(m.t_us, m.position + [5.0, 0.0, 0.0], m.velocity)),
    "baro 2 m": ("outdoor", BaroMeasurement,
                 lambda m: BaroMeasurement(m.t_us, m.altitude + 2.0)),
}  # fmt: skip
SENSOR_OF = {PoseMeasurement: "pose", GpsMeasurement: "gps", BaroMeasurement: "baro"}


@pytest.mark.parametrize("case", sorted(OUTLIERS))
def test_outlier_is_gated_counted_and_ignored(case):
    """A 1 m / 10° pose, a 5 m GPS or a 2 m baro glitch at t = 3 s: rejected by the gate,
    counted, the estimate bit-for-bit unchanged, and the flight goes on healthy."""
    profile, kind, corrupt = OUTLIERS[case]
    log = load_log(LOG_PATHS[1])
    truth = Truth.of(log)
    est = Estimator(initial=guess_near_truth(truth, **CONSISTENCY_SIGMAS))
    measurements = measurements_from_log(log, PROFILES[profile])
    rest = run_until(est, measurements, 3_000_000)
    latest = [m for m in measurements if type(m) is kind and m.t_us <= 3_000_000][-1]
    bad = corrupt(latest)
    name = SENSOR_OF[kind]
    before, gated = snapshot(est), est.stats[name].gated
    assert est.update(bad) is False
    assert est.stats[name].gated == gated + 1
    dof = 1 if kind is BaroMeasurement else 6
    assert est.nis(name) > Gate(GateConfig().probability).threshold(dof)
    assert_unchanged(before, snapshot(est))
    final = live(est, rest)[-1]
    i = truth.row(final.t_us)
    assert final.healthy, final.flags
    tolerance = 0.005 if profile == "lab" else 0.5
    assert np.abs(final.position - truth.position[i]).max() < tolerance


def test_a_pose_rejected_for_long_resets_the_filter_to_the_pose():
    """A filter that has lost track (here: started 0.5 m off with a 1 mm prior, so every
    pose is gated) rejects ``reset_after_rejections`` poses in a row, then resets position
    and attitude to the pose, as PX4's EKF2 does — and from then on fuses and tracks."""
    log = load_log(LOG_PATHS[1])
    truth = Truth.of(log)
    wrong = guess_near_truth(truth, **CONSISTENCY_SIGMAS)
    wrong = dataclasses.replace(
        wrong, position=tuple(np.add(wrong.position, (0.5, 0.0, 0.0))), position_sigma=0.001
    )
    est = Estimator(initial=wrong)
    measurements = measurements_from_log(log, LAB_SENSORS)
    rest = run_until(est, measurements, 1_000_000)
    assert est.ekf.resets == 1
    assert est.stats["pose"].gated == EstimatorConfig().ekf.pose.reset_after_rejections
    final = live(est, rest)[-1]
    i = truth.row(final.t_us)
    assert final.healthy, final.flags
    assert np.abs(final.position - truth.position[i]).max() < 0.005


# -------------------------------------------------------------------------- health


def _lab_run(seed_index: int = 2) -> tuple[Estimator, list[Measurement], Truth]:
    log = load_log(LOG_PATHS[seed_index])
    truth = Truth.of(log)
    est = Estimator(initial=guess_near_truth(truth, **CONSISTENCY_SIGMAS))
    return est, measurements_from_log(log, LAB_SENSORS), truth


def test_stale_aiding_is_flagged_and_recovers():
    """No mocap for 2 s: unhealthy with "no_aiding" once 0.5 s have passed; healthy again
    right after the first pose comes back, the dead-reckoned drift fused away."""
    est, measurements, truth = _lab_run()
    gap = (2_000_000, 4_000_000)
    kept = [m for m in measurements
            if not (isinstance(m, PoseMeasurement) and gap[0] <= m.t_us < gap[1])]  # fmt: skip
    states = {s.t_us: s for s in live(est, kept)}
    assert states[2_400_000].healthy
    for t in (2_600_000, 3_000_000, 3_998_000):
        assert not states[t].healthy
        assert states[t].flags == {"no_aiding"}, states[t].flags
    recovered = states[4_000_000]
    assert recovered.healthy, recovered.flags
    i = truth.row(4_000_000)
    assert np.abs(recovered.position - truth.position[i]).max() < 0.002
    assert est.stats["pose"].gated == 0


def test_no_imu_and_no_encoders_are_flagged():
    est, measurements, _ = _lab_run()
    state = est.state(0)
    assert {"no_imu", "no_aiding", "no_encoders"} <= state.flags
    run_until(est, measurements, 1_000_000)
    assert est.state(1_000_000).healthy
    assert est.state(1_020_000).healthy  # 20 ms without anything: still within timeouts
    late = est.state(1_100_000)
    assert late.flags == {"no_imu", "no_encoders"}, late.flags
    assert not late.healthy


def test_consecutive_rejections_are_flagged_and_clear():
    """The mocap frame jumps by 1 m: every pose is gated; after 10 in a row the estimate
    says "rejecting:pose"; one good pose clears it."""
    est, measurements, _ = _lab_run()
    rest = run_until(est, measurements, 2_000_000)
    limit = EstimatorConfig().health.max_consecutive_rejections
    good = [m for m in rest if isinstance(m, PoseMeasurement)][:limit]
    for k, m in enumerate(good):
        assert not est.update(PoseMeasurement(m.t_us, m.position + [1.0, 0.0, 0.0], m.quaternion))
        flags = est.state(2_000_000).flags
        assert ("rejecting:pose" in flags) == (k + 1 >= limit), (k, flags)
    assert est.stats["pose"].consecutive_rejections == limit
    assert est.update(dataclasses.replace(good[0], t_us=2_000_000))
    assert est.state(2_000_000).healthy


# ------------------------------------------------------------------------ bad input


def _nan(shape: int) -> np.ndarray:
    v = np.zeros(shape)
    v[0] = np.nan
    return v


BAD_MESSAGES = {
    "imu gyro NaN": lambda t: ImuMeasurement(t, _nan(3), np.array([0.0, 0.0, 9.81])),
    "imu accel inf": lambda t: ImuMeasurement(t, np.zeros(3), np.array([0.0, np.inf, 9.81])),
    "imu time backwards": lambda t: ImuMeasurement(t - 4000, np.zeros(3), np.zeros(3)),
    "imu wrong shape": lambda t: ImuMeasurement(t, np.zeros(2), np.zeros(3)),
    "pose position NaN": lambda t: PoseMeasurement(t, _nan(3), np.array([1.0, 0, 0, 0])),
    "pose quaternion NaN": lambda t: PoseMeasurement(t, np.zeros(3), _nan(4)),
    "pose quaternion not unit": lambda t: PoseMeasurement(t, np.zeros(3), np.array([2.0, 0, 0, 0])),
    "gps NaN": lambda t: GpsMeasurement(t, np.zeros(3), _nan(3)),
    "gps as list of strings": lambda t: GpsMeasurement(t, ["a", "b", "c"], np.zeros(3)),
    "baro NaN": lambda t: BaroMeasurement(t, math.nan),
    "baro None": lambda t: BaroMeasurement(t, None),
    "mag NaN": lambda t: MagMeasurement(t, _nan(3)),
    "mag zero": lambda t: MagMeasurement(t, np.zeros(3)),
    "encoders NaN": lambda t: EncoderMeasurement(t, _nan(2)),
    "encoders time float": lambda t: EncoderMeasurement(float(t), np.zeros(2)),
}  # fmt: skip
SENSOR_OF_MESSAGE = {
    ImuMeasurement: "imu", PoseMeasurement: "pose", GpsMeasurement: "gps",
    BaroMeasurement: "baro", MagMeasurement: "mag", EncoderMeasurement: "encoders",
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_MESSAGES))
def test_bad_input_is_rejected_counted_and_harmless(case):
    """NaN/inf, a wrong shape or type, a non-unit quaternion, time going backwards: the
    message is refused and counted as invalid; nothing else changes; nothing raises."""
    est, measurements, _ = _lab_run()
    run_until(est, measurements, 2_000_000)
    message = BAD_MESSAGES[case](2_000_000)
    sensor = SENSOR_OF_MESSAGE[type(message)]
    before, stats = snapshot(est), est.stats
    assert est.update(message) is False
    after = est.stats
    assert after[sensor].invalid == stats[sensor].invalid + 1
    assert after[sensor].rejected == stats[sensor].rejected + 1
    assert after[sensor].accepted == stats[sensor].accepted
    assert_unchanged(before, snapshot(est))
    assert est.predict_imu(ImuMeasurement(2_002_000, np.zeros(3), np.array([0.0, 0.0, 9.81])))


def test_a_non_measurement_is_a_type_error():
    with pytest.raises(TypeError, match="measurement"):
        Estimator().update("pose")


# ---------------------------------------------------------------------------- replay


def test_replay_is_the_live_task():
    """replay() gives, tick for tick, exactly the states of a live loop, and twice the same."""
    log = load_log(LOG_PATHS[3])
    measurements = [m for m in measurements_from_log(log, LAB_SENSORS) if m.t_us <= 2_000_000]
    initial = guess_near_truth(Truth.of(log), **CONSISTENCY_SIGMAS)
    expected = live(Estimator(initial=initial), measurements)
    for _ in range(2):
        got = replay(measurements, Estimator(initial=initial))
        assert len(got) == len(expected) == 1001
        for a, b in zip(got, expected, strict=True):
            assert a.t_us == b.t_us and a.flags == b.flags and a.healthy == b.healthy
            for name in ("position", "velocity", "euler", "euler_rates", "omega_body",
                         "joint_angles", "joint_rates"):  # fmt: skip
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_log_conversion_follows_the_drivers():
    """GPS: the local NWU position (not lat/lon); baro: altitude above home; time order with
    the IMU first within a tick; messages are read-only."""
    log = load_log(LOG_PATHS[0])
    outdoor = measurements_from_log(log, OUTDOOR_SENSORS)
    gps = [m for m in outdoor if isinstance(m, GpsMeasurement)]
    baro = [m for m in outdoor if isinstance(m, BaroMeasurement)]
    np.testing.assert_array_equal(gps[3].position, log["gps_position_local"][3])
    assert baro[3].altitude == log["baro_altitude_m"][3] - log["baro_home_alt_m"]
    assert abs(baro[0].altitude - 2.0) < 0.5
    times = [m.t_us for m in outdoor]
    assert times == sorted(times)
    for _, group in ticks(outdoor[:100]):
        assert isinstance(group[0], ImuMeasurement)
    with pytest.raises(ValueError, match="read-only"):
        gps[0].position[0] = 1.0
    with pytest.raises(ValueError, match="sensors: unknown sensor"):
        measurements_from_log(log, ["lidar"])


# ---------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: GateConfig(probability=1.0), "probability"),
        (lambda: PoseNoiseConfig(position_sigma=-0.001), "position_sigma"),
        (lambda: InitialGuess(attitude_sigma=(0.1, 0.1)), "attitude_sigma"),
        (lambda: InitialGuess(euler=(0.0, 2.0, 0.0)), "euler"),
        (lambda: MagConfig(field_nwu=(0.0, 0.0, -0.4)), "field_nwu"),
        (lambda: ArmConfig(encoder_bits=0), "encoder_bits"),
        (lambda: ArmConfig(reinit_after_rejections=0), "reinit_after_rejections"),
        (
            lambda: from_mapping(
                EstimatorConfig, {"health": {"aiding_timeout_s": 0.0}}, partial=True
            ),
            "health.aiding_timeout_s",
        ),
    ],
)
def test_config_errors_name_the_field(build, field):
    with pytest.raises(ValueError, match=rf"^{field}: "):
        build()


def test_config_loads_from_a_mapping_and_noise_density():
    cfg = from_mapping(EstimatorConfig, {"gate": {"probability": 0.99}}, partial=True)
    assert cfg.gate.probability == 0.99 and cfg.ekf == EstimatorConfig().ekf
    assert noise_density(0.005, 500.0) == pytest.approx(0.005 / math.sqrt(500.0))
    assert cfg.ekf.imu.gyro_noise_density == pytest.approx(noise_density(0.005, 500.0))
    step = 2.0 * math.pi / 4096
    assert ArmConfig().encoder_variance == pytest.approx(step**2 / 12 + math.radians(0.02) ** 2)


# ------------------------------------------------------------------ models and math

angles = st.floats(-3.0, 3.0)
small = st.floats(-1e-3, 1e-3)


@DERANDOMIZED
@given(angles, st.floats(-1.5, 1.5), angles)
def test_euler_quaternion_rotation_round_trip(phi, theta, psi):
    c, s = math.cos, math.sin
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    R = rotation(phi, theta, psi)
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(rotation(*euler_from_rotation(R)), R, atol=1e-9)


@DERANDOMIZED
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.0, math.pi - 1e-6))
def test_rotation_log_inverts_exp(x, y, z, angle):
    axis = np.array([x, y, z])
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    r = angle * axis / np.linalg.norm(axis)
    np.testing.assert_allclose(rotation_log(quat_to_rotation(quat_exp(*r))), r, atol=1e-7)


def _ekf_at(euler=(0.1, -0.05, 0.7)) -> VehicleEkf:
    ekf = VehicleEkf(EstimatorConfig().ekf, Gate(0.999))
    ekf.reset(InitialGuess(position=(0.3, -0.2, 2.0), velocity=(0.2, 0.1, -0.1), euler=euler))
    return ekf


@DERANDOMIZED
@given(small, small, small)
def test_mag_heading_jacobian_matches_the_model(a, b, c):
    """y(δθ) ≈ H δθ to second order, y computed from the exact field of R̂ Exp(δθ)."""
    ekf = _ekf_at()
    dtheta = np.array([a, b, c])
    R_true = ekf.R @ quat_to_rotation(quat_exp(*dtheta))
    field = R_true.T @ np.array(MagConfig().field_nwu)
    y, H = ekf.mag_innovation(field)
    assert abs(y[0] - H[0, ATT] @ dtheta) <= 5.0 * dtheta @ dtheta + 1e-15  # 2nd order


def test_prediction_jacobian_matches_the_strapdown():
    """F δx ≈ (propagated perturbed nominal) ⊖ (propagated nominal) over one IMU step."""
    rng = np.random.default_rng(7)
    gyro0, accel0 = [0.3, -0.2, 0.5], [0.4, -0.3, 9.9]
    gyro1, accel1 = [0.32, -0.18, 0.47], [0.5, -0.2, 9.7]
    for _ in range(5):
        dx = rng.normal(0.0, 1e-4, DIM_X)
        nominal, perturbed = _ekf_at(), _ekf_at()
        perturbed.p = perturbed.p + dx[0:3]
        perturbed.v = perturbed.v + dx[3:6]
        perturbed.q = quat_multiply(perturbed.q, quat_exp(*dx[6:9]))
        perturbed.R = quat_to_rotation(perturbed.q)
        perturbed.b_g = perturbed.b_g + dx[9:12]
        perturbed.b_a = perturbed.b_a + dx[12:15]
        for ekf in (nominal, perturbed):
            ekf.predict(gyro0, accel0, 0.0)
            ekf.predict(gyro1, accel1, 0.002)
        err = np.concatenate([
            perturbed.p - nominal.p, perturbed.v - nominal.v,
            rotation_log(nominal.R.T @ perturbed.R),
            perturbed.b_g - nominal.b_g, perturbed.b_a - nominal.b_a,
        ])  # fmt: skip
        np.testing.assert_allclose(nominal.F @ dx, err, atol=2e-8)


# ----------------------------------------------------------------------- arm steady state


def _arm_readings(draw_dt: Callable[[int], int], n: int, outliers: Iterable[int], seed: int):
    """(t_us, z) of a smoothly moving arm read by a noisy 12-bit encoder; ``outliers``:
    the readings that are 0.5 rad off (gated, or a restart when ten come in a row)."""
    rng = np.random.default_rng(seed)
    bad, t, out = set(outliers), 0, []
    for k in range(n):
        t += draw_dt(k)
        zeta = np.array([0.3 * math.sin(2.0 * t * 1e-6), -0.5 + 0.2 * math.cos(3.0 * t * 1e-6)])
        z = zeta + math.radians(0.02) * rng.standard_normal(2) + (0.5 if k in bad else 0.0)
        out.append((t, np.round(z / (2 * math.pi / 4096)) * (2 * math.pi / 4096)))
    return out


def _fly_arm(readings, steady: bool, monkeypatch: pytest.MonkeyPatch):
    import ams_fc.estimation.arm as arm_module

    with monkeypatch.context() as m:
        if not steady:  # the full form only: P never counts as converged
            m.setattr(arm_module, "_STEADY_RTOL", -1.0)
        f = arm_module.ArmEstimator(ArmConfig(), Gate(GateConfig().probability))
        rows, modes = [], []
        for t, z in readings:
            accepted, nis = f.update(t, z)
            rows.append([*f.kf.x, accepted, nis])
            modes.append(f.steady)
    return np.array(rows), modes, f


def test_the_arm_filter_steady_state_is_the_full_filter(monkeypatch: pytest.MonkeyPatch) -> None:
    """filterpy's steady-state forms take over once P⁺ stops moving and give the full
    form's estimate; a gated reading, a new Δt and a restart return to the full form, with
    the fixed point's covariance, and it converges again."""
    n = 4000
    dt = lambda k: 8_000 if 2500 <= k < 3000 else 4_000  # noqa: E731 — a rate change
    outliers = [1500, *range(2000, 2010)]  # one gated reading; ten in a row: a restart
    readings = _arm_readings(dt, n, outliers, seed=3)
    full, full_modes, reference = _fly_arm(readings, steady=False, monkeypatch=monkeypatch)
    fast, modes, f = _fly_arm(readings, steady=True, monkeypatch=monkeypatch)
    assert not any(full_modes)
    np.testing.assert_array_equal(fast[:, 4], full[:, 4])  # the same readings accepted
    np.testing.assert_allclose(fast[:, 0:2], full[:, 0:2], rtol=0, atol=1e-12)  # rad
    np.testing.assert_allclose(fast[:, 2:4], full[:, 2:4], rtol=0, atol=1e-9)  # rad/s
    np.testing.assert_allclose(fast[:, 5], full[:, 5], rtol=1e-6)  # NIS
    # It was steady most of the time, and left it where it must.
    assert sum(modes) > 0.7 * n
    assert not modes[1500] and not modes[2009] and not modes[2500] and not modes[3000]
    assert modes[1499] and modes[-1]
    assert f.reinitializations == reference.reinitializations >= 1


def test_a_restart_waits_for_a_newer_reading_when_the_last_two_share_a_time() -> None:
    """The arm filter restarts from two readings after N rejections in a row; when the
    N-th comes twice at the same time (a link that repeats or reorders; seen in real time
    with 2 ms of reordering jitter, where the 0-s difference made the rates infinite and
    the inner loop fail), the restart waits for the next newer reading and differentiates
    that one against it."""
    from ams_fc.estimation.arm import ArmEstimator

    f = ArmEstimator(ArmConfig(), Gate(GateConfig().probability))
    z0 = np.array([0.3, -0.5])
    t = 0
    for _ in range(50):  # converged on a still arm
        t += 4_000
        f.update(t, z0)
    jump = z0 + 0.5  # far outside the gate: rejected until the restart
    n = ArmConfig().reinit_after_rejections
    for _ in range(n - 1):
        t += 4_000
        accepted, _ = f.update(t, jump)
        assert not accepted
    assert f.reinitializations == 0
    f.update(t, jump)  # the N-th rejection, at the time of the one before
    assert f.reinitializations == 0 and np.all(np.isfinite(f.kf.x)) and np.all(np.isfinite(f.kf.P))
    t += 4_000
    f.update(t, jump)
    assert f.reinitializations == 1
    np.testing.assert_allclose(f.kf.x, [*jump, 0.0, 0.0], atol=1e-12)  # still at the jump
    assert np.all(np.isfinite(f.kf.P))


@settings(max_examples=25, deadline=None)
@given(
    periods=st.lists(st.sampled_from([2_000, 4_000, 4_000, 4_000]), min_size=300, max_size=600),
    outliers=st.sets(st.integers(0, 599), max_size=8),
)
def test_any_reading_pattern_gives_the_full_filters_estimate(periods, outliers) -> None:
    readings = _arm_readings(lambda k: periods[k], len(periods), outliers, seed=1)
    with pytest.MonkeyPatch.context() as mp:
        full, _, _ = _fly_arm(readings, steady=False, monkeypatch=mp)
        fast, _, _ = _fly_arm(readings, steady=True, monkeypatch=mp)
    np.testing.assert_array_equal(fast[:, 4], full[:, 4])
    np.testing.assert_allclose(fast[:, 0:4], full[:, 0:4], rtol=0, atol=1e-9)


def test_a_clipped_accelerometer_axis_gets_px4s_bad_accel_process_noise():
    """PX4 EKF2 (covariance.cpp): an axis whose accelerometer reading is at full scale gets
    the process noise σ_c = BADACC_BIAS_PNOISE for that interval. The velocity covariance
    then grows by R diag(d) Rᵀ, d = σ_c² Δt² − N_a² Δt on the clipped body axis only, and
    an interval below full scale is the plain filter's to the bit."""
    imu = EstimatorConfig().ekf.imu
    dt, gyro = 0.002, [0.1, -0.2, 0.3]
    inside = [2.0, -1.0, imu.accel_clip * (1.0 - 1e-6)]  # just below full scale
    # z at full scale, as the float32 wire may deliver it: rounded one step down
    clipped = [2.0, -1.0, float(np.nextafter(np.float32(imu.accel_clip), np.float32(0.0)))]
    plain, hit = _ekf_at(), _ekf_at()
    for ekf, last in ((plain, inside), (hit, clipped)):
        ekf.predict(gyro, inside, 0.0)
        ekf.predict(gyro, last, dt)
    reference = _ekf_at()  # the filter without the rule: Q alone
    reference.predict(gyro, inside, 0.0)
    reference.predict(gyro, inside, dt)
    np.testing.assert_array_equal(plain.kf.P, reference.kf.P)
    d = imu.accel_clipped_noise**2 * dt**2 - imu.accel_noise_density**2 * dt
    z = hit.R[:, 2]  # the clipped body axis, in W
    grown = hit.kf.P - plain.kf.P
    # the nominal moved with the larger specific force too (F differs); the noise is what
    # dominates: compare against the clipped axis's added variance
    np.testing.assert_allclose(grown[VEL, VEL], d * np.outer(z, z), rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(grown[POS, VEL], d * dt / 2 * np.outer(z, z), rtol=1e-3, atol=1e-9)
    assert d > 100 * imu.accel_noise_density**2 * dt  # a much larger uncertainty than Q's
