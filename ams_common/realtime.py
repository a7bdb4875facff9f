"""Real-time scheduling for the processes' real-time modes (PX4 on Linux does the same).

PX4's work queues run as ``SCHED_FIFO`` threads on Linux so that a busy machine cannot
delay a control loop by a time slice. ``ams-plant --realtime`` and ``ams-fc --realtime``
ask for the same: a FIFO priority above every ordinary process. Both loops block in
``select`` between steps, so the priority does not starve the machine, and Linux's RT
throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) bounds a runaway.
Without the privilege (an unprivileged user, a container without CAP_SYS_NICE) the
process says so and runs at normal priority.

The other stall is Python's own: a full collection of the cyclic garbage collector walks
every live object — ~100 000 in a loaded firmware, 43 ms measured, 20 inner-loop periods.
:func:`freeze_heap` moves everything alive after start-up out of the collector's reach
(``gc.freeze``), so later collections only walk what the loop itself allocates.
"""

from __future__ import annotations

import gc
import os

__all__ = ["DEFAULT_PRIORITY", "freeze_heap", "request_fifo_priority"]

#: PX4's SITL work queues sit around the middle of the FIFO range (1–99); so do we.
DEFAULT_PRIORITY = 50


def request_fifo_priority(priority: int = DEFAULT_PRIORITY) -> str:
    """Make this process SCHED_FIFO at ``priority``; a sentence saying what happened."""
    if not 1 <= priority <= 99:
        raise ValueError(f"priority: must be in [1, 99], got {priority}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as err:  # not Linux, or not permitted
        reason = getattr(err, "strerror", None) or str(err)
        return f"SCHED_FIFO {priority} not granted ({reason}): normal priority"
    return f"SCHED_FIFO priority {priority}"


def freeze_heap() -> None:
    """Collect once, then exempt every surviving object from future collections."""
    gc.collect()
    gc.freeze()
