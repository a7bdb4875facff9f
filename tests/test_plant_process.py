"""`ams-plant` as a real subprocess against a small fake flight controller over UDP.

The fake FC (:class:`FakeFC`) does what PX4 does on its simulator port: it binds, takes
the first sender as its peer and answers every HIL_SENSOR with a HIL_ACTUATOR_CONTROLS
stamped with the sensor's time (its lockstep clock) — here always the hover rotor speeds.
A policy decides, per HIL_SENSOR, to answer at once, later, or not at all, which is how
the lockstep, timeout and free-run rules are exercised. Everything runs on 127.0.0.1
with ephemeral ports and bounded waits.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ams_common.typed_config import with_overrides
from ams_common.vehicle import VehicleParams
from mavlink_bridge import messages as mm
from mavlink_bridge.transport import UdpEndpoint
from sim_plant.config import PlantConfig, dump_config
from sim_plant.process import TRUTH_DTYPE, main

VEHICLE = VehicleParams()
HOVER = VEHICLE.hover_rotor_speed()
IMU = mm.HIL_SENSOR_ACCEL | mm.HIL_SENSOR_GYRO
DT_US = 1000
EXCHANGE_US = 2000  # the lockstep exchange runs at the IMU rate, 500 Hz (docs/conventions.md)
ROOT = Path(__file__).resolve().parents[1]

#: Policy: (index of the HIL_SENSOR among those received, its time_usec) → delay of the
#: answer in seconds (0 = at once), or None = no answer.
Policy = Callable[[int, int], float | None]


@dataclass(frozen=True)
class Received:
    wall: float  # time.monotonic() at arrival
    kind: str  # message type, DEBUG_FLOAT_ARRAY as its arm layout name (ARM_ENC)
    t_us: int
    msg: object


class FakeFC:
    """A flight controller reduced to its lockstep duty, in a thread of the test."""

    def __init__(self, policy: Policy = lambda i, t: 0.0) -> None:
        self.link = UdpEndpoint.server(0, host="127.0.0.1")
        self.port = self.link.local_address[1]
        self.policy = policy
        self.received: list[Received] = []
        self.answers: list[tuple[float, int]] = []  # (wall time sent, t_us answered)
        self._due: list[tuple[float, int]] = []  # answers scheduled for later
        self._sensors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            for m in self.link.recv(timeout=0.001):
                kind = m.get_type()
                if kind == "DEBUG_FLOAT_ARRAY":
                    kind = mm.arm_message_kind(m).name
                self.received.append(Received(time.monotonic(), kind, int(m.time_usec), m))
                if kind == "HIL_SENSOR":
                    delay = self.policy(self._sensors, int(m.time_usec))
                    if delay is not None:
                        self._due.append((time.monotonic() + delay, int(m.time_usec)))
                    self._sensors += 1
            now = time.monotonic()
            for item in [d for d in self._due if d[0] <= now]:
                self._due.remove(item)
                self._send_answer(item[1])

    def _send_answer(self, t_us: int) -> None:
        self.link.send(
            mm.encode_hil_actuator_controls(
                t_us,
                np.full(4, HOVER),
                np.zeros(2),
                omega_max=VEHICLE.rotors.omega_max,
                joint_torque_limit=VEHICLE.joint_torque_limit,
                armed=True,
            )
        )
        self.answers.append((time.monotonic(), t_us))

    def of(self, kind: str) -> list[Received]:
        return [r for r in list(self.received) if r.kind == kind]

    def sensor_count(self) -> int:
        return len(self.of("HIL_SENSOR"))

    def settle(self, quiet_s: float = 0.5, timeout_s: float = 30.0) -> None:
        """Wait until nothing new has arrived for ``quiet_s``: once the plant has exited, the
        reading thread has then read all it sent, however late a loaded machine ran it (a
        plant on the wall clock does not wait for it, as a lockstep one does)."""
        deadline = time.monotonic() + timeout_s
        count, since = len(self.received), time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - since < quiet_s:
            time.sleep(0.05)
            if len(self.received) != count:
                count, since = len(self.received), time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.link.close()


@pytest.fixture
def fc() -> Iterator[FakeFC]:
    f = FakeFC()
    yield f
    f.close()


@pytest.fixture(scope="module")
def calm_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The default plant without the scored disturbance: hover must then be a rest state."""
    path = tmp_path_factory.mktemp("cfg") / "calm.toml"
    path.write_text(dump_config(with_overrides(PlantConfig(), {"disturbance.enabled": False})))
    return path


