"""Scaling measurements of issue 6 (docs/performance.md, "Scaling"): markdown tables.

    python -m tools.bench_scaling duration [--durations 10,20,40,80] [--rounds 2]
    python -m tools.bench_scaling workers [--workers 1,2] [--runs 8] [--duration 10]
    python -m tools.bench_scaling memory [--duration 600] [--every 30] [--wind 0]

* ``duration``: wall time of in-process runs against their simulated duration, a linear
  fit (the cost per simulated second and the fixed cost) and how far each point is off it;
* ``workers``: campaign throughput (runs per minute, pool start-up included) against the
  number of local worker processes;
* ``memory``: the process's resident set (Linux ``/proc/self/statm``) sampled every
  ``--every`` simulated seconds of one long run, twice: with the scoring log as a scored
  run keeps it (every step: it grows with the run by design), and with the log thinned to
  one sample per second, so that what the firmware and the plant hold shows alone.

All in process, ``firmware`` fidelity, δ = −0.2, scenario ``--scenario`` (default I).
"""

from __future__ import annotations

import json
import os
import resource
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ams_common.cli import CliParser
from sim_plant.config import PlantConfig
from tools.campaign import CampaignConfig, run_campaign
from tools.inproc import run_inproc
from tools.metrics import ErrorLog
from tools.run_spec import RunSpec
from tools.scenario import load_scenario

__all__ = ["measure_duration", "measure_memory", "measure_workers"]

_MASS_ERROR = -0.2
_PAGE_MB = resource.getpagesize() / 2**20


def _rss_mb() -> float:
    with open("/proc/self/statm", encoding="ascii") as f:
        return int(f.read().split()[1]) * _PAGE_MB


def measure_duration(scenario: str, durations: list[float], rounds: int) -> dict:
    """Best-of-``rounds`` loop wall time per duration and its least-squares line."""
    run_inproc(RunSpec(scenario, duration=durations[0]))  # caches loaded, untimed
    walls = []
    for d in durations:
        best = min(
            run_inproc(RunSpec(scenario, mass_error=_MASS_ERROR, duration=d))[0]["wall_time_s"]
            for _ in range(rounds)
        )
        walls.append(best)
    slope, intercept = np.polyfit(durations, walls, 1)
    fit = slope * np.array(durations) + intercept
    return {
        "durations_s": durations, "wall_s": walls, "slope_wall_s_per_sim_s": float(slope),
        "intercept_s": float(intercept),
        "max_relative_residual": float(np.max(np.abs(np.array(walls) - fit) / fit)),
    }  # fmt: skip


def measure_workers(scenario: str, workers: list[int], runs: int, duration: float) -> dict:
    """Runs per minute of an ``runs``-run campaign, a fresh one per entry of ``workers``.

    ``busy`` is the runs' own wall time over ``workers`` × the campaign's: how much of the
    time the workers spent flying (the campaign's overhead is the rest). On a machine
    shared with other users the runs themselves slow down (``mean_run_wall_s``), and the
    load average says by how much the cores were asked for.
    """
    config = CampaignConfig(scenario, seed=1, duration=duration)
    rows = []
    for k in workers:
        load = os.getloadavg()[0]
        with tempfile.TemporaryDirectory(prefix="ams-scaling-") as tmp:
            start = time.perf_counter()
            store = run_campaign(config, runs, Path(tmp), workers=k)
            wall = time.perf_counter() - start
        flown = [r["metrics"]["wall_time_s"] for r in store.records.values() if "metrics" in r]
        rows.append({
            "workers": k, "wall_s": wall, "runs_per_min": 60.0 * runs / wall,
            "mean_run_wall_s": float(np.mean(flown)), "busy": sum(flown) / (k * wall),
            "failed": runs - len(flown), "load_average": [load, os.getloadavg()[0]],
        })  # fmt: skip
    base = rows[0]["runs_per_min"] / rows[0]["workers"]
    for row in rows:
        row["efficiency"] = row["runs_per_min"] / (base * row["workers"])
    return {"runs": runs, "sim_time_s": duration, "rows": rows}


