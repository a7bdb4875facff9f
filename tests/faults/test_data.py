"""Nothing lost: processes killed by SIGINT, SIGTERM or a crash (SIGKILL) keep their logs up
to the last second; a bad configuration is refused before flight, naming the field."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from tests.faults.catalog import fault
from tests.helpers import command, sitl

SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGKILL]
MAX_LOSS_S = 1.0
# Wall seconds for the lockstep run to reach 1 s of simulated time: a bound, not a pace (a
# machine loaded 5× over ran it at 0.04× real time after a 3 s warm-up: ≈ 30 s).
START_TIMEOUT_S = 120.0
ROOT = Path(__file__).resolve().parents[2]


def _wait_for_steps(sim, seconds: float) -> None:
    """Until the FC's clock has passed ``seconds`` of simulated time."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (sim.stats.exists() and sim.read_stats()["sim_time_us"] >= seconds * 1e6):
        assert time.monotonic() < deadline, "the lockstep run did not start"
        time.sleep(0.2)


@fault(
    "ams-plant killed in lockstep by SIGINT, SIGTERM or SIGKILL (a crash)",
    "failed_safe",
    "truth.npy loads and reaches within 1 s of the last step the FC saw; the FC keeps serving",
    data_lost="≤ 1 s of truth rows (the crash); none on SIGINT/SIGTERM",
)
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_a_killed_plant_keeps_its_truth_log(tmp_path: Path, sig: signal.Signals) -> None:
    with sitl(tmp_path) as sim:
        _wait_for_steps(sim, 1.0)
        sim.plant.send_signal(sig)
        sim.plant.wait(timeout=10)
        time.sleep(1.5)  # the FC rewrites its stats every wall second
        fc_time_s = sim.read_stats()["sim_time_us"] * 1e-6
        assert sim.fc.poll() is None  # the FC outlives its plant
    log = np.load(tmp_path / "truth.npy")  # a crash must leave a loadable file
    last_s = float(log["t_us"][-1]) * 1e-6
    assert fc_time_s - last_s <= MAX_LOSS_S, (fc_time_s, last_s)
    assert np.all(np.diff(log["t_us"]) == 1000)  # no hole, no torn row


@fault(
    "ams-fc killed in lockstep by SIGINT, SIGTERM or SIGKILL (a crash)",
    "failed_safe",
    "the .tlog parses to its end and its last message is within 1 s of the kill; the plant "
    "stops with its clear lost-link message",
    data_lost="≤ 1 s of telemetry log (the crash); none on SIGINT/SIGTERM",
)
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_a_killed_fc_keeps_its_telemetry_log(tmp_path: Path, sig: signal.Signals) -> None:
    # The plant gives up on a silent FC after 0.5 s + one resend (default 2 s × 4).
    with sitl(tmp_path, plant_extra=["--timeout", "0.5", "--resends", "1"]) as sim:
        _wait_for_steps(sim, 1.0)
        killed_at = time.time()
        sim.fc.send_signal(sig)
        sim.fc.wait(timeout=10)
        assert sim.plant.wait(timeout=30) == 1  # lockstep lost: a safe, clear stop
    plant_out = (tmp_path / "plant_out.txt").read_text()
    assert "flight controller stopped answering" in plant_out
    tlog = mavutil.mavlink_connection(str(tmp_path / "fc.tlog"))
    stamps = []
    while (msg := tlog.recv_match()) is not None:
        stamps.append(msg._timestamp)
    assert stamps, "empty tlog"
    assert killed_at - stamps[-1] <= MAX_LOSS_S, killed_at - stamps[-1]


@fault(
    "a configuration with a bad value: plant TOML (negative mass), FC parameter file "
    "(negative gain), scenario TOML (negative period)",
    "rejected",
    "each command exits 2 before flying, with a one-line error naming the field",
)
@pytest.mark.parametrize(
    ("name", "module", "flag", "text", "field"),
    [
        ("ams-plant", "sim_plant.process", "--config", "NEGATIVE_MASS", "m_b"),
        ("ams-fc", "ams_fc.mavlink_fc", "--param-file", "NAC_K_D_3 = -1.0\n", "NAC_K_D_3"),
    ],
)
def test_a_bad_value_is_refused_before_flight_naming_the_field(
    tmp_path: Path, name: str, module: str, flag: str, text: str, field: str
) -> None:
    path = tmp_path / "bad.toml"
    if text == "NEGATIVE_MASS":  # the complete default configuration, one value wrong
        default = (ROOT / "config" / "default.toml").read_text()
        text = default.replace("m_b = 2.8", "m_b = -2.8", 1)
        assert text != default
    path.write_text(text)
    run = subprocess.run(
        [*command(name, module), flag, str(path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 2, run.stdout + run.stderr
    assert field in run.stderr and "Traceback" not in run.stderr


def test_a_bad_scenario_is_refused_naming_the_field(tmp_path: Path) -> None:
    source = ROOT / "tools" / "scenarios" / "I.toml"
    bad = tmp_path / "bad.toml"
    bad.write_text(source.read_text().replace("period = 10.0", "period = -10.0"))
    run = subprocess.run(
        [sys.executable, "-m", "tools.sitl", str(bad), "--mode", "inproc", "--out",
         str(tmp_path)], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert run.returncode == 2, run.stdout + run.stderr
    assert "period" in run.stderr and "Traceback" not in run.stderr