def plant_cmd(port: int, *args: str) -> list[str]:
    return [sys.executable, "-m", "sim_plant.process", "--fc", f"127.0.0.1:{port}", *args]


#: A bound on a short plant run, not a speed goal: the first plant of a fresh clone compiles
#: its numba kernels (tens of seconds of CPU, several times that on a loaded machine).
PLANT_RUN_BOUND_S = 900.0


def run_plant(
    port: int, *args: str, timeout: float = PLANT_RUN_BOUND_S
) -> subprocess.CompletedProcess:
    return subprocess.run(
        plant_cmd(port, *args), capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def hover_args(config: Path, *extra: str) -> list[str]:
    return ["--config", str(config), "--start", "hover", "--position", "0,0,2", *extra]


def summary(stdout: str) -> str:
    lines = [line for line in stdout.splitlines() if "steps, sim" in line]
    assert len(lines) == 1, stdout
    return lines[0]


# ---------------------------------------------------------------------------------------------
# A lockstep run: schedule, order, hover, truth log, exit
# ---------------------------------------------------------------------------------------------


def test_lockstep_run_schedule_order_hover_and_truth_log(
    fc: FakeFC, calm_config: Path, tmp_path: Path
) -> None:
    log_path = tmp_path / "truth.npy"
    steps = 400
    # --wait-for-fc: lockstep from t = 0 whatever the FC's start-up latency (no free run).
    args = ("--wait-for-fc", "--duration", "0.4", "--truth-log", str(log_path))
    proc = run_plant(fc.port, *hover_args(calm_config, *args))
    assert proc.returncode == 0, proc.stderr
    line = summary(proc.stdout)
    assert f"done: {steps} steps" in line and "resends 0" in line and "stale 0" in line

    # One HIL_SENSOR per exchange (the IMU rate: 2000 µs apart), each with the IMU group;
    # the truth log below still has every 1 ms physics step.
    sensors = fc.of("HIL_SENSOR")
    times = [r.t_us for r in sensors]
    assert times == list(range(0, steps * DT_US, EXCHANGE_US))
    for r in sensors:
        assert r.msg.fields_updated == IMU, r.t_us
        assert r.msg.id == 0
    # Mocap 100 Hz, encoders 500 Hz, truth 50 Hz; no outdoor sensors in the lab profile.
    assert [r.t_us for r in fc.of("ATT_POS_MOCAP")] == list(range(0, steps * DT_US, 10_000))
    assert [r.t_us for r in fc.of("ARM_ENC")] == list(range(0, steps * DT_US, 2_000))
    truth = fc.of("HIL_STATE_QUATERNION")
    assert [r.t_us for r in truth] == list(range(0, steps * DT_US, 20_000))
    assert not fc.of("HIL_GPS")

    # Order: everything stamped t comes after the previous exchange's HIL_SENSOR and
    # before HIL_SENSOR(t).
    index_of_sensor = {r.t_us: i for i, r in enumerate(fc.received) if r.kind == "HIL_SENSOR"}
    for i, r in enumerate(fc.received):
        if r.kind != "HIL_SENSOR":
            before = index_of_sensor.get(r.t_us - EXCHANGE_US, -1)
            assert before < i < index_of_sensor[r.t_us], r

    # The vehicle hovers: truth over the wire (HIL_STATE_QUATERNION) stays at the start.
    for r in truth:
        g = mm.decode_hil_state_quaternion(r.msg)
        assert abs(g.alt_m - (488.0 + 2.0)) < 0.005
        assert np.abs(g.velocity).max() <= 0.01  # cm/s resolution on the wire
        assert np.abs(g.quaternion - [1.0, 0.0, 0.0, 0.0]).max() < 1e-3
    pose = mm.decode_att_pos_mocap(fc.of("ATT_POS_MOCAP")[-1].msg)
    np.testing.assert_allclose(pose.position, [0.0, 0.0, 2.0], atol=0.01)  # σ = 1 mm

    # The truth log: every step, in order, state and command.
    log = np.load(log_path)
    assert log.dtype == TRUTH_DTYPE and len(log) == steps
    np.testing.assert_array_equal(log["t_us"], np.arange(steps) * DT_US)
    assert log["answered"].all()
    np.testing.assert_allclose(log["cmd_rotor_speeds"], HOVER, rtol=1e-6)  # float32 wire
    np.testing.assert_array_equal(log["cmd_joint_torques"], 0.0)
    np.testing.assert_allclose(log["q"][:, 0:3], [[0.0, 0.0, 2.0]] * steps, atol=1e-3)
    np.testing.assert_allclose(log["rotor_speeds"], HOVER, rtol=1e-5)


def test_outdoor_profile_fills_mag_and_baro_groups_and_sends_gps(
    fc: FakeFC, calm_config: Path
) -> None:
    proc = run_plant(
        fc.port, *hover_args(calm_config, "--profile", "outdoor", "--duration", "0.21")
    )
    assert proc.returncode == 0, proc.stderr
    for r in fc.of("HIL_SENSOR"):
        t = r.t_us
        want = IMU | (mm.HIL_SENSOR_MAG if t % 10_000 == 0 else 0)
        want |= mm.HIL_SENSOR_BARO if t % 20_000 == 0 else 0
        assert r.msg.fields_updated == want, t
    first = mm.decode_hil_sensor(fc.of("HIL_SENSOR")[0].msg)
    assert first.pressure_alt_m == pytest.approx(490.0, abs=1.0)  # home 488 m + 2 m, σ 0.1
    assert [r.t_us for r in fc.of("HIL_GPS")] == [0, 100_000, 200_000]
    assert not fc.of("ATT_POS_MOCAP")


# ---------------------------------------------------------------------------------------------
# Lockstep: waiting, resending, giving up
# ---------------------------------------------------------------------------------------------


def test_plant_waits_for_a_late_answer() -> None:
    late_t, delay = 50_000, 0.3
    fc = FakeFC(policy=lambda i, t: delay if t == late_t else 0.0)
    try:
        proc = run_plant(fc.port, "--duration", "0.1")
        assert proc.returncode == 0, proc.stderr
        assert "resends 0" in summary(proc.stdout)
        answered_at = next(w for w, t in fc.answers if t == late_t)
        sent_at = next(r.wall for r in fc.of("HIL_SENSOR") if r.t_us == late_t)
        assert answered_at - sent_at >= delay
        # Nothing of the next step was sent before the answer: no step without an answer.
        later = [r for r in fc.received if r.t_us > late_t]
        assert later and min(r.wall for r in later) >= answered_at
        assert [r.t_us for r in fc.of("HIL_SENSOR")] == list(range(0, 100_000, EXCHANGE_US))
    finally:
        fc.close()


def test_plant_resends_then_exits_when_the_fc_stops_answering() -> None:
    last_answered = 29  # answers HIL_SENSOR 0 … 29 (t = 0 … 58 ms), then silence
    fc = FakeFC(policy=lambda i, t: 0.0 if i <= last_answered else None)
    timeout, resends = 0.3, 2
    try:
        proc = run_plant(fc.port, "--timeout", str(timeout), "--resends", str(resends))
        exited = time.monotonic()
        assert proc.returncode == 1
        assert proc.stderr.count("\n") == 1, proc.stderr
        assert "flight controller stopped answering at t = 0.060 s" in proc.stderr
        assert f"resends {resends}" in summary(proc.stdout)
        stuck = [r for r in fc.of("HIL_SENSOR") if r.t_us == 60_000]
        assert len(stuck) == 1 + resends  # the original and every resend, nothing after
        assert fc.of("HIL_SENSOR")[-1].t_us == 60_000
        # Each resend waited for the timeout, not sent at once. The fake FC stamps a
        # datagram when its thread reads it, which a loaded machine delays: the margins
        # are for that delay, the bounds still tell a wait from none.
        gaps = np.diff([r.wall for r in stuck])
        assert np.all(gaps >= timeout * 0.5)
        budget = (1 + resends) * timeout
        assert budget * 0.7 <= exited - stuck[0].wall <= budget + 2.0  # + interpreter exit
    finally:
        fc.close()


def test_no_controller_at_all_ends_the_free_run_with_a_reason() -> None:
    silent = FakeFC(policy=lambda i, t: None)  # binds the port, never answers
    try:
        proc = run_plant(silent.port, "--connect-timeout", "1")
        assert proc.returncode == 1
        assert "no flight controller answered" in proc.stderr
        # Free-running meanwhile, paced by the wall clock (how many steps fit in 1 s
        # depends on the machine's load): a HIL_SENSOR at every exchange, t = 0 included.
        free = int(summary(proc.stdout).split("free-run steps ")[1].split(",")[0])
        assert free >= 2
        deadline = time.monotonic() + 5.0
        while silent.sensor_count() < free // 2 + 1 and time.monotonic() < deadline:
            time.sleep(0.01)  # the fake FC's thread may not have read the last datagram yet
        assert silent.sensor_count() == free // 2 + 1
    finally:
        silent.close()


# ---------------------------------------------------------------------------------------------
# Free-running start (PX4 behaviour) and realtime mode
# ---------------------------------------------------------------------------------------------


def test_free_runs_on_the_wall_clock_until_the_first_answer(
    calm_config: Path, tmp_path: Path
) -> None:
    ignored = 100  # HIL_SENSORs, one per exchange (2 steps): 0.2 s of free run
    fc = FakeFC(policy=lambda i, t: None if i < ignored else 0.0)
    log_path = tmp_path / "truth.npy"
    try:
        proc = run_plant(
            fc.port, *hover_args(calm_config, "--duration", "0.3", "--truth-log", str(log_path))
        )
        assert proc.returncode == 0, proc.stderr
        log = np.load(log_path)
        # The first answer ends the free run: the answer to HIL_SENSOR 20 (step 40), or a
        # later one if it took the FC longer than a step (1 ms) to answer on a loaded machine.
        first = int(np.argmax(log["answered"]))
        assert 2 * ignored <= first < 2 * ignored + 20
        assert not log["answered"][:first].any() and log["answered"][first:].all()
        assert f"free-run steps {first}" in summary(proc.stdout)
        sensors = fc.of("HIL_SENSOR")
        assert [r.t_us for r in sensors] == list(range(0, 300_000, EXCHANGE_US))  # no resends
        # Unanswered steps went on, paced by the wall clock (1 ms each), not as fast as
        # possible and not waiting for the timeout. The pace is a schedule (step k at
        # t0 + k ms): a stall at the start is caught up, so the first sensors may come
        # bunched. Measured over the free run's second half, which a stall of less than
        # 0.1 s does not reach, with room for the receiving thread's own delay.
        half = ignored // 2
        span = sensors[ignored - 1].wall - sensors[half].wall
        nominal = (ignored - 1 - half) * EXCHANGE_US * 1e-6
        assert 0.75 * nominal <= span < 0.5 + nominal
        # The held command is the initial state's: a hover start keeps hovering.
        np.testing.assert_array_equal(log["cmd_rotor_speeds"][:first], HOVER)
        np.testing.assert_allclose(log["q"][:, 2], 2.0, atol=1e-3)
    finally:
        fc.close()


def test_wait_for_fc_takes_no_step_without_an_answer(calm_config: Path, tmp_path: Path) -> None:
    ignored = 3  # an FC still starting up: the first HIL_SENSORs go unanswered
    zeta = (0.1, -0.7)  # rad; np.deg2rad(np.rad2deg(0.1)) != 0.1
    fc = FakeFC(policy=lambda i, t: None if i < ignored else 0.0)
    log_path = tmp_path / "truth.npy"
    try:
        proc = run_plant(
            fc.port,
            *hover_args(calm_config, "--wait-for-fc", "--duration", "0.05"),
            *("--zeta-rad", ",".join(repr(z) for z in zeta)),
            *("--truth-log", str(log_path)),
        )
        assert proc.returncode == 0, proc.stderr
        line = summary(proc.stdout)
        assert "free-run steps 0" in line and f"resends {ignored}" in line
        sensors = fc.of("HIL_SENSOR")
        times = [r.t_us for r in sensors]
        assert times[: ignored + 1] == [0] * (ignored + 1)  # t = 0 repeated until answered
        assert times[ignored:] == list(range(0, 50_000, EXCHANGE_US))
        # 0.1 s apart (the margin is the reading thread's delay on a loaded machine)
        assert np.all(np.diff([r.wall for r in sensors[: ignored + 1]]) >= 0.05)
        log = np.load(log_path)
        assert log["answered"].all()
        assert tuple(log["q"][0, 6:8]) == zeta  # bit for bit: the start an in-process run has
    finally:
        fc.close()


@pytest.mark.realtime
def test_realtime_mode_runs_on_the_wall_clock(fc: FakeFC, calm_config: Path) -> None:
    proc = run_plant(fc.port, *hover_args(calm_config, "--realtime", "--duration", "0.3"))
    assert proc.returncode == 0, proc.stderr
    line = summary(proc.stdout)
    wall = float(line.split("wall ")[1].split(" s")[0])
    # Paced: never faster than the wall clock. How much slower is the machine's load (a
    # stalled plant catches up); the bound only says it did not hang.
    assert 0.29 <= wall < 10.0
    assert "ams-plant: step lateness mean" in proc.stdout
    # On the wall clock the exchange is every step (a lost datagram costs 1 ms, not 2).
    fc.settle()
    assert [r.t_us for r in fc.of("HIL_SENSOR")] == list(range(0, 300_000, DT_US))


# ---------------------------------------------------------------------------------------------
# Signals: the truth log survives
# ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def long_run(fc: FakeFC, log_path: Path, min_sensors: int) -> Iterator[subprocess.Popen]:
    """A plant meant to run for minutes, once it has sent ``min_sensors`` HIL_SENSORs;
    killed on exit."""
    proc = subprocess.Popen(
        plant_cmd(fc.port, "--duration", "600", "--truth-log", str(log_path)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + PLANT_RUN_BOUND_S  # a cold compile, then the exchanges
        while fc.sensor_count() < min_sensors:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the plant did not get going"
            time.sleep(0.01)
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_signal_mid_run_keeps_the_truth_log(fc: FakeFC, tmp_path: Path, sig: int) -> None:
    log_path = tmp_path / "truth.npy"
    with long_run(fc, log_path, min_sensors=750) as proc:
        seen = 2 * fc.sensor_count()  # steps: HIL_SENSOR n is sent before step 2n is taken
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=5.0)
    log = np.load(log_path)
    steps = 2 * fc.sensor_count()
    np.testing.assert_array_equal(log["t_us"], np.arange(len(log)) * DT_US)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM
        assert "stopped:" in summary(out)
        assert len(log) >= steps - 2  # a clean stop writes every step taken
    else:
        assert proc.returncode == -signal.SIGKILL
        assert len(log) >= seen - 2 - 1000  # at most the last (simulated) second is lost


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["--fc", "localhost"],
        ["--fc", "127.0.0.1:70000"],
        ["--fc", "no-such-host.invalid:14560"],
        ["--duration", "-1"],
        ["--duration", "nan"],
        ["--timeout", "0"],
        ["--resends", "two"],
        ["--profile", "moon"],
        ["--start", "hover", "--position", "1,2"],
        ["--start", "hover", "--position", "0,0,0.1"],
        ["--start", "hover", "--zeta", "10,400"],
        ["--zeta", "10,10"],
        ["--start", "hover", "--zeta", "1,2", "--zeta-rad", "0.1,0.2"],
        ["--start", "hover", "--zeta-rad", "0.1,4"],
        ["--payload-time", "1"],
        ["--payload-mass", "-0.1"],
        ["--truth-rate", "300"],
        ["--truth-rate", "1000"],  # not on an exchange instant (500 Hz)
        ["--exchange-rate", "250"],  # the encoders' 500 Hz does not divide it
        ["--exchange-rate", "2000"],  # faster than the physics
        ["--exchange-rate", "1500"],  # not a whole µs period
        ["--exchange-rate", "500", "--realtime"],  # lockstep only
        ["--config", "/nonexistent/plant.toml"],
        ["--truth-log", "/nonexistent/dir/truth.npy"],
        ["--bogus"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    bounded = ["--connect-timeout", "0.5", "--duration", "0.01"]  # should a case get through
    with pytest.raises(SystemExit) as exc:
        main(bounded + argv)  # in process: fast; the console script is checked below
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("ams-plant: ") and err.count("\n") == 1, err


def test_bad_config_file_names_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(dump_config(PlantConfig()).replace("m_b = 2.8", "m_b = -2.8"))
    with pytest.raises(SystemExit) as exc:
        main(["--config", str(path)])
    assert exc.value.code == 2
    assert "vehicle.m_b" in capsys.readouterr().err


def test_console_script_help_and_bad_input() -> None:
    script = shutil.which("ams-plant") or os.path.join(os.path.dirname(sys.executable), "ams-plant")
    assert os.path.exists(script), "pip install -e . installs the ams-plant script"
    ok = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=30)
    assert ok.returncode == 0 and "--truth-log" in ok.stdout
    bad = subprocess.run([script, "--duration", "x"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
