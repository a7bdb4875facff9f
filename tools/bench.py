"""`ams-bench`: the performance figures of issue 6, in one run on one machine.

    ams-bench [--only SECTION,…] [--skip SECTION,…] [--duration S] [--rounds N]
              [--repeat N] [--scenarios I,II] [--json FILE]

Sections (all by default):

* ``dynamics``: µs per ``forward_dynamics`` call and per 1 ms physics step
  (:mod:`tools.bench_dynamics`);
* ``tasks``: each firmware task's runs, mean CPU time per run and CPU time per simulated
  second, from the scheduler's own counters over an in-process run of the first scenario;
* ``rtf``: the real-time factor of each scenario (``--scenarios``) at ``firmware``
  fidelity, in process and as three processes over MAVLink lockstep (best of ``--rounds``;
  the MAVLink figure is the lockstep exchange's, from the FC's first answer to the end,
  without starting the three processes), each with the CPU seconds per simulated second of
  every process of that round (start-up included);
* ``rotorpy``: the same simulated duration flown by RotorPy at the same 1 kHz physics rate,
  by ams in process and by ams over MAVLink lockstep (``firmware`` fidelity), and the
  ratios of ams's real-time factors to RotorPy's (they carry across machines);
* ``realtime``: the scheduler in real-time mode — deadline misses and start jitter
  (``tools.bench_realtime.measure``).

``--duration`` sets the simulated seconds of every run (default: the scenario's for
``rtf``, 10 s for the others), so a smoke run takes seconds. Writes ``bench.json`` and
prints a table with each target and whether it is met. Exit status 1 if a section failed
(the others still run and are written); a missed target is a result, not a failure.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import import_module
from pathlib import Path

from ams_common.cli import CliParser
from tools import bench_dynamics
from tools.bench_rotorpy import fly_rotorpy
from tools.inproc import run_inproc
from tools.interrupts import sigterm_as_interrupt
from tools.run_spec import RunSpec
from tools.scenario import load_scenario
from tools.sitl_mavlink import run_mavlink

__all__ = ["SECTIONS", "BenchConfig", "main", "run_bench"]

SECTIONS = ("dynamics", "tasks", "rtf", "rotorpy", "realtime")
_DEFAULT_DURATION_S = 10.0  # tasks, rotorpy and realtime, unless --duration
_FIDELITY = "firmware"  # issue 6 times the flight as it really runs: rotors, sensors, EKF
_MASS_ERROR = -0.2
_REALTIME_KEYS = ("deadline_misses", "p99_jitter_us", "max_late_us")
PLANT_STEP_TARGET_US = 15.0  # issue 14: one 1 ms physics step, sensors included


@dataclass(frozen=True)
class BenchConfig:
    sections: tuple[str, ...] = SECTIONS
    duration: float | None = None  # simulated s of every run; None: each section's default
    rounds: int = 3  # whole runs timed per figure (rtf, rotorpy): the best is reported
    repeat: int = 4000  # calls per timed round of the dynamics micro-benchmarks
    scenarios: tuple[str, ...] = ("I", "II")

    def sim_seconds(self) -> float:
        return self.duration if self.duration is not None else _DEFAULT_DURATION_S


@dataclass(frozen=True)
class Target:
    """A figure of issue 6 against its target: ``value <= limit`` or ``value >= limit``."""

    what: str
    value: float
    limit: float
    at_most: bool

    @property
    def met(self) -> bool:
        return self.value <= self.limit if self.at_most else self.value >= self.limit


def _dynamics(cfg: BenchConfig) -> dict:
    return bench_dynamics.run(cfg.repeat)


def _tasks(cfg: BenchConfig) -> dict:
    name = cfg.scenarios[0]
    m, _ = run_inproc(RunSpec(name, _FIDELITY, _MASS_ERROR, duration=cfg.sim_seconds()))
    sim = m["sim_time_s"]
    tasks = {
        name: {
            "runs": runs,
            "rate_hz": runs / sim,
            "cpu_mean_us": m["task_cpu_us"][name],
            "cpu_us_per_sim_s": m["task_cpu_us"][name] * runs / sim,
        }
        for name, runs in m["task_runs"].items()
    }
    cpu_s = sum(t["cpu_us_per_sim_s"] for t in tasks.values()) * sim * 1e-6
    return {
        "scenario": name, "sim_time_s": sim, "wall_time_s": m["wall_time_s"], "tasks": tasks,
        "firmware_share_of_wall": cpu_s / m["wall_time_s"],  # the rest: plant, scoring, glue
    }  # fmt: skip


def _inproc(spec: RunSpec) -> tuple[float, dict[str, float]]:
    """(RTF, CPU s per simulated s of this process) of one in-process run."""
    cpu = time.process_time()
    m = run_inproc(spec)[0]
    return m["real_time_factor"], {"inproc": (time.process_time() - cpu) / m["sim_time_s"]}


def _mavlink(spec: RunSpec) -> tuple[float, dict[str, float]]:
    """(RTF, CPU s per simulated s of each process: fc, plant, ground) of one lockstep run.

    The RTF is the exchange's (``lockstep_real_time_factor``: from the FC's first answer
    on), as PX4 quotes its lockstep speed; the CPU figures include each process's start."""
    with tempfile.TemporaryDirectory(prefix="ams-bench-") as tmp:
        m = run_mavlink(spec, Path(tmp))[0]
    return m["lockstep_real_time_factor"], m["cpu_s_per_sim_s"]


