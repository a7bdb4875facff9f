"""Ctrl-C that always interrupts, and SIGTERM treated as Ctrl-C, so that a command stopped
either way cleans up the same way; and children that end with the process that started
them, when that one is killed outright and can clean up nothing.

Python raises KeyboardInterrupt on SIGINT only if SIGINT was not ignored when it started;
a shell starts background jobs (``cmd &``, a CI script's) with SIGINT ignored, and a child
inherits that. A command that promises a clean stop on Ctrl-C therefore installs the
handler itself (:func:`ctrl_c_interrupts`), or ``kill -INT`` would not reach it.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["ctrl_c_interrupts", "sigterm_as_interrupt", "terminate_with_parent"]

_PR_SET_PDEATHSIG = 1  # prctl(2)
# Looked up here, in the parent: between fork and exec only the call itself runs (dlopen and
# dlsym take the loader's lock, which another thread of the parent may hold at the fork).
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


@contextmanager
def ctrl_c_interrupts() -> Iterator[None]:
    """Within the block SIGINT raises KeyboardInterrupt in the main thread, even in a
    process started with SIGINT ignored; the previous disposition comes back after."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM, and SIGINT (:func:`ctrl_c_interrupts`), raise
    KeyboardInterrupt in the main thread: the handlers that stop child processes on
    Ctrl-C (``finally`` blocks, pool shutdown) run for both."""
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with ctrl_c_interrupts():
            yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def terminate_with_parent(parent_pid: int) -> None:
    """``preexec_fn`` of a child: SIGTERM to it when its parent dies (Linux's
    PR_SET_PDEATHSIG), so that a runner killed outright — SIGKILL, the OOM killer, a CI
    job's time-out — leaves no FC or plant running on (the FC serves its ground links
    without a plant, by design, and would spin for ever). ``parent_pid`` is the parent's
    pid, read before the fork: a parent already gone by the prctl call is caught by the
    check after it. The kernel sends the signal when the *thread* that started the child
    ends: start it from one that outlives it (the runners start theirs from the thread that
    also stops them). Elsewhere than Linux: nothing."""
    if _prctl is None:
        return
    _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent_pid:
        os._exit(1)
