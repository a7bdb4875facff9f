"""A hover flight in process at `firmware` fidelity, for tests that poke the vehicle.

The run starts as the scored runs do (in hover, aligned, armed in OFFBOARD) and holds one
setpoint; ``on_step(t_us, plant)`` may push the plant (``Plant.set_external_wrench``)
between steps. No scored disturbance unless asked for: the tests measure their own input.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ams_common.typed_config import with_overrides
from ams_fc.estimation.alignment import in_flight_alignment
from ams_fc.firmware import Firmware
from ams_fc.topics import EncoderMeasurement, PoseMeasurement, TrajectorySetpoint
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.plant import Plant, PlantState
from tools.drivers import measurement

__all__ = ["Flight", "hover_flight"]


@dataclass
class Flight:
    t: np.ndarray  # (N,) s, after each physics step
    q: np.ndarray  # (N, 8) the plant's true q
    qd: np.ndarray  # (N, 8) the plant's true q̇
    firmware: Firmware
    plant: Plant


def hover_flight(
    duration_s: float,
    *,
    position: Sequence[float] = (0.0, 0.0, 2.0),
    zeta_d: Sequence[float] = (0.0, 0.0),
    params: Sequence[tuple[str, float]] = (),
    mass_error: float = 0.0,
    seed: int = 0,
    on_step: Callable[[int, Plant], None] | None = None,
) -> Flight:
    config = with_overrides(PlantConfig(), {"disturbance.enabled": False, "sim.seed": seed})
    plant = Plant(config)
    fw = Firmware(config.vehicle.with_mass_error(mass_error))
    for name, value in params:
        fw.params.set(name, value)
    zeta = np.asarray(zeta_d, dtype=float)
    samples = plant.reset(PlantState.hover(config.vehicle, position=position, zeta=zeta))
    first = {type(m): m for m in reversed([measurement(s, config.sensors) for s in samples])}
    fw.reset(0, in_flight_alignment(first[PoseMeasurement], first[EncoderMeasurement].angles))
    zero2, zero3 = np.zeros(2), np.zeros(3)
    pos = np.asarray(position, dtype=float)

    def setpoint(t_us: int) -> TrajectorySetpoint:
        return TrajectorySetpoint(t_us, pos, zero3, zero3, 0.0, zeta, zero2, zero2)

    fw.push(setpoint(-20_000), -20_000)
    n = round(duration_s * 1000)
    t, q, qd = np.empty(n), np.empty((n, 8)), np.empty((n, 8))
    for k in range(n):
        now = plant.t_us
        if now % 20_000 == 0:
            fw.push(setpoint(now), now)
        for s in samples:
            fw.push(measurement(s, config.sensors))
        if now == 0:
            fw.advance_to(0)
            fw.start_in_flight(0)
        fw.advance_to(now)
        if on_step is not None:
            on_step(now, plant)
        out = fw.topics.actuator_outputs.latest
        samples = plant.step(RotorCommand(out.rotor_speeds, out.joint_torques))
        x = plant.state
        t[k], q[k], qd[k] = plant.t_us * 1e-6, x[0:8], x[8:16]
    return Flight(t, q, qd, fw, plant)
