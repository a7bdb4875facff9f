"""The firmware's own record of what it commanded: every attitude setpoint of the outer loop.

Scoring needs it: the φ and θ cells of the paper's tables are errors against the commanded
φ_d, θ_d *that the outer loop produced at that moment* (docs/conventions.md), which only the
firmware knows. One row per outer-loop publication; between rows the command is carried
along its own derivatives, as the inner loop does (:meth:`AttitudeSetpoint.euler_at`).
The file is an :class:`~ams_common.npy_log.NpyLog`: valid after every write, at most half a
second of rows lost to a crash.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ams_common.npy_log import NpyLog
from ams_fc.topics import AttitudeSetpoint

__all__ = ["ATTITUDE_SETPOINT_DTYPE", "AttitudeSetpointLog", "attitude_setpoints"]

ATTITUDE_SETPOINT_DTYPE = np.dtype(
    [
        ("t_us", "<i8"),  # µs, simulated time of the publication
        ("euler", "<f8", (3,)),  # rad, [φ_d θ_d ψ_d] (world NWU, Z-Y-X)
        ("euler_rates", "<f8", (3,)),  # rad/s
        ("euler_accelerations", "<f8", (3,)),  # rad/s²
        ("force_world", "<f8", (3,)),  # N, the outer loop's force command
        ("thrust", "<f8"),  # N, U₁
        ("acceleration", "<f8", (3,)),  # m/s², the outer loop's acceleration request
    ]
)
_ROWS_PER_FLUSH = 100  # one second at the outer loop's 100 Hz


class AttitudeSetpointLog(NpyLog):
    def __init__(self, path: str | Path, flush_interval_s: float = 0.5) -> None:
        super().__init__(path, ATTITUDE_SETPOINT_DTYPE, _ROWS_PER_FLUSH, flush_interval_s)

    def log(self, sp: AttitudeSetpoint) -> None:
        self.append((sp.t_us, sp.euler, sp.euler_rates, sp.euler_accelerations,
                     sp.force_world, sp.thrust, sp.acceleration))  # fmt: skip


def attitude_setpoints(rows: np.ndarray) -> list[AttitudeSetpoint]:
    """The logged rows as the firmware's messages again (bit-exact: float64 throughout)."""
    return [
        AttitudeSetpoint(
            t_us=int(r["t_us"]),
            euler=r["euler"].copy(),
            force_world=r["force_world"].copy(),
            thrust=float(r["thrust"]),
            acceleration=r["acceleration"].copy(),
            euler_rates=r["euler_rates"].copy(),
            euler_accelerations=r["euler_accelerations"].copy(),
        )
        for r in rows
    ]
