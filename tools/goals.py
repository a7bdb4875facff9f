"""What a scored run is held to, and how it ended (docs/conventions.md, "What a good flight is").

Goals, per RMS cell:

- `paper` fidelity: the paper's cell (Tables II and III).
- `firmware` fidelity: max(paper cell, floor). The paper's cells assume no actuator
  dynamics; with 20 ms of motor lag, 12-bit encoders and 0.1° motion-capture noise some are
  out of reach for any controller, and the floors below are what the PX4-style baseline
  shows reachable on the same rotors.

Max cells keep the paper's value as a reference at `paper` fidelity and have no goal at
`firmware` fidelity (the spec sets none).

An outcome is ``flown`` (to the end, no failsafe), ``failsafe`` (the vehicle left the
scenario on a failsafe of its own) or ``lost`` (the simulated vehicle diverged or tumbled).
Only a flown run has cells: the errors of a vehicle that is landing on a failsafe or
tumbling measure the failure, not tracking.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from tools.scenario import CELLS, PaperTable

__all__ = ["FIRMWARE_FLOORS", "Outcome", "goals", "meets"]

#: RMS floors at `firmware` fidelity, m and deg (docs/conventions.md).
FIRMWARE_FLOORS: dict[str, float] = {
    "X": 0.004, "Y": 0.004, "Z": 0.004,
    "Xe": 0.008, "Ye": 0.008, "Ze": 0.008,
    "phi": 0.5, "theta": 0.5, "psi": 0.25,
    "zeta1": 0.4, "zeta2": 0.4,
}  # fmt: skip

_TIME = re.compile(r"t = (-?[0-9.]+) s")
_TIME_PREFIX = re.compile(r"^vehicle lost at t = [-0-9.]+ s: ")  # said once, in front


def goals(paper: PaperTable | None, fidelity: str) -> dict[str, dict[str, float]]:
    """{"rms": {cell: goal}, "max": {cell: goal}} for the cells that have one. A scenario
    the paper did not fly (``pickup``) is held to the floors at `firmware` fidelity."""
    if fidelity == "firmware":
        cells = paper.rms if paper is not None else {}
        rms = {c: max(cells.get(c, 0.0), FIRMWARE_FLOORS[c]) for c in CELLS}
        return {"rms": rms, "max": {}}
    if paper is None:
        return {"rms": {}, "max": {}}
    return {"rms": dict(paper.rms), "max": dict(paper.max)}


def meets(cells: dict, goal: dict[str, dict[str, float]]) -> dict[str, dict[str, bool]]:
    """Per cell with a goal: at or below it? (cells of a run that was not flown meet none)"""
    return {
        kind: {c: cells[kind][c] is not None and cells[kind][c] <= g for c, g in table.items()}
        for kind, table in goal.items()
    }


@dataclass(frozen=True)
class Outcome:
    """How a run ended: the vehicle's and the plant's own words, and when (simulated s).
    A time not given is read from a ``t = … s`` in the text, if it has one."""

    failsafe: str | None = None  # the first failsafe the vehicle announced
    lost: str | None = None  # why the simulated vehicle was lost
    failsafe_at_s: float | None = None
    lost_at_s: float | None = None

    @property
    def kind(self) -> Literal["flown", "failsafe", "lost"]:
        if self.lost:
            return "lost"
        return "failsafe" if self.failsafe else "flown"

    @property
    def failsafe_t_s(self) -> float | None:
        return self.failsafe_at_s if self.failsafe_at_s is not None else _time_in(self.failsafe)

    @property
    def lost_t_s(self) -> float | None:
        return self.lost_at_s if self.lost_at_s is not None else _time_in(self.lost)

    def describe(self) -> str:
        """One line: ``LOST at t = 4.20 s (failsafe: …)``, ``FAILSAFE at t = …: …``."""
        if self.kind == "flown":
            return "flown to the end"
        t = self.lost_t_s if self.kind == "lost" else self.failsafe_t_s
        at = f" at t = {t:.2f} s" if t is not None else ""
        if self.kind == "lost":
            why = f" (failsafe: {self.failsafe})" if self.failsafe else ""
            return f"LOST{at}: {_TIME_PREFIX.sub('', self.lost)}{why}"
        return f"FAILSAFE{at}: {self.failsafe}"

    @classmethod
    def from_record(cls, metrics: dict) -> Outcome:
        """The outcome a metrics.json recorded (:meth:`record`)."""
        return cls(
            metrics.get("failsafe"), metrics.get("lost"),
            metrics.get("failsafe_t_s"), metrics.get("lost_t_s"),
        )  # fmt: skip

    def record(self) -> dict:
        """The metrics.json keys of the outcome."""
        return {
            "outcome": self.kind,
            "failsafe": self.failsafe,
            "failsafe_t_s": self.failsafe_t_s,
            "lost": self.lost,
            "lost_t_s": self.lost_t_s,
        }


def _time_in(text: str | None) -> float | None:
    match = _TIME.search(text) if text else None
    return float(match.group(1)) if match else None
