"""Fixed-rate tasks on a clock they are given, like PX4's work queues.

Each task has a period and runs at the multiples of it. The scheduler does not own time:
``run_due(now_us)`` runs every task that has fallen due by ``now_us``, in order of due
time and then of priority (registration order), each seeing its own nominal start time.

- **Lockstep** (simulation, deterministic): the caller advances simulated time — e.g. to
  the timestamp of the plant's latest sensor message — and calls ``run_due``; tasks run at
  exactly their nominal times, as fast as the CPU allows.
- **Real time**: :meth:`Scheduler.spin` sleeps on the wall clock until the next task is
  due; a task that starts late is measured (jitter), and one that falls a whole period or
  more behind counts an overrun and skips the periods it missed rather than bursting.
- **Following a real-time plant** (``ams-fc --realtime``): the caller advances to the
  plant's sensor time as in lockstep and passes the wall clock to measure lateness
  (overruns are counted). What is skipped is decided on the plant's clock instead
  (``skip_until_us``: the newest sensor time already received): a period whose data is
  already superseded by a backlog is skipped, so a process that fell behind catches up;
  a period the wall clock calls missed because the sensor data is late on the link has
  not happened on the plant's clock yet, and skipping it would only take inner-loop runs
  away from a plant that is still waiting for them.

Per task: runs, CPU time (total and worst), start lateness (p99 available from the
histogram) and overruns — what PX4's ``work_queue status`` and ``perf`` show.

A task that raises does not stop the queue (the other tasks must still run: the failsafe
needs them). Its error is counted with the last message and the first traceback, and
``failing_since_us`` says since when every run of it has raised — what the firmware's
task-health check (:class:`ams_fc.failsafe.TaskHealthMonitor`) turns into a failsafe.
The scheduler itself announces nothing: it has no I/O; the process reporting the
errors reads them from :class:`TaskStats`.
"""

from __future__ import annotations

import bisect
import operator
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ams_common.typed_config import require

__all__ = ["Scheduler", "Task", "TaskStats"]

_LATENESS_BINS_US = np.concatenate([[0], np.geomspace(1, 1e6, 61)])  # for the p99
# The same edges as floats: ``bisect`` on a list is np.searchsorted(side="right") without
# numpy's per-call overhead, which in lockstep (every run, every task) was most of `record`.
_LATENESS_EDGES_US = _LATENESS_BINS_US.tolist()
_due = operator.attrgetter("next_due_us")


@dataclass
class TaskStats:
    runs: int = 0
    cpu_total_s: float = 0.0
    cpu_max_s: float = 0.0
    overruns: int = 0  # started a whole period (or more) late
    errors: int = 0  # runs that raised (counted, the schedule goes on)
    last_error: str = ""  # "Type: message" of the latest one
    first_traceback: str = ""  # the first one's formatted traceback, for the operator
    # Nominal start (µs) of the first run of the current streak of raising runs; None
    # after a run that completed. A task that keeps failing is one whose streak lasts.
    failing_since_us: int | None = None
    late_max_us: float = 0.0
    late_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(_LATENESS_BINS_US) - 1, int))

    def record_error(self, err: Exception, due_us: int) -> None:
        self.errors += 1
        self.last_error = f"{type(err).__name__}: {err}"
        if not self.first_traceback:
            self.first_traceback = "".join(traceback.format_exception(err))
        if self.failing_since_us is None:
            self.failing_since_us = due_us

    def record(self, cpu_s: float, late_us: float) -> None:
        self.runs += 1
        self.cpu_total_s += cpu_s
        self.cpu_max_s = max(self.cpu_max_s, cpu_s)
        self.late_max_us = max(self.late_max_us, late_us)
        k = bisect.bisect_right(_LATENESS_EDGES_US, late_us) - 1
        self.late_hist[min(max(k, 0), len(self.late_hist) - 1)] += 1

    @property
    def cpu_mean_us(self) -> float:
        return 1e6 * self.cpu_total_s / self.runs if self.runs else 0.0

    def late_percentile_us(self, p: float) -> float:
        """Upper edge of the histogram bin holding the p-th percentile of start lateness."""
        if not self.runs:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.late_hist), p / 100.0 * self.runs))
        return float(_LATENESS_BINS_US[min(k + 1, len(_LATENESS_BINS_US) - 1)])


@dataclass
class Task:
    name: str
    period_us: int
    run: Callable[[int], None]  # called with the task's nominal start time (µs)
    next_due_us: int = 0
    stats: TaskStats = field(default_factory=TaskStats)


class Scheduler:
    def __init__(self) -> None:
        self.tasks: list[Task] = []
        self.now_us = 0

    def add(self, name: str, rate_hz: float, run: Callable[[int], None]) -> Task:
        require(rate_hz > 0.0, f"{name}.rate_hz", f"must be positive, got {rate_hz}")
        period = round(1e6 / rate_hz)
        require(abs(period - 1e6 / rate_hz) < 1e-6, f"{name}.rate_hz", "period must be whole µs")
        task = Task(name, period, run, next_due_us=self.now_us)
        self.tasks.append(task)
        return task

    def reset(self, now_us: int = 0) -> None:
        self.now_us = now_us
        for task in self.tasks:
            task.next_due_us = now_us
            task.stats = TaskStats()

    def next_due_us(self) -> int:
        return _due(min(self.tasks, key=_due))

    def run_due(
        self,
        now_us: int,
        *,
        wall_clock: Callable[[], int] | None = None,
        skip_until_us: int | None = None,
    ) -> int:
        """Run everything due by ``now_us``; returns how many task runs happened.

        In lockstep ``wall_clock`` is None and lateness is zero by construction; in real
        time it returns the wall time (µs) against which lateness is measured; a start a
        whole period or more late is an overrun. ``skip_until_us``: a task due a whole
        period or more before it runs once and skips the periods up to it (:meth:`spin`
        passes its wall clock; ``ams-fc --realtime`` the newest sensor time received).
        """
        ran = 0
        while True:
            task = min(self.tasks, key=_due)  # ties: registration order
            due = task.next_due_us
            if due > now_us:
                break
            late = 0.0 if wall_clock is None else max(0.0, float(wall_clock() - due))
            if late >= task.period_us:
                task.stats.overruns += 1
            missed = 0 if skip_until_us is None else max(0, skip_until_us - due) // task.period_us
            self.now_us = due
            # Advance first: a task that raises must not be re-run at the same due time
            # for ever (the clock would stall); it is counted and the schedule goes on.
            task.next_due_us = due + (1 + missed) * task.period_us
            # The thread's CPU time, not the wall clock's: on a loaded machine a task that
            # was preempted would read as slow (the lateness above is the wall's figure).
            start = time.thread_time()
            try:
                task.run(due)
            except Exception as err:  # a work item must not stop the queue
                task.stats.record_error(err, due)
            else:
                task.stats.failing_since_us = None
            task.stats.record(time.thread_time() - start, late)
            ran += 1
        self.now_us = max(self.now_us, now_us)
        return ran

    def spin(
        self,
        until_us: int,
        clock_us: Callable[[], int],
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Real-time loop on ``clock_us`` (µs) until it reads ``until_us``."""
        while (now := clock_us()) < until_us:
            wait = self.next_due_us() - now
            if wait > 0:
                sleep(min(wait, until_us - now) * 1e-6)
                continue
            self.run_due(now, wall_clock=clock_us, skip_until_us=clock_us())
