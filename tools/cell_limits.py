"""What sets a cell: one run flown again with one part made ideal, and the tilt floor.

    python -m tools.cell_limits II [--mass-error D] [--seed N] [--controller C] [--duration S]

Flies the run at `firmware` fidelity in process as configured, then with the true state
(plus the noise profile, as at `paper` fidelity) instead of the EKF's estimate, with the
exact mass (δ = 0), without motor lag (1 ms), and with all three; prints every cell of
each beside its goal. A cell that stays where it is whichever part is made ideal is set by
none of them.

The **tilt floor** of the end-effector cells (:mod:`tools.tilt_floor`) needs no flight: the
end effector's miss of a perfect controller that tilts to reject the run's disturbance.
"""

from __future__ import annotations

import dataclasses

from ams_common.cli import CliParser
from tools.goals import goals
from tools.inproc import run_inproc
from tools.metrics import cell_text
from tools.run_spec import RunSpec
from tools.scenario import CELLS, load_scenario
from tools.tilt_floor import tilt_floor

__all__ = ["ablations", "main"]


def ablations(spec: RunSpec) -> dict[str, RunSpec]:
    """The run, and the same run with each part made ideal, then all of them."""
    return {
        "as configured": spec,
        "true state": dataclasses.replace(spec, state="truth"),
        "exact mass": dataclasses.replace(spec, mass_error=0.0),
        "no motor lag": dataclasses.replace(spec, motor_lag=False),
        "all three": dataclasses.replace(spec, state="truth", mass_error=0.0, motor_lag=False),
    }


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="python -m tools.cell_limits", description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--mass-error", type=float, default=-0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=["adaptive", "baseline"], default="adaptive")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    args = p.parse_args(argv)
    spec = RunSpec(args.scenario, "firmware", args.mass_error, args.seed, args.controller,
                   args.duration)  # fmt: skip
    goal = goals(load_scenario(spec.scenario).paper, "firmware")["rms"]
    print(f"{spec.label}: RMS (m, deg) with one part made ideal")
    print(f"{'run':14s} " + " ".join(f"{c:>8s}" for c in CELLS) + "  outcome")
    print(f"{'goal':14s} " + " ".join(cell_text(goal.get(c), 8) for c in CELLS))
    for name, run in ablations(spec).items():
        m, _ = run_inproc(run)
        print(f"{name:14s} " + " ".join(cell_text(m["rms"][c], 8) for c in CELLS) +
              f"  {m['outcome']}", flush=True)  # fmt: skip
    floor = tilt_floor(spec)
    print(f"{'tilt floor':14s} " + " ".join(cell_text(floor.get(c), 8) if c in floor else f"{'':8s}"
                                             for c in CELLS))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
