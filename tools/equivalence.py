"""Is the MAVLink flight the in-process flight? Measured against the flight's own sensitivity.

    python -m tools.equivalence [I] [--duration S] [--perturbations N] [--json PATH]

Flies one run (scenario I, `firmware` fidelity, seed 0, δ −0.2 by default) three ways:

* in process (``ams-sitl --mode inproc``);
* as three processes over MAVLink lockstep (``--mode mavlink``);
* in process again with the disturbance scaled by 1 + k·2⁻²⁴ (k = 1 … N): a change of the
  size of one float32 rounding, which is what the wire does to every value it carries
  (HIL_SENSOR, ATT_POS_MOCAP, ARM_ENC, HIL_ACTUATOR_CONTROLS and the setpoints are float32).

and prints, for each against the first, the largest difference of the trajectory (position
mm, angles °) and of each RMS cell (%).

Why the third: the flight is deterministic (a perturbation of 1e-12 changes nothing that
prints), but the 12-bit joint encoders quantize at 0.088°. Two flights that differ by one
float32 rounding read a different encoder step as soon as a joint angle sits within that
difference of a step edge; the joint loop answers the step, and from then on the two
flights have different quantization noise. So an in-process flight and a flight over the
float32 wire cannot agree better than the in-process flight agrees with itself perturbed
by a float32 rounding: that envelope is the yardstick of "the same flight", not a fixed
0.1° (docs/fc_process.md, "In process and over MAVLink").
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from ams_common.cli import CliParser, write_json_atomic
from tools.inproc import run_inproc
from tools.run_spec import RunSpec
from tools.scenario import CELLS
from tools.sitl_mavlink import run_mavlink

__all__ = ["FLOAT32_STEP", "compare", "main"]

FLOAT32_STEP = 2.0**-24  # half a float32 ulp at 1: the relative size of one rounding


def compare(reference: tuple[dict, object], other: tuple[dict, object]) -> dict:
    """The largest trajectory difference (position mm, angles °) and each cell's (%)."""
    (m_a, log_a), (m_b, log_b) = reference, other
    a, b = log_a.time_series(), log_b.time_series()
    n = min(len(a), len(b))
    dq = np.abs(a[:n, 1:9] - b[:n, 1:9]).max(axis=0)
    return {
        "max_position_mm": float(dq[0:3].max() * 1e3),
        "max_angle_deg": {
            name: float(np.rad2deg(d))
            for name, d in zip(("phi", "theta", "psi", "zeta1", "zeta2"), dq[3:8], strict=True)
        },
        "cells_pct": {c: 100.0 * (m_b["rms"][c] - m_a["rms"][c]) / m_a["rms"][c] for c in CELLS},
    }


def _row(name: str, d: dict) -> str:
    angles = " ".join(f"{v:6.3f}" for v in d["max_angle_deg"].values())
    cells = " ".join(f"{v:+6.1f}" for v in d["cells_pct"].values())
    return f"{name:28s} {d['max_position_mm']:7.3f}  {angles}   {cells}"


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="python -m tools.equivalence", description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="I")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--mass-error", type=float, default=-0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--perturbations", type=int, default=3, help="N float32-sized perturbations")
    p.add_argument("--json", type=Path, help="write the comparison here")
    args = p.parse_args(argv)
    spec = RunSpec(args.scenario, mass_error=args.mass_error, seed=args.seed,
                   duration=args.duration)  # fmt: skip
    reference = run_inproc(spec)
    with tempfile.TemporaryDirectory() as out:
        result = {"over MAVLink": compare(reference, run_mavlink(spec, Path(out)))}
    for k in range(1, args.perturbations + 1):
        perturbed = dataclasses.replace(spec, wind_scale=1.0 + k * FLOAT32_STEP)
        result[f"in process, wind x(1+{k}*2^-24)"] = compare(reference, run_inproc(perturbed))
    print(f"{spec.label}, {reference[0]['sim_time_s']:g} s: differences from the in-process run")
    print(f"{'':28s} {'pos mm':>7s}  {'φ°':>6s} {'θ°':>6s} {'ψ°':>6s} {'ζ₁°':>6s} {'ζ₂°':>6s}   "
          + " ".join(f"{c:>6s}" for c in CELLS) + "  (cells %)")  # fmt: skip
    for name, d in result.items():
        print(_row(name, d))
    if args.json is not None:
        write_json_atomic(args.json, {"spec": spec.label, "differences": result})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