def _best_of(rounds: int, fly: Callable[[], tuple[float, dict[str, float]]]) -> dict:
    """``rounds`` runs; the best real-time factor is the least disturbed by the machine.
    ``cpu_s_per_sim_s`` is that round's: what the wall clock would be on idle cores."""
    runs = [fly() for _ in range(rounds)]
    best = max(range(rounds), key=lambda i: runs[i][0])
    return {"best": runs[best][0], "rounds": [r for r, _ in runs], "cpu_s_per_sim_s": runs[best][1]}


def _rtf(cfg: BenchConfig) -> dict:
    result: dict = {}
    for name in cfg.scenarios:
        spec = RunSpec(name, _FIDELITY, _MASS_ERROR, duration=cfg.duration)
        result[name] = {
            "sim_time_s": cfg.duration or load_scenario(name).duration,
            "inproc": _best_of(cfg.rounds, lambda s=spec: _inproc(s)),
            "mavlink": _best_of(cfg.rounds, lambda s=spec: _mavlink(s)),
        }
    return result


def _rotorpy(cfg: BenchConfig) -> dict:
    """RotorPy and ams over the same simulated seconds at 1 kHz, in one run: the ratios of
    the real-time factors stand across machines (issue 14: ≥ 44× in process, ≥ 13× over
    MAVLink lockstep)."""
    sim = cfg.sim_seconds()
    spec = RunSpec("I", _FIDELITY, _MASS_ERROR, duration=sim)
    inproc = _best_of(cfg.rounds, lambda: _inproc(spec))
    mavlink = _best_of(cfg.rounds, lambda: _mavlink(spec))
    runs = [fly_rotorpy(sim) for _ in range(cfg.rounds)]
    rotorpy = min(r.wall_time_s for r in runs)
    rotorpy_rtf = sim / rotorpy
    return {
        "sim_time_s": sim, "physics_hz": runs[0].physics_hz, "rotorpy_version": runs[0].version,
        "rotorpy_wall_s": rotorpy, "rotorpy_real_time_factor": rotorpy_rtf,
        "ams_real_time_factor": inproc["best"], "ams_mavlink_real_time_factor": mavlink["best"],
        "inproc": inproc, "mavlink": mavlink,
        "rtf_ratio_inproc_over_rotorpy": inproc["best"] / rotorpy_rtf,
        "rtf_ratio_mavlink_over_rotorpy": mavlink["best"] / rotorpy_rtf,
    }  # fmt: skip


def _realtime(cfg: BenchConfig) -> dict:
    try:
        module = import_module("tools.bench_realtime")
    except ModuleNotFoundError as err:
        if err.name != "tools.bench_realtime":
            raise
        raise RuntimeError("tools.bench_realtime not available") from None
    figures = module.measure(cfg.sim_seconds())
    missing = set(_REALTIME_KEYS) - set(figures)
    if missing:
        raise RuntimeError(f"tools.bench_realtime.measure: no {sorted(missing)} in its result")
    return dict(figures)


