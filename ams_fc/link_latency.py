"""The plant link's latency, measured on the FC's clock, and when to announce it.

Each HIL_SENSOR carries the plant's time ``t``; it arrives at wall time ``w`` (µs). Their
difference, less an origin, is its latency::

    latency = (w − origin) − t

The origin maps the plant's time axis to the FC's wall clock:

* **synchronised** (:meth:`LatencyMonitor.sync`, on the FC's first answer after a
  (re)start, or the answer that ends an in-flight start's hold): a real-time plant that
  waits for the FC (``ams-plant --realtime --wait-for-fc``, as ``ams-sitl`` runs it) starts
  its clock on that answer and sends its next step at once (sim_plant/process/runtime.py). The
  first HIL_SENSOR newer than the answered time (repeats of it were sent before the answer
  arrived: they are not counted) fixes ``origin = w_answer − t_first``, and latency is what the
  link adds to the loop: the answer's trip plus the sensor's trip plus any lateness of the
  plant — a constant delay included. (A plant that does not wait has started its clock
  earlier: latency is then relative to that first message.)
* **not yet synchronised** the origin is the earliest arrival seen since the last reset
  (``min(w − t)``): latency is what a message took beyond the fastest one — jitter and
  queueing; a constant delay cannot be seen one way without a common clock.

The monitor keeps the last ``window`` samples and reports their median and 99th
percentile. The alarm follows the **median**: a loaded host stalls a process for tens of
ms now and then (docs/performance.md), which moves p99 but not a sustained delay, and it is
sustained delay that eats the loops' margin. Above ``margin_us``: a warning at once; still
above ``critical_after_s`` of wall time later: critical (HEARTBEAT ``MAV_STATE_CRITICAL``);
back below: cleared. Pure logic: the caller passes the clocks.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["LatencyLevel", "LatencyMonitor", "LatencyReport"]

# MAVLink's MAV_SEVERITY values (the syslog levels) of the announcements.
_SEVERITY_CRITICAL, _SEVERITY_WARNING, _SEVERITY_INFO = 2, 4, 6


class LatencyLevel(enum.IntEnum):
    OK = 0
    WARNING = 1
    CRITICAL = 2


@dataclass(frozen=True)
class LatencyReport:
    p50_us: float
    p99_us: float
    samples: int  # in the window


class LatencyMonitor:
    def __init__(
        self, margin_us: float, *, window: int = 1000, critical_after_s: float = 2.0
    ) -> None:
        if margin_us <= 0 or window < 1 or critical_after_s < 0:
            raise ValueError("margin_us > 0, window ≥ 1 and critical_after_s ≥ 0 required")
        self.margin_us = margin_us
        self.critical_after_us = round(critical_after_s * 1e6)
        self._samples: deque[float] = deque(maxlen=window)
        self.level = LatencyLevel.OK
        self._above_since_us: int | None = None
        self.reset()

    def reset(self) -> None:
        """The plant's clock may start anew (a firmware restart): forget the origin."""
        self._origin_us: float | None = None
        self._synced = False
        self._sync: tuple[int, int] | None = None  # (wall µs, answered time µs) pending
        self._samples.clear()

    def sync(self, wall_us: int, answered_us: int) -> None:
        """The FC's answer for ``answered_us``, which starts a waiting real-time plant's
        clock, left at ``wall_us``."""
        self.reset()
        self._sync = (wall_us, answered_us)

    def sample(self, wall_us: int, t_us: int) -> float | None:
        """A HIL_SENSOR stamped ``t_us`` arrived at ``wall_us``: its latency (µs), None for a
        repeat of the synchronising step (sent before our answer arrived)."""
        if self._sync is not None:
            sync_wall_us, answered_us = self._sync
            if t_us <= answered_us:
                return None
            self._origin_us = float(sync_wall_us - t_us)  # the first step after the answer
            self._sync = None
            self._synced = True
        elif not self._synced:
            offset = float(wall_us - t_us)
            self._origin_us = offset if self._origin_us is None else min(self._origin_us, offset)
        assert self._origin_us is not None
        latency = wall_us - self._origin_us - t_us
        self._samples.append(latency)
        return latency

    @property
    def synchronised(self) -> bool:
        return self._synced

    def report(self) -> LatencyReport | None:
        if not self._samples:
            return None
        p50, p99 = np.percentile(np.fromiter(self._samples, float), [50.0, 99.0])
        return LatencyReport(float(p50), float(p99), len(self._samples))

    def announcement(self, report: LatencyReport) -> tuple[str, int]:
        """STATUSTEXT (text, MAV_SEVERITY) for the current level, one chunk (≤ 50 chars)."""
        margin_ms, p50_ms = self.margin_us * 1e-3, report.p50_us * 1e-3
        if self.level is LatencyLevel.OK:
            return f"Plant link latency back within {margin_ms:g} ms", _SEVERITY_INFO
        if self.level is LatencyLevel.WARNING:
            return (
                f"Plant link latency {p50_ms:.1f} ms > margin {margin_ms:g} ms",
                _SEVERITY_WARNING,
            )
        return f"Plant link latency {p50_ms:.1f} ms: loops at risk", _SEVERITY_CRITICAL

    def evaluate(self, wall_us: int) -> tuple[LatencyLevel, LatencyLevel]:
        """(previous, new) alarm level from the window's median at ``wall_us``."""
        previous = self.level
        report = self.report()
        if report is None or report.p50_us <= self.margin_us:
            self._above_since_us = None
            self.level = LatencyLevel.OK
        else:
            if self._above_since_us is None:
                self._above_since_us = wall_us
            sustained = wall_us - self._above_since_us >= self.critical_after_us
            self.level = LatencyLevel.CRITICAL if sustained else LatencyLevel.WARNING
        return previous, self.level
