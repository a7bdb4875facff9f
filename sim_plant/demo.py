"""Plant demo: the vehicle released from hover at the hover rotor speeds, the arm swinging.

    ams-plant-demo [--duration S] [--every S] [--zeta1 DEG] [--zeta2 DEG] [--disturbance]
                   [--config FILE] [--seed N]

No controller flies: the rotors hold the hover speed m g = 4 k_f ω², so the thrust carries
the weight, but the swinging arm pushes the body around and the body drifts and tilts
(open-loop). Printed at intervals: time, position, attitude, joint angles and the change of
the mechanical energy E = ½ q̇ᵀ M q̇ + U since release (thrust and rotor drag torques do
work on the vehicle, so E is not constant here; with them off it is — see the tests).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ams_common.cli import CliParser
from ams_common.typed_config import with_overrides
from sim_plant import dynamics
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig, load_config
from sim_plant.plant import Plant, PlantState


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = CliParser(prog="ams-plant-demo", description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")
    p.add_argument("--every", type=float, default=0.5, help="print interval, s (default 0.5)")
    p.add_argument("--zeta1", type=float, default=40.0, help="initial ζ₁, deg (default 40)")
    p.add_argument("--zeta2", type=float, default=-30.0, help="initial ζ₂, deg (default -30)")
    p.add_argument("--disturbance", action="store_true", help="apply scenario I's disturbance")
    p.add_argument("--config", help="plant configuration TOML (default: built-in defaults)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not (0.0 < args.duration <= 3600.0):
        p.error("--duration must be in (0, 3600] s")
    if args.every <= 0.0:
        p.error("--every must be positive")
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    try:
        config = load_config(args.config) if args.config else PlantConfig()
        config = with_overrides(
            config, {"sim.seed": args.seed, "disturbance.enabled": args.disturbance}
        )
    except (OSError, ValueError) as err:
        print(f"ams-plant-demo: {err}", file=sys.stderr)
        return 2
    plant = Plant(config)
    vehicle = config.vehicle
    zeta = np.deg2rad([args.zeta1, args.zeta2])
    plant.reset(PlantState.hover(vehicle, position=(0.0, 0.0, 10.0), zeta=zeta))
    command = RotorCommand(np.full(4, vehicle.hover_rotor_speed()), np.zeros(2))

    def energy() -> float:
        x = plant.state
        return dynamics.total_energy(x[0:8], x[8:16], vehicle)

    e0 = energy()
    print(f"hover rotor speed {vehicle.hover_rotor_speed():.1f} rad/s, E0 = {e0:.4f} J")
    print(
        f"{'t s':>6} {'X':>8} {'Y':>8} {'Z':>8} {'phi':>7} {'theta':>7} {'psi':>7}"
        f" {'zeta1':>7} {'zeta2':>7} {'E-E0 J':>10}"
    )
    steps = round(args.duration / config.sim.dt)
    every = max(1, round(args.every / config.sim.dt))
    for k in range(steps + 1):
        if k % every == 0:
            x = plant.state
            deg = np.rad2deg(x[3:8])
            print(
                f"{plant.t_us * 1e-6:6.2f} {x[0]:8.4f} {x[1]:8.4f} {x[2]:8.4f}"
                + "".join(f" {a:7.2f}" for a in deg)
                + f" {energy() - e0:10.4f}"
            )
        if k < steps:
            plant.step(command)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