_RUNNERS: dict[str, Callable[[BenchConfig], dict]] = {
    "dynamics": _dynamics, "tasks": _tasks, "rtf": _rtf, "rotorpy": _rotorpy,
    "realtime": _realtime,
}  # fmt: skip


#: The mixer's cost per run (the mix call and the task around it), a benchmark target: it
#: was a timed test, which a loaded machine failed (25.9 µs measured under a load of 10).
MIXER_TARGET_US = 15.0


def targets(results: dict) -> list[Target]:
    """Issue 6's targets among the figures measured."""
    found = []
    if "dynamics" in results:
        us = results["dynamics"]["forward_dynamics_api_us"]
        limit = bench_dynamics.TARGETS_US["forward_dynamics_api_us"]
        found.append(Target("forward_dynamics µs", us, limit, at_most=True))
        step = results["dynamics"]["plant_step_us"]
        found.append(Target("plant step µs", step, PLANT_STEP_TARGET_US, at_most=True))
    if "mixer" in results.get("tasks", {}).get("tasks", {}):  # docs/mixer_baseline.md
        us = results["tasks"]["tasks"]["mixer"]["cpu_mean_us"]
        found.append(Target("mixer task µs per run", us, MIXER_TARGET_US, at_most=True))
    for name, r in results.get("rtf", {}).items():
        found.append(Target(f"RTF {name} in process", r["inproc"]["best"], 20.0, at_most=False))
        found.append(Target(f"RTF {name} MAVLink", r["mavlink"]["best"], 6.0, at_most=False))
    if "rotorpy" in results:
        r = results["rotorpy"]
        inproc, mavlink = r["rtf_ratio_inproc_over_rotorpy"], r["rtf_ratio_mavlink_over_rotorpy"]
        found.append(Target("RTF in process / RotorPy's", inproc, 44.0, at_most=False))
        found.append(Target("RTF MAVLink / RotorPy's", mavlink, 13.0, at_most=False))
    return found


def _machine() -> dict:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {
        "platform": platform.platform(), "python": platform.python_version(),
        "cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "commit": commit,
    }  # fmt: skip


def run_bench(cfg: BenchConfig, log: Callable[[str], None] = lambda _: None) -> dict:
    """Every selected section; a section that fails is recorded under ``errors``."""
    results: dict = {"machine": _machine(), "config": asdict(cfg), "errors": {}}
    for section in cfg.sections:
        log(f"ams-bench: {section} …")
        start = time.perf_counter()
        try:
            results[section] = _RUNNERS[section](cfg)
        except (ImportError, RuntimeError, ValueError, FloatingPointError) as err:
            results["errors"][section] = f"{type(err).__name__}: {err}"
        log(f"ams-bench: {section} done in {time.perf_counter() - start:.1f} s")
    results["machine"]["load_average_end"] = os.getloadavg()
    results["targets"] = [{**asdict(t), "met": t.met} for t in targets(results)]
    return results


