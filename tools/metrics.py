"""Scoring of a run (docs/conventions.md): errors of the true state against the desired one,
sampled every physics step in the scoring window; RMS and max per cell; the table beside
the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.vehicle import VehicleParams
from tools.goals import Outcome
from tools.mass_estimate import MassTrace
from tools.scenario import CELLS
from tools.trajectory import Reference

__all__ = ["ErrorLog", "cell_text", "format_table"]

_ANGLE_CELLS = ("phi", "theta", "psi", "zeta1", "zeta2")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _tips(q: np.ndarray, packed: np.ndarray) -> np.ndarray:
    """End effectors in W (n, 3) of the configurations q (n, 8), as
    `dynamics.end_effector_position` minus its validation (these are the plant's own valid
    states). ``@`` is BLAS's gemv here as in numpy, so each row is bit for bit what a call
    per step gave."""
    out = np.empty((q.shape[0], 3))
    for i in range(q.shape[0]):
        r_ee = rb.link_geometry(q[i, 6], q[i, 7], packed)[6]
        out[i] = q[i, 0:3] + rotation(q[i, 3], q[i, 4], q[i, 5]) @ r_ee
    return out


_COLUMNS = 20  # the 19 of the time series, then the scored flag
_CHUNK_ROWS = 8192  # rows allocated at a time: 1.3 MB, ~8 simulated seconds


@dataclass
class ErrorLog:
    """Per-step samples of a run; the errors (m and deg, CELLS order) follow at the end.

    :meth:`add` runs every physics step, so it only copies its arguments into a table of
    preallocated rows (160 bytes a step, so a 600 s run keeps 96 MB; keeping the step's
    arrays themselves cost ~1.4 kB a step); forward kinematics and errors are computed
    once, over the whole run, when asked for. The values are copied as they are, so the
    series and the errors are what they would be from the arrays.
    """

    vehicle: VehicleParams
    # the outer loop's mass estimate over the run (tools/mass_estimate.py; empty when the
    # controller holds none or the runner did not record it)
    mass_trace: MassTrace = field(default_factory=MassTrace.empty)
    _chunks: list[np.ndarray] = field(default_factory=list)
    _rows: int = 0  # rows filled, over all chunks
    _series: np.ndarray | None = None  # the packed samples, until the next add

    def add(self, t: float, q: np.ndarray, ref: Reference, euler_cmd: np.ndarray, scored: bool):
        row = self._rows % _CHUNK_ROWS
        if row == 0:  # columns 12 and 13 (desired roll and pitch of q_desired) stay zero
            self._chunks.append(np.zeros((_CHUNK_ROWS, _COLUMNS)))
        r = self._chunks[-1][row]
        r[0] = t
        r[1:9] = q
        r[9:12] = ref.position
        r[14] = ref.yaw
        r[15:17] = ref.joints
        r[17:19] = euler_cmd[0:2]
        r[19] = scored
        self._rows += 1
        self._series = None

    def score_all(self) -> None:
        """Score every step: a run lost before its scoring window is scored over what it
        flew (the run's metrics say so)."""
        for chunk in self._chunks:
            chunk[:, 19] = 1.0

    def upside_down_at(self) -> float | None:
        """The first time (s) the true attitude had the body's z axis below the horizon —
        cos φ cos θ < 0, a tilt past 90°: the thrust points at the ground, and the vehicle is
        lost whatever its firmware believed (an estimate gone wrong with it says nothing) —
        or None if it never did."""
        series = self.time_series()  # the cached series the scoring reads next
        flipped = np.cos(series[:, 4]) * np.cos(series[:, 5]) < 0.0  # q columns 1–8: φ, θ
        return float(series[np.argmax(flipped), 0]) if flipped.any() else None

    @property
    def any_scored(self) -> bool:
        return bool(np.any(self._table()[:, 19] != 0.0))

    def _table(self) -> np.ndarray:
        if not self._chunks:
            return np.zeros((0, _COLUMNS))
        return np.concatenate(self._chunks)[: self._rows]

    def time_series(self) -> np.ndarray:
        """(n, 19): t, q (8), q_desired (8) = [p_d, 0, 0, ψ_d, ζ_d], φ_d, θ_d."""
        if self._series is None:
            self._series = np.ascontiguousarray(self._table()[:, :19])
        return self._series

    def errors(self) -> np.ndarray:
        """(n_scored, 11): the signed errors of the scored steps, in CELLS order."""
        scored = self._table()[:, 19] != 0.0
        rows = self.time_series()[scored]
        q, q_des, euler_cmd = rows[:, 1:9], rows[:, 9:17], rows[:, 17:19]
        packed = rb.pack(self.vehicle)
        tips = _tips(np.ascontiguousarray(q), packed)
        tips_des = _tips(np.ascontiguousarray(q_des), packed)
        angles = np.column_stack([
            q[:, 3] - euler_cmd[:, 0], q[:, 4] - euler_cmd[:, 1], _wrap(q[:, 5] - q_des[:, 5]),
            q[:, 6] - q_des[:, 6], q[:, 7] - q_des[:, 7],
        ])  # fmt: skip
        return np.hstack([q[:, 0:3] - q_des[:, 0:3], tips - tips_des, np.rad2deg(angles)])

    def metrics(self) -> dict[str, dict[str, float]]:
        errors = np.abs(self.errors())
        if not len(errors):
            raise ValueError("score: the run ended before its scoring window")
        rms = np.sqrt(np.mean(errors**2, axis=0))
        worst = errors.max(axis=0)
        return {
            "rms": {c: float(v) for c, v in zip(CELLS, rms, strict=True)},
            "max": {c: float(v) for c, v in zip(CELLS, worst, strict=True)},
        }


def cell_text(value: float | None, width: int = 9) -> str:
    """A cell for a table: the value, or ``—`` where the run has none (not flown)."""
    return f"{'—':>{width}s}" if value is None else f"{value:{width}.4f}"


def format_table(title: str, metrics: dict) -> str:
    """Cells as rows: ours, the goal (✓ where ours is at or below it) and the paper's, RMS
    and max. The goal is the paper's cell, or max(paper, floor) at `firmware` fidelity
    (:mod:`tools.goals`); a run that was not flown has no cells and says how it ended."""
    paper = metrics.get("paper_table") or {"rms": {}, "max": {}}
    goal = metrics["goal"]
    lines = [
        title,
        f"{'cell':7s} {'unit':4s} {'RMS':>9s} {'goal':>8s}   {'paper':>8s}"
        f"    {'max':>9s} {'goal':>8s}   {'paper':>8s}",
    ]
    for c in CELLS:
        unit = "deg" if c in _ANGLE_CELLS else "m"
        row = f"{c:7s} {unit:4s}"
        for kind in ("rms", "max"):
            ours, ref, target = metrics[kind][c], paper[kind].get(c), goal[kind].get(c)
            mark = " " if target is None else ("✓" if metrics["meets_goal"][kind][c] else "✗")
            row += f" {cell_text(ours)} {cell_text(target, 8)} {mark} {cell_text(ref, 8)}   "
        floor = metrics.get("tilt_floor", {}).get(c)
        if floor is not None and not metrics["meets_goal"]["rms"][c]:
            row += f"(tilt floor {floor:.4f}: the disturbance's share, tools/tilt_floor.py)"
        lines.append(row.rstrip())
    if metrics.get("outcome", "flown") != "flown":
        outcome = Outcome.from_record(metrics).describe()
        lines.append(f"  ! {outcome} — no cells: the run was not flown to the end")
    return "\n".join(lines)
