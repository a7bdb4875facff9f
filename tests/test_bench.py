"""`ams-bench` smoke run: the quick sections, short runs; bench.json's schema, not timing."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from tools import bench, bench_scaling


def test_quick_sections_write_the_schema(tmp_path, capsys):
    out = tmp_path / "bench.json"
    argv = ["--only", "dynamics,tasks,rtf", "--duration", "4", "--rounds", "1"]
    code = bench.main([*argv, "--repeat", "50", "--scenarios", "II", "--json", str(out)])
    assert code == 0
    result = json.loads(out.read_text())
    assert result["errors"] == {}
    assert {"forward_dynamics_api_us", "plant_step_us"} <= set(result["dynamics"])
    tasks = result["tasks"]["tasks"]
    assert {"estimator", "inner", "outer", "mixer"} <= set(tasks)
    for t in tasks.values():
        assert t["runs"] > 0 and t["cpu_mean_us"] > 0.0
        assert t["cpu_us_per_sim_s"] == pytest.approx(t["cpu_mean_us"] * t["rate_hz"])
    rtf = result["rtf"]["II"]
    assert rtf["sim_time_s"] == 4.0
    for mode in ("inproc", "mavlink"):
        assert len(rtf[mode]["rounds"]) == 1 and rtf[mode]["best"] > 0.0
    assert rtf["inproc"]["cpu_s_per_sim_s"]["inproc"] > 0.0
    assert {"fc", "plant", "ground"} <= set(rtf["mavlink"]["cpu_s_per_sim_s"])
    assert [t["what"] for t in result["targets"]] == [
        "forward_dynamics µs", "plant step µs", "mixer task µs per run", "RTF II in process",
        "RTF II MAVLink",
    ]  # fmt: skip
    assert all(isinstance(t["met"], bool) for t in result["targets"])
    assert "RTF II mavlink" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [["--only", "nope"], ["--skip", "dynamics,tasks,rtf,rotorpy,realtime"], ["--rounds", "0"],
     ["--duration", "-1"], ["--scenarios", "nope"]],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(argv)
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("ams-bench: error:")


def test_scaling_tables_run_short():
    """The scaling measurements' code paths (docs/performance.md), with seconds, not minutes."""
    memory = bench_scaling.measure_memory("II", duration=3.5, every_s=1.0, wind=0.0)
    for name in ("full_log", "thinned_log"):
        samples = memory[name]["rss_mb"]
        assert [round(t) for t, _ in samples] == [0, 1, 2, 3]  # every simulated second
        assert all(rss > 0.0 for _, rss in samples)
    line = bench_scaling.measure_duration("II", [3.5, 4.0], rounds=1)
    assert len(line["wall_s"]) == 2 and line["max_relative_residual"] >= 0.0


def test_realtime_section_reports_what_measure_returns(monkeypatch):
    """The wiring to tools.bench_realtime.measure (its own branch): a stand-in module."""
    calls = []

    def measure(duration_s: float) -> dict:
        calls.append(duration_s)
        return {"deadline_misses": 0, "p99_jitter_us": 12.0, "max_late_us": 90.0}

    monkeypatch.setitem(sys.modules, "tools.bench_realtime", types.SimpleNamespace(measure=measure))
    result = bench.run_bench(bench.BenchConfig(sections=("realtime",), duration=0.5))
    assert calls == [0.5] and result["errors"] == {}
    assert result["realtime"]["p99_jitter_us"] == 12.0
    assert "realtime max_late_us" in bench.format_table(result)

    monkeypatch.setitem(
        sys.modules, "tools.bench_realtime", types.SimpleNamespace(measure=lambda d: {})
    )
    result = bench.run_bench(bench.BenchConfig(sections=("realtime",), duration=0.5))
    assert "no ['deadline_misses', 'max_late_us', 'p99_jitter_us']" in result["errors"]["realtime"]


def test_rotorpy_ratios_are_targets_of_their_own():
    results = {"rotorpy": {"rtf_ratio_inproc_over_rotorpy": 50.0,
                           "rtf_ratio_mavlink_over_rotorpy": 10.0}}  # fmt: skip
    got = {t.what: t.met for t in bench.targets(results)}
    assert got == {"RTF in process / RotorPy's": True, "RTF MAVLink / RotorPy's": False}


def test_rotorpy_section_divides_the_real_time_factors(monkeypatch):
    monkeypatch.setattr(bench, "_inproc", lambda spec: (8.0, {"inproc": 0.1}))
    monkeypatch.setattr(bench, "_mavlink", lambda spec: (2.0, {"fc": 0.3, "plant": 0.2}))
    run = types.SimpleNamespace(wall_time_s=20.0, physics_hz=1000.0, version="3.0")
    monkeypatch.setattr(bench, "fly_rotorpy", lambda sim: run)
    r = bench._rotorpy(bench.BenchConfig(duration=10.0, rounds=2))
    assert r["rotorpy_real_time_factor"] == 0.5
    assert r["rtf_ratio_inproc_over_rotorpy"] == 16.0
    assert r["rtf_ratio_mavlink_over_rotorpy"] == 4.0
    assert r["mavlink"]["cpu_s_per_sim_s"] == {"fc": 0.3, "plant": 0.2}


def test_the_equivalence_report_measures_the_largest_differences() -> None:
    """``tools.equivalence.compare``: trajectory columns [t, q₀…q₇, …] of two runs."""
    from tools.equivalence import compare
    from tools.scenario import CELLS

    class Log:
        def __init__(self, series):
            self.series = series

        def time_series(self):
            return self.series

    a = np.zeros((5, 19))
    b = a.copy()
    b[3, 1] = 2e-3  # X 2 mm off at one step
    b[2, 7] = np.deg2rad(0.5)  # ζ₁ 0.5° (column 1 + q index 6)
    rms_a, rms_b = dict.fromkeys(CELLS, 1.0), {**dict.fromkeys(CELLS, 1.0), "zeta1": 1.05}
    d = compare(({"rms": rms_a}, Log(a)), ({"rms": rms_b}, Log(b)))
    assert d["max_position_mm"] == pytest.approx(2.0)
    assert d["max_angle_deg"]["zeta1"] == pytest.approx(0.5)
    assert d["max_angle_deg"]["phi"] == 0.0
    assert d["cells_pct"]["zeta1"] == pytest.approx(5.0) and d["cells_pct"]["X"] == 0.0
