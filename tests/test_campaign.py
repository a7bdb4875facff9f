"""`ams-campaign`: reproducible sampling, resume after SIGINT/SIGTERM with no run lost or
repeated, the worker processes stopped, the Dask engine on a LocalCluster, the report."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.helpers import default_sigint
from tools import campaign_engines
from tools.campaign import CampaignConfig, ParamRange, RunStore, main, run_campaign
from tools.campaign_report import summarise, write_report
from tools.scenario import CELLS, load_scenario

# Scenario II scores from 3 s: 3.5 s runs are short but scored; little wind keeps them flying.
SHORT = ["II", "--duration", "3.5", "--wind-range", "0,0.3", "--no-figures"]
CONFIG = CampaignConfig("II", seed=7, duration=3.5, wind_range=(0.0, 0.3))


def _indices(out: Path) -> list[int]:
    lines = (out / "runs.jsonl").read_text().splitlines()
    return [json.loads(line)["index"] for line in lines]


def test_a_run_is_a_pure_function_of_seed_and_index():
    config = CampaignConfig(
        "II", seed=3, mass_error_range=(-0.1, 0.3), wind_range=(0.5, 2.0),
        params=(ParamRange("NAC_K_D_3", 0.05, 0.2), ParamRange("MRAC_ATTITUDE", 0, 1, True)),
    )  # fmt: skip
    a, b = config.task(5), config.task(5)
    assert a == b
    assert a.sample != config.task(6).sample
    s = a.sample
    assert -0.1 <= s["mass_error"] <= 0.3 and 0.5 <= s["wind_scale"] <= 2.0
    assert 0.05 <= s["params"]["NAC_K_D_3"] <= 0.2 and s["params"]["MRAC_ATTITUDE"] in (0, 1)
    assert a.spec.params == tuple(s["params"].items()) and a.spec.seed == s["seed"]
    # the same inputs for another scenario (paired comparisons)
    other = CampaignConfig("I", **{k: v for k, v in vars(config).items() if k != "scenario"})
    assert other.task(5).sample == s


@pytest.mark.parametrize(
    ("how", "code", "says"),
    # SIGTERM takes SIGINT's path (tools/interrupts.py): the two cases are the two paths.
    [("SIGINT", 130, "the same command continues it"),
     ("SIGKILL a worker", 1, "a worker process died")],
)  # fmt: skip
def test_interrupted_campaign_resumes_with_no_run_lost_or_repeated(tmp_path, how, code, says):
    out, runs = tmp_path / "c", 3  # two in flight when one is recorded: one left to resume
    argv = [*SHORT, "--runs", str(runs), "--workers", "2", "--out", str(out)]
    cmd = [sys.executable, "-m", "tools.campaign", *argv]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint
    )
    try:
        # A bound against a hang, not a pace: a machine loaded 7× over took > 120 s.
        deadline = time.monotonic() + 600
        while not (out / "runs.jsonl").exists() or not _indices(out):
            assert proc.poll() is None, proc.communicate()[1]  # it exited: say why
            assert time.monotonic() < deadline, "no run recorded within 600 s"
            time.sleep(0.05)
        workers = psutil.Process(proc.pid).children(recursive=True)
        if how == "SIGKILL a worker":
            workers[-1].send_signal(signal.SIGKILL)
        else:
            proc.send_signal(getattr(signal, how))
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == code, err
    assert says in err and len(err.strip().splitlines()) == 1
    done = _indices(out)
    assert 1 <= len(done) < runs and len(set(done)) == len(done)
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, "worker processes left running"

    assert main(argv) == 0  # the same command resumes it (here called in process)
    indices = _indices(out)
    assert sorted(indices) == list(range(runs))  # none lost, none repeated
    assert indices[: len(done)] == done  # the runs recorded before were kept, not re-flown
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == runs and set(summary["rms"]) == set(CELLS)


def test_dask_local_cluster_completes_a_partial_campaign(tmp_path):
    run_campaign(CONFIG, 1, tmp_path, workers=1)  # run 0, locally
    first = (tmp_path / "runs.jsonl").read_text()
    store = run_campaign(CONFIG, 3, tmp_path, workers=2, engine="dask")
    assert sorted(store.records) == [0, 1, 2]
    assert (tmp_path / "runs.jsonl").read_text().startswith(first)
    for i, record in store.records.items():
        assert record["sample"] == CONFIG.task(i).sample
        assert "metrics" in record or "error" in record


def test_a_line_cut_short_is_dropped_and_the_run_flown_again(tmp_path):
    RunStore(tmp_path, CONFIG).add({"index": 0, "sample": {}, "error": "x"})
    with open(tmp_path / "runs.jsonl", "a") as f:
        f.write('{"index": 1, "sam')  # killed mid-write
    store = RunStore(tmp_path, CONFIG)
    assert list(store.records) == [0]
    store.add({"index": 1, "sample": {}, "error": "y"})
    assert _indices(tmp_path) == [0, 1]


def test_another_campaign_in_the_same_directory_is_refused(tmp_path, capsys):
    RunStore(tmp_path, CONFIG)
    assert main([*SHORT, "--runs", "2", "--seed", "8", "--out", str(tmp_path)]) == 1
    assert "holds another campaign" in capsys.readouterr().err


def test_percentiles_of_every_cell_and_the_report(tmp_path):
    rng = np.random.default_rng(0)
    records = [
        {"index": i, "sample": {}, "metrics": {
            "rms": {c: float(v) for c, v in zip(CELLS, rng.random(11), strict=True)},
            "max": {c: float(i) for c in CELLS}, "real_time_factor": 5.0}}
        for i in range(20)
    ] + [{"index": 20, "sample": {}, "error": "ValueError: diverged"}]  # fmt: skip
    summary = summarise(records)
    assert summary["runs"] == 21 and summary["finished"] == 20
    assert summary["failed"] == [{"index": 20, "error": "ValueError: diverged"}]
    zeta2 = [r["metrics"]["rms"]["zeta2"] for r in records[:20]]
    assert summary["rms"]["zeta2"] == {
        "p50": np.percentile(zeta2, 50), "p95": np.percentile(zeta2, 95), "max": max(zeta2),
    }  # fmt: skip
    assert summary["max"]["X"]["max"] == 19.0
    table = write_report(records, load_scenario("II"), tmp_path)
    assert "run 20 failed" in table and table.count("\n| ") == len(CELLS) + 1
    for name in ("summary.json", "summary.md", "summary.csv", "plots/rms.png", "plots/max.png"):
        assert (tmp_path / name).stat().st_size > 0


@pytest.mark.parametrize(
    "extra",
    [["--runs", "0"], ["--wind-range", "1"], ["--wind-range", "-1,1"],
     ["--mass-error-range", "0.5,0.1"], ["--param", "NOPE=1,2"], ["--param", "NAC_K_D_3"],
     ["--param", "NAC_K_D_3=-1,1"], ["--scheduler", "tcp://x:1"]],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(extra, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["II", "--runs", "2", "--out", str(tmp_path), *extra])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("ams-campaign: error:")


def test_an_unreachable_scheduler_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(campaign_engines, "_CONNECT_TIMEOUT_S", 1.0)
    argv = [*SHORT, "--runs", "1", "--out", str(tmp_path), "--engine", "dask"]
    assert main([*argv, "--scheduler", "tcp://127.0.0.1:9"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("ams-campaign: --scheduler tcp://127.0.0.1:9:") and "\n" not in err
