"""`ams-sitl`: fly a scenario — plant, firmware and ground script — and score it.

    ams-sitl SCENARIO [--mode mavlink|inproc] [--fidelity paper|firmware[,…]]
             [--mass-error D[,…]] [--seed N] [--controller adaptive|baseline]
             [--duration S] [--out DIR] [--realtime] [--plant-timeout S] [--jobs N]
             [--plant-link-loss P --plant-link-jitter-ms J …] [--ground-link-… ]

SCENARIO is a name from tools/scenarios (I, II, …), a TOML path, or ``all`` (I and II).
Several fidelities and mass errors may be given comma-separated; every combination is
flown, ``--jobs`` of them at once (default: one per CPU), each in a worker process: a
lockstep flight over MAVLink keeps about one core busy (its FC and plant take turns), so
on two cores ``all`` takes about half the wall time of one run at a time; the tables
still print in order (``--help`` says how the results compare). Each
run writes DIR/<run>/metrics.json (docs/conventions.md schema plus extras), figures
(positions, angles, end effector) and the time series (series.npz); the table beside the
paper's is printed.

``--mode mavlink`` (default) runs ``ams-plant``, ``ams-fc`` and ``ams-ground`` as three
processes over UDP in lockstep (:mod:`tools.sitl_mavlink`); the run directory also holds
their logs (truth, setpoints, .tlog). The `paper` fidelity always runs in process.

``--mode inproc`` flies the three parties in one process (:mod:`tools.inproc`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ams_common.cli import CliParser
from tools.goals import Outcome
from tools.inproc import run_inproc
from tools.interrupts import ctrl_c_interrupts
from tools.mass_estimate import write_mass_figure
from tools.metrics import cell_text, format_table
from tools.netem import add_fault_options, fault_from_args
from tools.plots import write_figures
from tools.pool import WorkerDiedError, run_in_workers
from tools.run_spec import RunSpec
from tools.scenario import CELLS, load_scenario, scenario_names
from tools.sitl_mavlink import NetemSpec, run_mavlink
from tools.tilt_floor import tilt_floor

__all__ = ["RunSpec", "comparison_table", "main", "run_inproc", "summary_table"]

_COMPILE_NOTE_S = 0.5  # compiling longer than this before a run is said beside its RTF


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = CliParser(prog="ams-sitl", description=__doc__.splitlines()[0])
    p.add_argument(
        "scenario", help=f"scenario name ({', '.join(scenario_names())}), a TOML path, or 'all'"
    )
    p.add_argument(
        "--mode",
        choices=["mavlink", "inproc"],
        default="mavlink",
        help="mavlink (default): ams-plant, ams-fc and ams-ground as three processes over "
        "UDP in lockstep; inproc: one process. The paper fidelity always runs in process "
        "(its generalized forces travel in no actuator message)",
    )
    p.add_argument(
        "--fidelity", help="paper, firmware, or both: paper,firmware (default firmware; all: both)"
    )
    p.add_argument(
        "--mass-error", help="δ, or several: --mass-error=-0.2,0.2 (default -0.2; all: both)"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="--mode mavlink on the wall clock: the plant paced at 1 kHz with the latest "
        "command (no lockstep), the FC measuring its tasks' lateness (metrics: realtime)",
    )
    for link in ("plant", "ground"):  # network faults (--mode mavlink): a tools.netem relay
        add_fault_options(p, f"{link}-link-", f"the {link} link (--mode mavlink)")
    p.add_argument(
        "--plant-timeout",
        type=float,
        metavar="S",
        help="lockstep: the plant's wall seconds without an answer before it resends "
        "(ams-plant --timeout; default 2): a lossy plant link recovers that fast",
    )
    p.add_argument(
        "--plant-resends",
        type=int,
        metavar="N",
        help="lockstep: resends of one HIL_SENSOR before the plant gives up (ams-plant "
        "--resends; default 3)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="runs flown at once, each in a worker process of its own (default: the CPU "
        "count; 1 with --realtime, whose flights need their cores). Tables print in the "
        "runs' order. In process the results are those of one run at a time, to the bit; "
        "over MAVLink a flight also depends on when the ground script's setpoints arrive, "
        "which the other runs' load moves: cells within a few per cent (docs/fc_process.md). "
        "--jobs 1 to watch one vehicle at a time in a ground station",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=["adaptive", "baseline"], default="adaptive")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", default="out", help="output directory (default ./out)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument(
        "--baseline",
        action=argparse.BooleanOptionalAction,
        help="also fly each firmware run with the PX4-style baseline and print the adaptive "
        "vs baseline table (default: on for 'all')",
    )
    args = p.parse_args(argv)
    every = args.scenario == "all"
    args.fidelity = args.fidelity or ("paper,firmware" if every else "firmware")
    args.mass_error = args.mass_error or ("-0.2,0.2" if every else "-0.2")
    if args.baseline is None:
        args.baseline = every and args.controller == "adaptive"
    try:
        args.fidelities = [f.strip() for f in args.fidelity.split(",")]
        bad = [f for f in args.fidelities if f not in ("paper", "firmware")]
        if bad:
            raise ValueError(f"--fidelity: unknown {bad}")
        args.mass_errors = [float(x) for x in args.mass_error.split(",")]
        if any(not -0.9 <= d <= 2.0 for d in args.mass_errors):
            raise ValueError("--mass-error: must be in [-0.9, 2]")
        args.scenarios = ["I", "II"] if args.scenario == "all" else [args.scenario]
        for name in args.scenarios:
            load_scenario(name)
        if args.duration is not None and not 0.0 < args.duration <= 3600.0:
            raise ValueError("--duration: must be in (0, 3600] s")
        if args.seed < 0:
            raise ValueError("--seed: must be non-negative")
        if args.realtime and args.mode != "mavlink":
            raise ValueError("--realtime: only with --mode mavlink (in process is lockstep)")
        if args.jobs is None:
            args.jobs = 1 if args.realtime else os.cpu_count() or 1
        if not 1 <= args.jobs <= 256:
            raise ValueError("--jobs: must be in [1, 256]")
        if args.realtime and args.jobs > 1:
            raise ValueError("--jobs: 1 with --realtime (flights on the wall clock share no cores)")
        args.netem = NetemSpec(
            fault_from_args(args, "plant_link_"), fault_from_args(args, "ground_link_"), args.seed
        )
        if args.netem.links() and args.mode != "mavlink":
            raise ValueError("--plant-link-*/--ground-link-*: only with --mode mavlink")
        if args.plant_timeout is not None and not 0.0 < args.plant_timeout <= 3600.0:
            raise ValueError("--plant-timeout: must be in (0, 3600] s")
        if args.plant_resends is not None and not 0 <= args.plant_resends <= 1000:
            raise ValueError("--plant-resends: must be in [0, 1000]")
    except ValueError as err:
        p.error(str(err))
    return args


def summary_table(results: list[dict]) -> str:
    """All runs of one scenario side by side: RMS per cell against its goal (the paper's
    cell, or max(paper, floor) at `firmware` fidelity), ``—`` for a run not flown; then how
    many runs were flown, ended in a failsafe, or lost the vehicle."""
    lines = []
    for name in dict.fromkeys(r["scenario"] for r in results):
        runs = [r for r in results if r["scenario"] == name]
        paper = runs[0]["paper_table"] or {"rms": {}}
        heads = [f"{r['fidelity'][:5]} δ{r['mass_error']:+.1f}" for r in runs]
        lines.append(f"scenario {name} — RMS errors (m, deg); ✓ at or below the run's goal")
        lines.append(f"{'cell':7s} {'paper':>8s} " + " ".join(f"{h:>13s}" for h in heads))
        for c in CELLS:
            row = f"{c:7s} {cell_text(paper['rms'].get(c), 8)} "
            for r in runs:
                has_goal = c in r["goal"]["rms"] and r["rms"][c] is not None
                mark = (" ✓" if r["meets_goal"]["rms"][c] else " ✗") if has_goal else "  "
                row += f" {cell_text(r['rms'][c], 11)}{mark}"
            lines.append(row)
        for r in runs:
            if r["outcome"] != "flown":
                outcome = Outcome.from_record(r).describe()
                lines.append(f"  {r['fidelity']} δ{r['mass_error']:+.1f}: {outcome}")
        lines.append("")
    counts = {
        kind: sum(r["outcome"] == kind for r in results) for kind in ("flown", "failsafe", "lost")
    }
    lines.append(
        f"{len(results)} runs: {counts['flown']} flown to the end, "
        f"{counts['failsafe']} ended in a failsafe, {counts['lost']} lost the vehicle"
    )
    return "\n".join(lines)


def comparison_table(pairs: list[tuple[dict, dict]]) -> str:
    """Adaptive vs baseline, RMS per cell, run by run (same scenario, δ, seed, fidelity):
    ✓ where the adaptive stack's cell is the smaller; then how many cells each run wins."""
    lines = ["adaptive vs PX4-style baseline — RMS (m, deg); ✓ where the adaptive is better"]
    heads = [f"{a['scenario']} δ{a['mass_error']:+.1f}" for a, _ in pairs]
    lines.append(f"{'cell':7s} " + " ".join(f"{h:>21s}" for h in heads))
    for c in CELLS:
        row = f"{c:7s} "
        for a, b in pairs:
            va, vb = a["rms"][c], b["rms"][c]
            mark = "  " if va is None or vb is None else (" ✓" if va < vb else " ✗")
            row += f" {cell_text(va, 9)} {cell_text(vb, 9)}{mark}"
        lines.append(row)
    wins = []
    for a, b in pairs:
        both = [c for c in CELLS if a["rms"][c] is not None and b["rms"][c] is not None]
        won = sum(a["rms"][c] < b["rms"][c] for c in both)
        wins.append(f"{a['scenario']} δ{a['mass_error']:+.1f}: {won}/{len(CELLS)}")
    lines.append("cells won by the adaptive stack: " + ", ".join(wins))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    try:
        with ctrl_c_interrupts():  # even started as a background job (SIGINT ignored)
            return _main(argv)
    except KeyboardInterrupt:  # the children are already stopped: run_mavlink's finally, or
        # with --jobs the workers terminated and their FCs and plants dying with them
        print("ams-sitl: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = _parse(argv)
    out_root = Path(args.out)
    specs = [
        RunSpec(name, fidelity, delta, args.seed, args.controller, args.duration)
        for name in args.scenarios
        for fidelity in args.fidelities
        for delta in args.mass_errors
    ]
    # The same firmware runs by the PX4-style baseline, flown after them, side by side.
    firmware = [s for s in specs if s.fidelity == "firmware"]
    baselines = [dataclasses.replace(s, controller="baseline") for s in firmware]
    runs = [*specs, *(baselines if args.baseline else [])]
    results: list[dict | None] = []

    def done(i: int, metrics: dict | None) -> None:
        results.append(metrics)
        flown = [m for m in results if m is not None]
        if i == len(specs) - 1 and len(flown) > 1:  # every run of the table is in
            table = summary_table(flown)
            print(table)
            (out_root / "summary.txt").write_text(table, encoding="utf-8")

    try:
        _fly_all(runs, args, out_root, done)
    except WorkerDiedError as err:
        print(f"ams-sitl: {err}", file=sys.stderr)
        return 1
    pairs = []
    if args.baseline:
        ran, base = results[: len(specs)], results[len(specs) :]
        adaptive = [m for s, m in zip(specs, ran, strict=True) if s.fidelity == "firmware"]
        pairs = [(a, b) for a, b in zip(adaptive, base, strict=True) if a and b]
    if pairs:
        table = comparison_table(pairs)
        print(table)
        (out_root / "adaptive_vs_baseline.txt").write_text(table, encoding="utf-8")
    return 1 if None in results else 0


def _fly_all(
    runs: list[RunSpec],
    args: argparse.Namespace,
    out_root: Path,
    done: Callable[[int, dict | None], None],
) -> None:
    """Fly ``runs``, ``args.jobs`` at a time; ``done(i, metrics)`` in the runs' order, each
    after its table is printed. One run, or ``--jobs 1``, flies in this process."""
    if args.jobs == 1 or len(runs) == 1:
        for i, spec in enumerate(runs):
            done(i, _fly(spec, args, out_root))
        return
    arrived: dict[int, tuple[int, dict | None, str, str]] = {}
    printed = 0

    def record(result: tuple[int, dict | None, str, str]) -> None:
        nonlocal printed
        arrived[result[0]] = result
        while printed in arrived:  # in the runs' order, each as soon as those before it are
            _, metrics, out, err = arrived.pop(printed)
            sys.stdout.write(out)
            sys.stdout.flush()
            sys.stderr.write(err)
            done(printed, metrics)
            printed += 1

    jobs = [(i, spec, args, out_root) for i, spec in enumerate(runs)]
    run_in_workers(_fly_captured, jobs, min(args.jobs, len(runs)), record)


def _fly_captured(
    job: tuple[int, RunSpec, argparse.Namespace, Path],
) -> tuple[int, dict | None, str, str]:
    """:func:`_fly` in a worker, its output captured for the parent to print in order."""
    i, spec, args, out_root = job
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        metrics = _fly(spec, args, out_root)
    return i, metrics, out.getvalue(), err.getvalue()


def _fly(spec: RunSpec, args: argparse.Namespace, out_root: Path) -> dict | None:
    """One run: flown, written (metrics, series, figures) and its table printed; None (and
    the reason on stderr) when the run could not be made."""
    out = out_root / spec.label
    out.mkdir(parents=True, exist_ok=True)
    progress = sys.stderr.isatty()
    try:
        if args.mode == "mavlink" and spec.fidelity == "firmware":
            metrics, log = run_mavlink(
                spec, out, progress, args.realtime, args.netem,
                args.plant_timeout, args.plant_resends,
            )  # fmt: skip
        else:
            metrics, log = run_inproc(spec, progress=progress)
    except (RuntimeError, ValueError, FloatingPointError) as err:
        print(f"ams-sitl: {spec.label}: {err}", file=sys.stderr)
        return None
    ee_missed = [c for c in ("Xe", "Ye", "Ze") if metrics["meets_goal"]["rms"].get(c) is False]
    if spec.fidelity == "firmware" and metrics["outcome"] == "flown" and ee_missed:
        # what physics leaves of those cells (tools/tilt_floor.py): the reader sees at once
        # whether the controller or the disturbance's realisation sets them
        metrics["tilt_floor"] = tilt_floor(spec)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    np.savez_compressed(out / "series.npz", series=log.time_series())
    if not args.no_figures:
        write_figures(log.time_series(), log.vehicle, out, spec.label)
        if metrics.get("adaptation") is not None:
            write_mass_figure(log.mass_trace, metrics["adaptation"], out / "mass_estimate.png",
                              spec.label)  # fmt: skip
    title = (
        f"scenario {spec.scenario}, {spec.fidelity} fidelity, {metrics['mode']}, "
        f"{spec.controller}, δ = {spec.mass_error:+.1f}, seed {spec.seed} — "
        f"real-time factor {metrics['real_time_factor']:.1f}×"
    )
    if metrics.get("compile_s", 0.0) > _COMPILE_NOTE_S:
        title += (
            f" (numba compiled the kernels for {metrics['compile_s']:.1f} s "
            "first: not counted; the next runs load them from the cache)"
        )
    print(format_table(title, metrics))
    print(f"  → {out}/metrics.json\n")
    return metrics


if __name__ == "__main__":
    raise SystemExit(main())
