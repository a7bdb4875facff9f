"""The tilt floor of the end-effector cells: what a perfect controller still misses.

A quadrotor can push sideways only by tilting its thrust, so to reject the disturbance
force F(t) even a perfect controller — body exactly on r(t), joints exactly on ζ_d(t) —
must tilt to the attitude whose thrust is m (p̈_d + g e₃) − F, and that tilt swings the arm
about the body's centre: the end effector then misses FK(q_desired) (whose attitude is
level) by (R(φ_n, θ_n) − I) r_ee. Its RMS over the scoring window, from the run's own
disturbance realisation, is a lower bound no controller on this vehicle can beat; a run's
end-effector cell that misses its goal is set by physics where this floor alone is near
the goal (docs/results.md, "What limits the cells").
"""

from __future__ import annotations

import numpy as np

from ams_common import rigid_body as rb
from ams_fc.control.baseline import desired_tilt
from sim_plant.plant import disturbance_of
from tools.run_spec import RunSpec, plant_config
from tools.scenario import load_scenario

__all__ = ["tilt_floor"]

_E3 = np.array([0.0, 0.0, 1.0])


def tilt_floor(spec: RunSpec) -> dict[str, float]:
    """RMS (m) of the end effector's miss, per axis (Xe, Ye, Ze), of a perfect controller
    that tilts to reject the run's disturbance force (module doc)."""
    scenario = load_scenario(spec.scenario)
    config = plant_config(scenario, spec)
    vehicle, dt = config.vehicle, config.sim.dt
    mass, packed = vehicle.total_mass, rb.pack(vehicle)
    disturbance = disturbance_of(config)
    duration = spec.duration if spec.duration is not None else scenario.duration
    misses = []
    for k in range(1, round(duration / dt) + 1):
        force, _ = disturbance.step()  # applied over the step ending at t
        t = k * dt
        if t < scenario.score_start:
            continue
        ref = scenario.reference(t, vehicle)
        phi, theta = desired_tilt(mass * (ref.acceleration + vehicle.g * _E3) - force, ref.yaw)
        r_ee = rb.link_geometry(ref.joints[0], ref.joints[1], packed)[6]  # in B
        tilted = rb.rotation(phi, theta, ref.yaw) @ r_ee
        misses.append(tilted - rb.rotation(0.0, 0.0, ref.yaw) @ r_ee)
    rms = np.sqrt(np.mean(np.square(misses), axis=0))
    return dict(zip(("Xe", "Ye", "Ze"), rms.tolist(), strict=True))
