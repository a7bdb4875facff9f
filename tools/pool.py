"""Runs in local worker processes, each result handed to the caller as it finishes.

One home for what ``ams-campaign`` (its ``local`` engine) and ``ams-sitl --jobs`` share: the
workers are *spawned* (no forked copy of the parent's threads or numba state), ignore
SIGINT (Ctrl-C reaches the whole process group; the parent alone decides, and terminates
them), and are terminated — not waited for — when the parent stops early: an interrupt,
an error, a worker that died. A run's FC and plant die with their worker (they are
started with ``tools.interrupts.terminate_with_parent``), so nothing is left running.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import TypeVar

from tqdm import tqdm

__all__ = ["WorkerDiedError", "run_in_workers"]

T = TypeVar("T")
R = TypeVar("R")


class WorkerDiedError(RuntimeError):
    """A worker process died (killed, out of memory) with its run unfinished."""


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A runner's (disabled) progress bar would create tqdm's multiprocessing lock, a named
    # semaphore that a terminated worker leaks; a thread lock is all one run needs.
    tqdm.set_lock(threading.RLock())


def run_in_workers(
    fn: Callable[[T], R], items: Iterable[T], workers: int, record: Callable[[R], None]
) -> None:
    """``fn(item)`` for every item in ``workers`` processes; ``record(result)`` in this
    process, in the order the runs finish. ``fn`` and the items must be picklable (``fn``
    a module-level function). Raises :class:`WorkerDiedError` if a worker dies; an exception a
    run raises propagates (after the other workers are stopped)."""
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker)
    try:
        futures = [pool.submit(fn, item) for item in items]
        for future in as_completed(futures):
            record(future.result())
    except BrokenProcessPool:
        _stop(pool)
        raise WorkerDiedError("a worker process died (killed, or out of memory)") from None
    except BaseException:
        _stop(pool)
        raise
    pool.shutdown()


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started and terminate the workers (they ignore SIGINT, and a run
    in progress would otherwise finish first): every child of this process is the pool's."""
    pool.shutdown(wait=False, cancel_futures=True)
    children = multiprocessing.active_children()
    for child in children:
        child.terminate()
    for child in children:
        child.join()
    pool.shutdown(wait=True)  # its manager thread sees the workers gone and frees the queues
