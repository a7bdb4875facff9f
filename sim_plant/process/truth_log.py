"""The plant process's truth log: a .npy file of every physics step that is valid after
every flush (a crash or SIGKILL loses at most the last flush interval)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ams_common.npy_log import NpyLog
from sim_plant.commands import RotorCommand

__all__ = ["TRUTH_DTYPE", "TruthLog"]

#: One record per physics step: the state at the step's start time and the command held
#: over the step. ``answered``: in lockstep, the command is the FC's answer to the latest
#: exchange (the steps between two exchanges hold it, and are answered with it); False
#: while the command is held otherwise (free run before the first answer, a rejected
#: answer, a realtime step without news).
TRUTH_DTYPE = np.dtype(
    [
        ("t_us", "<i8"),  # µs, simulated time at the start of the step
        ("q", "<f8", (8,)),  # [X Y Z φ θ ψ ζ₁ ζ₂], m and rad (world NWU)
        ("qd", "<f8", (8,)),  # its time derivative (Euler rates)
        ("rotor_speeds", "<f8", (4,)),  # rad/s, the rotors' actual speeds (PX4 order)
        ("cmd_rotor_speeds", "<f8", (4,)),  # rad/s, commanded over [t, t + dt)
        ("cmd_joint_torques", "<f8", (2,)),  # N m, commanded over [t, t + dt)
        ("answered", "?"),  # the command answers this step's exchange (see above)
    ]
)


class TruthLog(NpyLog):
    """Ground truth and applied command per step, as a ``.npy`` file (``np.load`` reads it);
    valid after every write, so a crash loses under a second (:class:`NpyLog`)."""

    def __init__(self, path: str | Path, rows_per_flush: int, flush_interval_s: float = 0.5):
        super().__init__(path, TRUTH_DTYPE, rows_per_flush, flush_interval_s)

    def append_step(self, t_us: int, x: np.ndarray, command: RotorCommand, answered: bool) -> None:
        """Log the step starting at ``t_us`` from state ``x`` = [q, q̇, ω] under ``command``."""
        self.append(
            (t_us, x[0:8], x[8:16], x[16:20], command.rotor_speeds, command.joint_torques, answered)
        )
