"""`ams-sitl --mode mavlink`: the three real processes over UDP on 127.0.0.1 reproduce the
in-process flight (docs/conventions.md: "the same seed gives the same flight in-process and
over UDP").

How exactly (docs/fc_process.md): not bit for bit. The wire carries float32 (HIL_SENSOR,
ATT_POS_MOCAP, ARM_ENC, SET_POSITION_TARGET_LOCAL_NED), and an offboard setpoint reaches
the FC after the tick of the vehicle time it was sent for (PX4 applies setpoints when they
arrive). Measured over 8 s of scenario I: the trajectories differ by < 1 mm and < 0.7°.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from pymavlink import mavutil

from tests.helpers import default_sigint
from tools.inproc import run_inproc
from tools.run_spec import RunSpec
from tools.sitl_mavlink import run_mavlink

DURATION = 6.0  # s: the climb (0–5 s) and the first second of the circle (scored)


@pytest.fixture(scope="module")
def both_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    spec = RunSpec("I", duration=DURATION)
    out = tmp_path_factory.mktemp("mavlink")
    inproc = run_inproc(spec)
    over_udp = run_mavlink(spec, out)
    return inproc, over_udp, out


def test_the_flight_over_udp_is_the_in_process_flight(both_runs: tuple) -> None:
    (m_in, log_in), (m_udp, log_udp), _ = both_runs
    a, b = log_in.time_series(), log_udp.time_series()
    assert a.shape == b.shape == (round(DURATION * 1000), 19)
    np.testing.assert_array_equal(a[:, 0], b[:, 0])  # the same instants, every step
    np.testing.assert_array_equal(a[:, 9:17], b[:, 9:17])  # the same reference
    dq = np.abs(a[:, 1:9] - b[:, 1:9]).max(axis=0)
    assert dq[0:3].max() < 2e-3, f"position differs by {dq[0:3]} m"
    assert np.rad2deg(dq[3:8]).max() < 1.5, f"angles differ by {np.rad2deg(dq[3:8])} deg"
    for cell in ("X", "Y", "Z", "Xe", "Ye", "Ze"):
        # 15 %, or 0.1 mm where the cells are a few tenths of a mm (the float32 wire and
        # the setpoints' arrival tick differ by that much, docs/fc_process.md)
        assert m_udp["rms"][cell] == pytest.approx(m_in["rms"][cell], rel=0.15, abs=1e-4), cell


def test_same_metrics_schema_and_logs(both_runs: tuple) -> None:
    (m_in, _), (m_udp, _), out = both_runs
    assert m_udp["mode"] == "mavlink" and m_in["mode"] == "inproc"
    schema = {"scenario", "fidelity", "mass_error", "seed", "rms", "max", "sim_time_s",
              "wall_time_s", "real_time_factor"}  # fmt: skip
    assert schema <= m_udp.keys()
    assert m_udp["rms"].keys() == m_in["rms"].keys() == m_udp["max"].keys()
    assert m_udp["real_time_factor"] > 0
    # The FC's telemetry log reads back with pymavlink; the plant's truth covers the run.
    tlog = mavutil.mavlink_connection(str(out / "ams_fc.tlog"))
    kinds = set()
    while (msg := tlog.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds
    truth = np.load(out / "truth.npy")
    assert truth["t_us"][-1] >= DURATION * 1e6 and truth["answered"][1:].all()
    assert m_udp["links"]["plant"]["rejected"] == {}
    # pymavlink's C CRC in both processes of the lockstep (not its Python fallback).
    for stats in ("fc_stats.json", "plant_stats.json"):
        assert json.loads((out / stats).read_text())["fast_crc"] is True, stats
    assert m_udp["lockstep_real_time_factor"] > 0
    # every task's error count and last message, both modes (none raised here); the FC
    # process also schedules its ground link's heartbeat, telemetry and adaptive estimates
    flight = {"estimator", "commander", "outer", "inner", "mixer"}
    assert m_in["task_errors"].keys() == flight
    assert m_udp["task_errors"].keys() == flight | {"heartbeat", "telemetry", "estimates"}
    for errors in (*m_udp["task_errors"].values(), *m_in["task_errors"].values()):
        assert errors == {"errors": 0, "last_error": ""}


def test_paper_fidelity_is_refused_over_mavlink(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="only the firmware fidelity"):
        run_mavlink(RunSpec("I", fidelity="paper"), tmp_path)


@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_ctrl_c_stops_every_child_and_a_killed_runner_leaves_none(tmp_path: Path, how: str) -> None:
    """Ctrl-C: the runner stops its three processes and says so (exit 130). Killed outright
    (SIGKILL: the OOM killer, a CI time-out) it cannot: the children end on their own
    (PR_SET_PDEATHSIG), none left running."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.sitl", "I", "--no-figures", "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint,
    )  # fmt: skip
    truth = tmp_path / "I_firmware_adaptive_d-0.20_s0" / "truth.npy"
    deadline = time.monotonic() + 120
    while not (truth.exists() and truth.stat().st_size > 4096):  # flying
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    children = subprocess.run(
        ["pgrep", "-P", str(proc.pid)], capture_output=True, text=True
    ).stdout.split()
    assert len(children) == 3
    proc.send_signal(getattr(signal, how))
    _, err = proc.communicate(timeout=60)
    if how == "SIGINT":
        assert proc.returncode == 130 and "interrupted" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    alive = _left_running(children)
    assert not alive, f"still running after the runner's {how}: {alive}"


