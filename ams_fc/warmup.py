"""Warm-up: fly a throwaway copy of the firmware for a moment before the real one starts.

The numerical kernels are compiled (numba) or loaded from numba's cache on their first
call, and filterpy, scipy and numpy build their internals then too. In lockstep that first
call only costs wall time; on a real-time clock it is a stall of hundreds of milliseconds
in the first outer-loop run (measured: 530 ms) — long enough for the vehicle to fall out of
the air. PX4 has no such thing to do, because its code is compiled ahead of time; here the
process pays it before it serves the plant.

The warm-up runs every task on synthetic, self-consistent hover data: IMU at rest
(specific force +g along z_B), motion-capture pose and joint encoders constant, an offboard
setpoint at the pose, armed in OFFBOARD through the commander's own checks. Nothing of it
is kept: the copy is discarded.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ams_common.vehicle import VehicleParams
from ams_fc.estimation.alignment import in_flight_alignment
from ams_fc.firmware import Firmware, FirmwareConfig
from ams_fc.topics import EncoderMeasurement, ImuMeasurement, PoseMeasurement, TrajectorySetpoint

__all__ = ["warm_up"]

_DT_US = 1_000  # the plant's usual step
_STEPS = 200  # 0.2 s: every task runs many times, the outer loop 20 times


def warm_up(vehicle: VehicleParams, config: FirmwareConfig, external_state: bool = False) -> float:
    """Run a copy of the firmware on synthetic hover data; returns the wall seconds spent."""
    start = time.perf_counter()
    if external_state:  # the paper fidelity's firmware takes states, not measurements
        return 0.0
    fw = Firmware(vehicle, config)
    position, zero2, zero3 = np.array([0.0, 0.0, 1.0]), np.zeros(2), np.zeros(3)
    pose = PoseMeasurement(0, position, np.array([1.0, 0.0, 0.0, 0.0]))
    fw.reset(0, in_flight_alignment(pose, zero2))
    hover = TrajectorySetpoint(0, position, zero3, zero3, 0.0, zero2, zero2, zero2)
    specific_force = np.array([0.0, 0.0, vehicle.g])
    for k in range(_STEPS):
        t = k * _DT_US
        fw.push(ImuMeasurement(t, zero3, specific_force))
        if k % 10 == 0:
            fw.push(PoseMeasurement(t, position, pose.quaternion))
            # stamped a step before it arrives, as a ground link's are: the tasks that read it
            # carry it along its derivatives (TrajectorySetpoint.at), as in flight
            fw.push(dataclasses.replace(hover, t_us=t - _DT_US), t)
        if k % 2 == 0:
            fw.push(EncoderMeasurement(t, zero2))
        fw.advance_to(t)
        if k == _STEPS // 4:
            fw.start_in_flight(t)
    return time.perf_counter() - start
