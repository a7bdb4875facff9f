"""How much loop delay the firmware's loops fly through, measured in flight.

    python -m tools.delay_tolerance [--scenario I] [--delays-ms 0,2,4,6,8] [--duration 8]
                                    [--set NAME=VALUE …] [--json PATH]

:mod:`tools.loop_margins` gives the inner loop's margins on a linear model, one body axis
at a time. This flies the whole stack in process (`firmware` fidelity, seed 0, δ −0.2) with
every command delayed by a FIFO of n physics steps (``run_inproc(command_delay_steps=n)``):
the delay a HIL wire or a real-time link adds to all the loops at once — the body axes,
the arm's joints and their coupling, and the adaptive laws' integrals, none of which the
per-axis model holds. One row per delay: the outcome, the X, Z, φ, θ, ζ₁, ζ₂ RMS and the
largest ratio to the first row's. ``--set`` flies other firmware parameters (a candidate
tuning; the same validation as a parameter file). docs/network_faults.md has the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from ams_common.cli import CliParser
from tools.inproc import run_inproc
from tools.run_spec import RunSpec, plant_config
from tools.scenario import load_scenario

__all__ = ["CELLS", "Row", "fly", "main"]

CELLS = ("X", "Z", "phi", "theta", "zeta1", "zeta2")
_MM = {"X", "Z"}  # printed in mm (metres in the rows)


@dataclass(frozen=True)
class Row:
    """One flight: its added delay, outcome and RMS per cell (m, °; None: not scored)."""

    delay_ms: float
    outcome: str
    rms: dict[str, float | None]
    worst_ratio: float | None = None  # the largest RMS ratio to the first row; None: not flown

    @property
    def flown(self) -> bool:
        return self.outcome == "flown"  # (run_metrics gives cells to flown runs only)


def fly(spec: RunSpec, delays_ms: list[float]) -> list[Row]:
    """One run of ``spec`` per added delay (ms, whole physics steps), in the order given."""
    dt_us = plant_config(load_scenario(spec.scenario), spec).sim.dt_us
    steps = [delay * 1e3 / dt_us for delay in delays_ms]
    for delay, n in zip(delays_ms, steps, strict=True):  # all checked before any flight
        if not (delay >= 0.0 and n == round(n)):
            raise ValueError(f"--delays-ms: {delay:g} ms is not a whole number of {dt_us} µs steps")
    flights = []
    for delay, n in zip(delays_ms, steps, strict=True):
        metrics, _ = run_inproc(spec, command_delay_steps=round(n))
        flights.append(Row(delay, metrics["outcome"], {c: metrics["rms"].get(c) for c in CELLS}))
    first = flights[0]
    return [dataclasses.replace(row, worst_ratio=_worst_ratio(row, first)) for row in flights]


def _worst_ratio(row: Row, first: Row) -> float | None:
    if not (row.flown and first.flown):
        return None
    return max(row.rms[c] / first.rms[c] for c in CELLS if first.rms[c])  # type: ignore[operator]


def _table(rows: list[Row]) -> str:
    head = "| delay | outcome | X mm | Z mm | φ ° | θ ° | ζ₁ ° | ζ₂ ° | worst ratio |"
    lines = [head, "|" + "---|" * 9]
    for row in rows:
        cells = [
            "—" if (v := row.rms[c]) is None else f"{v * 1e3 if c in _MM else v:.3g}" for c in CELLS
        ]
        worst = "—" if row.worst_ratio is None else f"{row.worst_ratio:.2f}"
        lines.append(f"| {row.delay_ms:g} ms | {row.outcome} | {' | '.join(cells)} | {worst} |")
    return "\n".join(lines)


def _assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def _delays(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ms, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="python -m tools.delay_tolerance", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="I")
    p.add_argument("--delays-ms", type=_delays, default=[0.0, 2.0, 4.0, 6.0, 8.0])
    p.add_argument("--duration", type=float, default=8.0, help="simulated s per run")
    p.add_argument("--set", type=_assignment, action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--json", type=Path, help="write the rows here")
    args = p.parse_args(argv)
    try:
        load_scenario(args.scenario)
        spec = RunSpec(
            args.scenario, "firmware", -0.2, duration=args.duration, params=tuple(args.set)
        )
        rows = fly(spec, args.delays_ms)
    except (ValueError, KeyError) as err:
        p.error(str(err).strip("'\""))
    print(_table(rows))
    if args.json is not None:
        args.json.write_text(
            json.dumps([dataclasses.asdict(r) for r in rows], indent=1), encoding="utf-8"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