def format_table(results: dict) -> str:
    rows: list[tuple[str, str, str]] = []  # (what, value, unit)
    for name, us in results.get("dynamics", {}).items():
        rows.append((name, f"{us:.2f}", "µs"))
    for name, t in results.get("tasks", {}).get("tasks", {}).items():
        per_s = f"µs/run, {t['cpu_us_per_sim_s'] / 1e3:.1f} ms CPU per simulated s"
        rows.append((f"task {name} ({t['rate_hz']:.0f} Hz)", f"{t['cpu_mean_us']:.1f}", per_s))
    for name, r in results.get("rtf", {}).items():
        for mode in ("inproc", "mavlink"):
            rows.append(_rtf_row(f"RTF {name} {mode} ({r['sim_time_s']:g} s)", r[mode]))
    if "rotorpy" in results:
        r = results["rotorpy"]
        flown = f"RotorPy {r['sim_time_s']:g} s at {r['physics_hz']:g} Hz"
        rows.append((flown, f"{r['rotorpy_real_time_factor']:.2f}", "× real time"))
        for mode in ("inproc", "mavlink"):
            rows.append(_rtf_row(f"ams {mode}, the same {r['sim_time_s']:g} s", r[mode]))
            ratio = r[f"rtf_ratio_{mode}_over_rotorpy"]
            rows.append((f"ams {mode} RTF / RotorPy's", f"{ratio:.1f}", ""))
    realtime = results.get("realtime", {})
    for key in _REALTIME_KEYS:  # bench.json keeps whatever else measure() reports
        if key in realtime:
            rows.append((f"realtime {key}", f"{realtime[key]:g}", ""))
    lines = [f"{'what':40s} {'value':>10s}  unit"] + [f"{w:40s} {v:>10s}  {u}" for w, v, u in rows]
    if results.get("targets"):
        lines += ["", f"{'target':40s} {'value':>10s}  {'limit':>8s}  met"]
        for t in results["targets"]:
            op = "≤" if t["at_most"] else "≥"
            verdict = "PASS" if t["met"] else "FAIL"
            lines.append(f"{t['what']:40s} {t['value']:10.2f}  {op}{t['limit']:7g}  {verdict}")
    for section, why in results["errors"].items():
        lines.append(f"{section}: FAILED — {why}")
    machine = results["machine"]
    lines.append(
        f"\n{machine['platform']}, Python {machine['python']}, {machine['cpu_count']} CPUs, "
        f"load average {machine['load_average'][0]:.2f} → {machine['load_average_end'][0]:.2f}"
    )
    return "\n".join(lines)


def _rtf_row(what: str, figure: dict) -> tuple[str, str, str]:
    rounds = ", ".join(f"{x:.1f}" for x in figure["rounds"])
    cpu = ", ".join(f"{k} {v:.3f}" for k, v in figure["cpu_s_per_sim_s"].items() if v is not None)
    return what, f"{figure['best']:.1f}", f"× (rounds {rounds}; CPU s per sim s: {cpu})"


def _names(text: str, known: tuple[str, ...], flag: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise ValueError(f"{flag}: unknown {unknown or text!r} (known: {', '.join(known)})")
    return names


def _parse(argv: list[str] | None) -> tuple[BenchConfig, Path]:
    p = CliParser(prog="ams-bench", description=__doc__.splitlines()[0])
    p.add_argument("--only", help=f"comma-separated sections ({', '.join(SECTIONS)})")
    p.add_argument("--skip", help="comma-separated sections to leave out")
    p.add_argument("--duration", type=float, help="simulated seconds of every run")
    p.add_argument("--rounds", type=int, default=3, help="timed runs per RTF figure (best)")
    p.add_argument("--repeat", type=int, default=4000, help="calls per dynamics timing round")
    p.add_argument("--scenarios", default="I,II", help="scenarios of the rtf section")
    p.add_argument("--json", default="bench.json", help="output file (default ./bench.json)")
    a = p.parse_args(argv)
    try:
        sections = _names(a.only, SECTIONS, "--only") if a.only else SECTIONS
        if a.skip:
            skipped = _names(a.skip, SECTIONS, "--skip")
            sections = tuple(s for s in sections if s not in skipped)
        if not sections:
            raise ValueError("--only/--skip: no section left to run")
        if a.duration is not None and not 0.0 < a.duration <= 3600.0:
            raise ValueError("--duration: must be in (0, 3600] s")
        if a.rounds < 1:
            raise ValueError("--rounds: must be at least 1")
        if a.repeat < 4:
            raise ValueError("--repeat: must be at least 4")
        scenarios = tuple(s.strip() for s in a.scenarios.split(",") if s.strip())
        for name in scenarios:
            load_scenario(name)
    except ValueError as err:
        p.error(str(err))
    return BenchConfig(sections, a.duration, a.rounds, a.repeat, scenarios), Path(a.json)


def main(argv: list[str] | None = None) -> int:
    cfg, out = _parse(argv)
    try:
        with sigterm_as_interrupt():
            results = run_bench(cfg, log=lambda s: print(s, file=sys.stderr, flush=True))
    except KeyboardInterrupt:  # run_mavlink has stopped its children in its finally
        print("ams-bench: interrupted", file=sys.stderr)
        return 130
    out.write_text(json.dumps(results, indent=2), encoding="utf-8")
    print(format_table(results))
    print(f"→ {out}")
    return 1 if results["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
