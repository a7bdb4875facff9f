"""A reference point for `ams-bench`: the same simulated duration flown by RotorPy.

RotorPy (optional extra ``bench``) flies its Multirotor (Hummingbird parameters) with its
SE3 geometric controller along a circle in the XZ plane like scenario I's (0.5 m radius,
10 s period), with its default IMU and motion capture, at the given physics rate — what a
plain quadrotor simulator in Python costs per simulated second, to put ours beside.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from importlib import metadata

import numpy as np

__all__ = ["RotorPyRun", "fly_rotorpy"]


@dataclass(frozen=True)
class RotorPyRun:
    sim_time_s: float
    physics_hz: float
    wall_time_s: float
    version: str

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s


def fly_rotorpy(duration_s: float, physics_hz: float = 1000.0) -> RotorPyRun:
    """Fly ``duration_s`` simulated seconds; the wall time covers the simulation loop only
    (RotorPy's ``Environment.run`` without plots), not the imports or the set-up.

    ImportError (with the way to install it) if RotorPy is not installed.
    """
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.environments import Environment
        from rotorpy.trajectories.circular_traj import ThreeDCircularTraj
        from rotorpy.vehicles.hummingbird_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as err:
        raise ImportError(f"rotorpy not installed ({err}): pip install rotorpy") from None
    radius = np.array([0.5, 0.0, 0.5])
    trajectory = ThreeDCircularTraj(
        center=np.zeros(3), radius=radius, freq=np.array([0.1, 0.0, 0.1])
    )
    # Start on the circle (its t = 0 point is centre + (r_x, 0, 0)), at rest, hovering.
    hover = Multirotor(quad_params).initial_state
    vehicle = Multirotor(quad_params, initial_state={**hover, "x": np.array([radius[0], 0, 0])})
    env = Environment(
        vehicle=vehicle,
        controller=SE3Control(quad_params),
        trajectory=trajectory,
        sim_rate=physics_hz,
    )
    start = time.perf_counter()
    result = env.run(t_final=duration_s, plot=False, animate_bool=False, verbose=False)
    wall = time.perf_counter() - start
    flown = float(result["time"][-1])
    if flown < duration_s - 2.0 / physics_hz:  # a crash or a bounds exit ends it early
        raise RuntimeError(f"rotorpy stopped at t = {flown:.3f} s: {result['exit']}")
    return RotorPyRun(duration_s, physics_hz, wall, metadata.version("rotorpy"))
