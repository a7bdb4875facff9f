"""Scoring of a run (scenarios.md): errors of the true state against the desired one,
sampled every physics step in the scoring window; RMS and max per cell; the table beside
the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.vehicle import VehicleParams
from tools.scenario import CELLS, PaperTable
from tools.trajectory import Reference

__all__ = ["ErrorLog", "format_table", "summary"]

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
        out[i] = q[i, 0:3] + rb.rotation(q[i, 3], q[i, 4], q[i, 5]) @ r_ee
    return out


@dataclass
class ErrorLog:
    """Per-step samples of a run; the errors (m and deg, CELLS order) follow at the end.

    :meth:`add` runs every physics step, so it only keeps its arguments; forward kinematics
    and errors are computed once, over the whole run, when asked for. The arrays handed to
    :meth:`add` are kept, not copied: callers pass fresh ones and do not mutate them after
    (the plant's ``state`` is a copy, a reference is built per call).
    """

    vehicle: VehicleParams
    _steps: list[tuple[float, np.ndarray, Reference, np.ndarray, bool]] = field(
        default_factory=list
    )
    _series: np.ndarray | None = None  # the packed samples, until the next add

    def add(self, t: float, q: np.ndarray, ref: Reference, euler_cmd: np.ndarray, scored: bool):
        self._steps.append((t, q, ref, euler_cmd, scored))
        self._series = None

    def time_series(self) -> np.ndarray:
        """(n, 19): t, q (8), q_desired (8) = [p_d, 0, 0, ψ_d, ζ_d], φ_d, θ_d."""
        if self._series is None:
            steps = self._steps
            series = np.zeros((len(steps), 19))
            if steps:
                series[:, 0] = [s[0] for s in steps]
                series[:, 1:9] = [s[1] for s in steps]
                series[:, 9:12] = [s[2].position for s in steps]
                series[:, 14] = [s[2].yaw for s in steps]
                series[:, 15:17] = [s[2].joints for s in steps]
                series[:, 17:19] = [s[3][0:2] for s in steps]
            self._series = series
        return self._series

    def errors(self) -> np.ndarray:
        """(n_scored, 11): the signed errors of the scored steps, in CELLS order."""
        scored = np.array([s[4] for s in self._steps], dtype=bool)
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


def summary(metrics: dict, paper: PaperTable | None) -> dict[str, dict[str, bool]]:
    """Per cell: at or below the paper's value?"""
    if paper is None:
        return {}
    return {
        kind: {
            c: metrics[kind][c] <= getattr(paper, kind)[c]
            for c in CELLS
            if c in getattr(paper, kind)
        }
        for kind in ("rms", "max")
    }


def format_table(title: str, metrics: dict, paper: PaperTable | None) -> str:
    """Cells as rows: ours and the paper's, RMS and max, with ✓ where ours is ≤ the paper's."""
    lines = [
        title,
        f"{'cell':7s} {'unit':4s} {'RMS':>9s} {'paper':>8s}    {'max':>9s} {'paper':>8s}",
    ]
    for c in CELLS:
        unit = "deg" if c in _ANGLE_CELLS else "m"
        row = f"{c:7s} {unit:4s}"
        for kind in ("rms", "max"):
            ours = metrics[kind][c]
            ref = getattr(paper, kind).get(c) if paper is not None else None
            mark = " " if ref is None else ("✓" if ours <= ref else "✗")
            ref_text = f"{ref:8.3f}" if ref is not None else f"{'—':>8s}"
            row += f" {ours:9.4f} {ref_text} {mark}  "
        lines.append(row.rstrip())
    return "\n".join(lines)
