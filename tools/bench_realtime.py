"""Benchmark: the real-time mode — inner-loop deadline misses and start jitter.

    python -m tools.bench_realtime [--duration S] [--scenario I] [--json FILE] [--out DIR]

Flies the scenario as three processes with the plant on the wall clock (``ams-plant
--realtime``: 1 kHz physics steps paced by the clock, the latest command applied, no
lockstep) and the FC measuring every task's start against the wall clock (``ams-fc
--realtime``). Reported, per the MAVLink issue's targets:

- inner loop (500 Hz): runs, **deadline misses** (starts a whole period or more late —
  the scheduler then skips the missed periods), **p99 and max start lateness** (jitter);
  target: no miss longer than one period, p99 < 1 ms;
- the plant's own step lateness against its clock (mean, p99, max) — a plant that cannot
  keep its 1 kHz makes every FC figure late with it;
- the flight's RMS cells, to see what the jitter did to the flight.

Lateness is measured against the fastest sensor message seen (the FC's wall-clock offset
is the minimum of arrival minus stamp), so it is the jitter the link and the processes
add, not their constant latency. The machine's load enters every figure: run it alone.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from ams_common.cli import CliParser
from tools.run_spec import RunSpec
from tools.sitl_mavlink import run_mavlink

__all__ = ["measure"]

P99_TARGET_US = 1000.0


def measure(duration_s: float = 60.0, scenario: str = "I", out: Path | None = None) -> dict:
    """Fly ``duration_s`` wall seconds in real time; the figures as a dict (µs)."""
    with tempfile.TemporaryDirectory(prefix="ams-rt-") as tmp:
        run_dir = out if out is not None else Path(tmp)
        metrics, _ = run_mavlink(
            RunSpec(scenario, "firmware", -0.2, seed=0, duration=duration_s), run_dir,
            realtime=True,
        )  # fmt: skip
    rt = metrics["realtime"]
    inner = rt["tasks"]["inner"]
    misses = inner["overruns"]
    return {
        "scenario": scenario,
        "duration_s": duration_s,
        "inner_runs": inner["runs"],
        "inner_period_us": inner["period_us"],
        "deadline_misses": misses,
        "p99_jitter_us": inner["late_p99_us"],
        "max_late_us": inner["late_max_us"],
        "inner_cpu_mean_us": inner["cpu_mean_us"],
        "inner_cpu_max_us": inner["cpu_max_us"],
        "tasks": {
            name: {k: t[k] for k in ("runs", "overruns", "late_p99_us", "late_max_us")}
            for name, t in rt["tasks"].items()
        },
        "plant_step_lateness_us": rt["plant_step_lateness_us"],
        "plant_steps": rt["plant_steps"],
        "plant_answers": rt["plant_answers"],
        "rms": metrics["rms"],
        "target_met": misses == 0 and inner["late_p99_us"] < P99_TARGET_US,
    }


def _table(r: dict) -> str:
    late = r["plant_step_lateness_us"]
    rows = [
        ("inner-loop runs", f"{r['inner_runs']}", f"period {r['inner_period_us']} µs"),
        ("deadline misses (≥ 1 period late)", f"{r['deadline_misses']}", "target 0"),
        ("inner start lateness p99", f"{r['p99_jitter_us']:.0f} µs", "target < 1000 µs"),
        ("inner start lateness max", f"{r['max_late_us']:.0f} µs", ""),
        ("inner CPU mean / max", f"{r['inner_cpu_mean_us']:.0f} / {r['inner_cpu_max_us']:.0f} µs",
         ""),
        ("plant step lateness mean / p99 / max",
         f"{late.get('mean_us', 0):.0f} / {late.get('p99_us', 0):.0f} / "
         f"{late.get('max_us', 0):.0f} µs", ""),
        ("RMS X, Z, φ, θ", f"{r['rms']['X'] * 1e3:.1f} mm, {r['rms']['Z'] * 1e3:.1f} mm, "
         f"{r['rms']['phi']:.2f}°, {r['rms']['theta']:.2f}°", ""),
        ("target met", "yes" if r["target_met"] else "no", ""),
    ]  # fmt: skip
    width = max(len(a) for a, _, _ in rows)
    return "\n".join(f"{a:<{width}}  {b:<24} {c}" for a, b, c in rows)


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="bench_realtime", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="wall = simulated seconds")
    p.add_argument("--scenario", default="I")
    p.add_argument("--json", type=Path, help="write the figures here")
    p.add_argument("--out", type=Path, help="keep the run's logs here")
    args = p.parse_args(argv)
    if not 0.0 < args.duration <= 3600.0:
        p.error(f"--duration: must be in (0, 3600] s, got {args.duration}")
    try:
        result = measure(args.duration, args.scenario, args.out)
    except (RuntimeError, ValueError) as err:
        print(f"bench_realtime: error: {err}", file=sys.stderr)
        return 1
    print(_table(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
