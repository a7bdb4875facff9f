"""Benchmark: µs per `forward_dynamics` call and per 1 ms physics step.

    ams-bench-dynamics [--repeat N] [--json FILE]

Targets (issue "Plant physics"): forward_dynamics ≤ 10 µs, one RK4 physics step ≤ 50 µs.
Each figure is the best of five timed rounds (the minimum is the least disturbed by the
rest of the machine); compilation happens before timing.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

import numpy as np

from ams_common import generated_dynamics, rigid_body
from ams_common.cli import CliParser
from sim_plant import dynamics
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.contact import new_anchors
from sim_plant.integrator import rk4_step
from sim_plant.plant import Plant, PlantState

# Issue "Plant physics" (and issue 6 for forward_dynamics), µs per call.
TARGETS_US = {"forward_dynamics_api_us": 10.0, "rk4_step_kernel_us": 50.0, "plant_step_us": 50.0}


def _us_per_call(
    fn: Callable[[], object], number: int, setup: Callable[[], None] = lambda: None
) -> float:
    """Best of five rounds of ``number`` calls; ``setup`` runs before each round, untimed."""
    setup()
    fn()  # compile / warm up
    rounds = []
    for _ in range(5):
        setup()
        start = time.perf_counter()
        for _ in range(number):
            fn()
        rounds.append(time.perf_counter() - start)
    return min(rounds) / number * 1e6


def run(number: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.0, 1.0, 8)
    qd = rng.normal(size=8)
    tau = rng.normal(size=8)
    c = rigid_body.pack(PlantConfig().vehicle)
    out = np.empty(8)

    plant = Plant(PlantConfig())
    vehicle = plant.config.vehicle
    # Open loop, the disturbance tumbles the vehicle within seconds: each round starts over.
    hover = PlantState.hover(vehicle, position=(0.0, 0.0, 50.0), zeta=(0.3, 0.5))
    plant.reset(hover)
    command = RotorCommand(np.full(4, vehicle.hover_rotor_speed()), np.zeros(2))
    x, u = plant.state, np.zeros(15)
    u[0:4] = command.rotor_speeds
    kargs = (new_anchors(4), *plant._kargs)  # the constants the plant steps with

    return {
        "forward_dynamics_api_us": _us_per_call(
            lambda: dynamics.forward_dynamics(q, qd, tau), number
        ),
        "forward_dynamics_kernel_us": _us_per_call(
            lambda: generated_dynamics.forward_dynamics_into(q, qd, tau, c, out), number
        ),
        "rk4_step_kernel_us": _us_per_call(lambda: rk4_step(x, u, 0, 1e-3, *kargs), number // 4),
        "plant_step_us": _us_per_call(
            lambda: plant.step(command), 1000, setup=lambda: plant.set_state(hover)
        ),
    }


def main(argv: list[str] | None = None) -> int:
    parser = CliParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=4000, help="calls per timed round")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)
    if args.repeat < 4:
        parser.error("--repeat must be at least 4")
    figures = run(args.repeat)
    print(f"{'what':32s} {'µs/call':>9s} {'target':>8s}")
    for name, value in figures.items():
        target = TARGETS_US.get(name)
        mark = "" if target is None else f"{target:8.1f} {'ok' if value <= target else 'MISSED'}"
        print(f"{name:32s} {value:9.2f} {mark}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(figures, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