def test_jobs_score_and_print_the_runs_as_one_at_a_time(tmp_path: Path, capsys) -> None:
    """``--jobs 2`` flies two runs at once in worker processes: the same metrics as one at
    a time, and the same tables in the same order (only the real-time factors differ)."""
    from tools.sitl import main

    base = ["II", "--mode", "inproc", "--fidelity", "paper,firmware", "--duration", "3.5",
            "--no-baseline", "--no-figures"]  # fmt: skip
    printed = {}
    for jobs in ("1", "2"):
        assert main([*base, "--jobs", jobs, "--out", str(tmp_path / jobs)]) == 0
        out = capsys.readouterr().out.replace(str(tmp_path / jobs), "OUT")
        printed[jobs] = re.sub(r"real-time factor [0-9.]+×.*", "", out)

    def rms(root: Path) -> dict:
        runs = root.glob("*/metrics.json")
        return {m.parent.name: json.loads(m.read_text())["rms"] for m in runs}

    assert len(rms(tmp_path / "1")) == 2 and rms(tmp_path / "2") == rms(tmp_path / "1")
    assert printed["2"] == printed["1"] and printed["1"].count("scenario II, ") == 2
    summaries = [(tmp_path / jobs / "summary.txt").read_text() for jobs in ("1", "2")]
    assert summaries[0] == summaries[1]


def test_ctrl_c_with_jobs_ends_the_workers_and_every_flight_they_started(tmp_path: Path) -> None:
    """Two runs over MAVLink flying at once (``--jobs 2``): Ctrl-C terminates the workers,
    and each worker's FC, plant and ground script end with it (PR_SET_PDEATHSIG): the
    runner says so (exit 130), none of the six is left running."""
    runs = ("I_firmware_adaptive_d-0.20_s0", "I_firmware_adaptive_d+0.20_s0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.sitl", "I", "--mass-error=-0.2,0.2", "--no-baseline",
         "--no-figures", "--jobs", "2", "--out", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180  # a bound against a hang: both compile when cold
        truths = [tmp_path / run / "truth.npy" for run in runs]
        while not all(t.exists() and t.stat().st_size > 4096 for t in truths):  # both flying
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the two runs were not both flying in 180 s"
            time.sleep(0.1)
        flights = [
            str(p.pid)
            for p in psutil.Process(proc.pid).children(recursive=True)
            if p.ppid() != proc.pid
        ]  # the workers' children
        assert len(flights) == 6
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err
    assert not any((tmp_path / run / "metrics.json").exists() for run in runs)  # stopped
    alive = _left_running(flights)
    assert not alive, f"still running after Ctrl-C: {alive}"


def _left_running(pids: list[str], timeout: float = 30.0) -> list[str]:
    """The processes of ``pids`` still running after ``timeout`` s (on SIGTERM each closes
    its logs, then exits); those are killed, so that no orphan outlives a failing test."""
    deadline = time.monotonic() + timeout
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [pid for pid in alive if _running(pid)]
    for pid in alive:
        with contextlib.suppress(ProcessLookupError):  # it may end in between
            os.kill(int(pid), signal.SIGKILL)
    return alive


def _running(pid: str) -> bool:
    """The process exists and is not a zombie (an orphan's zombie waits for init)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.realtime
def test_the_real_time_mode_flies_and_measures_the_tasks_lateness(tmp_path: Path) -> None:
    """`--realtime`: the plant paced on the wall clock, the FC timing each task's start.
    What the mode guarantees is asserted: it ran to the end, every step of the plant and
    every task counted and timed, the flight scored. How well it flies, and the lateness
    figures, are the machine's business (a loaded machine diverged a run here, Z 0.53 m):
    the benchmark is tools/bench_realtime.py."""
    metrics, _ = run_mavlink(RunSpec("I", duration=DURATION), tmp_path, realtime=True)
    rt = metrics["realtime"]
    inner = rt["tasks"]["inner"]
    assert inner["period_us"] == 2000
    # 500 Hz over the FC's time at most — the flight's 6 s and the moments it serves the
    # ground on its own clock after the plant has ended; a backlog's periods are skipped
    fc_time_s = json.loads((tmp_path / "fc_stats.json").read_text())["sim_time_us"] * 1e-6
    assert 0 < inner["runs"] <= fc_time_s * 500 + 1
    assert inner["late_p99_us"] >= 0.0 and inner["late_max_us"] >= 0.0 and inner["overruns"] >= 0
    assert set(rt["plant_step_lateness_us"]) == {"mean_us", "p99_us", "max_us"}
    assert rt["plant_steps"] == 6001 and rt["plant_answers"] > 0
    # scored, however it flew: finite cells if flown, else null cells and the outcome said
    assert metrics["rms"].keys() == metrics["max"].keys()
    if metrics["outcome"] == "flown":
        assert all(np.isfinite(v) for v in metrics["rms"].values())
    else:
        assert all(v is None for v in metrics["rms"].values())
        assert metrics["failsafe"] or metrics["lost"], metrics["outcome"]