@dataclass
class _RssProbe(ErrorLog):
    """The runner's error log, which also samples the RSS every ``every_s`` simulated
    seconds and keeps only every ``keep_every``-th step (1: all, as a scored run)."""

    every_s: float = 30.0
    keep_every: int = 1
    rss: list[tuple[float, float]] = field(default_factory=list)
    _seen: int = 0

    def add(self, t, q, ref, euler_cmd, scored):
        if t >= len(self.rss) * self.every_s:
            self.rss.append((t, _rss_mb()))
        if self._seen % self.keep_every == 0:
            super().add(t, q, ref, euler_cmd, scored)
        self._seen += 1


def measure_memory(scenario: str, duration: float, every_s: float, wind: float) -> dict:
    result: dict = {"sim_time_s": duration, "wind_scale": wind, "every_s": every_s}
    vehicle = PlantConfig().vehicle
    spec = RunSpec(scenario, mass_error=_MASS_ERROR, duration=duration, wind_scale=wind)
    # Thinned first: memory freed by a run stays in the allocator, and would hide it.
    for name, keep in (("thinned_log", 1000), ("full_log", 1)):
        probe = _RssProbe(vehicle, every_s=every_s, keep_every=keep)
        metrics, _ = run_inproc(spec, log=probe)
        result[name] = {"rss_mb": probe.rss, "rss_after_scoring_mb": _rss_mb(),
                        "wall_time_s": metrics["wall_time_s"]}  # fmt: skip
    return result


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",")]


def _table(kind: str, r: dict) -> str:
    if kind == "duration":
        lines = ["| simulated s | wall s (best) | wall ms per sim s | off the line |",
                 "|---:|---:|---:|---:|"]  # fmt: skip
        for d, w in zip(r["durations_s"], r["wall_s"], strict=True):
            fit = r["slope_wall_s_per_sim_s"] * d + r["intercept_s"]
            lines.append(
                f"| {d:g} | {w:.2f} | {1e3 * w / d:.1f} | {100 * (w - fit) / fit:+.1f} % |"
            )
        lines.append(f"\nfit: wall = {1e3 * r['slope_wall_s_per_sim_s']:.1f} ms × T + "
                     f"{r['intercept_s']:.2f} s")  # fmt: skip
    elif kind == "workers":
        lines = ["| workers | wall s | runs/min | efficiency | s per run | busy | load | failed |",
                 "|---:|---:|---:|---:|---:|---:|---|---:|"]  # fmt: skip
        for w in r["rows"]:
            load = "{:.1f} → {:.1f}".format(*w["load_average"])
            lines.append(f"| {w['workers']} | {w['wall_s']:.1f} | {w['runs_per_min']:.1f} | "
                         f"{w['efficiency']:.2f} | {w['mean_run_wall_s']:.2f} | {w['busy']:.2f} | "
                         f"{load} | {w['failed']} |")  # fmt: skip
    else:
        full, thin = r["full_log"]["rss_mb"], r["thinned_log"]["rss_mb"]
        lines = ["| simulated s | RSS MB, full log | RSS MB, log thinned to 1 Hz |",
                 "|---:|---:|---:|"]  # fmt: skip
        for (t, a), (_, b) in zip(full, thin, strict=True):
            lines.append(f"| {t:.0f} | {a:.1f} | {b:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="bench_scaling", description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["duration", "workers", "memory"])
    p.add_argument("--scenario", default="I")
    p.add_argument("--durations", default="10,20,40,80", help="duration: simulated seconds")
    p.add_argument("--rounds", type=int, default=2, help="duration: runs per point (best)")
    p.add_argument("--workers", default="1,2", help="workers: worker counts")
    p.add_argument("--runs", type=int, default=8, help="workers: runs per campaign")
    p.add_argument("--duration", type=float, help="workers: 10 s per run; memory: 600 s")
    p.add_argument("--every", type=float, default=30.0, help="memory: sampling, simulated s")
    p.add_argument("--wind", type=float, default=0.0, help="memory: disturbance level")
    p.add_argument("--json", help="also write the figures to this file")
    a = p.parse_args(argv)
    try:
        load_scenario(a.scenario)
        if a.kind == "duration":
            r = measure_duration(a.scenario, _floats(a.durations), a.rounds)
        elif a.kind == "workers":
            workers = [int(x) for x in a.workers.split(",")]
            r = measure_workers(a.scenario, workers, a.runs, a.duration or 10.0)
        else:
            r = measure_memory(a.scenario, a.duration or 600.0, a.every, a.wind)
    except ValueError as err:
        print(f"bench_scaling: {err}", file=sys.stderr)
        return 2
    print(_table(a.kind, r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
