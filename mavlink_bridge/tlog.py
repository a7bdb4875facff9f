"""Telemetry logs (.tlog) as MAVProxy and QGroundControl write them.

A .tlog is nothing but the MAVLink frames, each preceded by a big-endian uint64 timestamp
in microseconds::

    [t_us: >Q][frame] [t_us: >Q][frame] ...

which ``pymavlink.mavutil.mavlink_connection("x.tlog")``, ``mavlogdump.py``, MAVExplorer
and QGroundControl's log replay read. The low two bits of the timestamp are read by
pymavlink as a link id; a single-link log does not care.

Durability (docs/conventions.md: a crash or Ctrl-C loses at most the last second):

* a background thread flushes buffered data to the OS every ``flush_interval_s``
  (default 0.5 s) whenever something was written since, so even a SIGKILL loses at most
  that much;
* :meth:`TlogWriter.close` flushes and is registered with :mod:`atexit`, which runs on a
  normal exit, an exception and Ctrl-C (KeyboardInterrupt);
* SIGTERM kills a Python process *without* running atexit unless it has a handler:
  :func:`exit_on_sigterm` installs one that turns SIGTERM into ``SystemExit``, so
  ``finally`` blocks and atexit run. Processes call it once at start-up (it is a
  process-wide decision, so the writer does not make it behind their back).
"""

from __future__ import annotations

import atexit
import os
import signal
import struct
import threading
import time
from pathlib import Path
from types import FrameType

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["TlogWriter", "exit_on_sigterm"]

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append MAVLink messages to a .tlog file, durably (see the module docstring).

    ``write(message)`` takes a pymavlink message; one that was received or sent already
    carries its wire bytes and is logged byte for byte (same sequence number, same ids).
    One that was never packed is packed with this writer's ``system_id``/``component_id``
    and a sequence counter of its own. ``write_bytes`` logs a raw frame.

    ``timestamp_us`` defaults to the wall clock (µs since the Unix epoch), which is what
    the standard tools expect and display as dates; pass simulated time explicitly if a
    log should be indexed by it. Thread-safe.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 0.5,
        system_id: int = 1,
        component_id: int = 1,
        append: bool = False,
    ) -> None:
        if not (flush_interval_s > 0.0 and flush_interval_s <= 1.0):
            raise ValueError(
                f"flush_interval_s: must be in (0, 1] s (logs lose at most 1 s), "
                f"got {flush_interval_s!r}"
            )
        self.path = Path(path)
        self.messages_written = 0
        self._file = open(self.path, "ab" if append else "wb")  # noqa: SIM115 - closed in close()
        self._lock = threading.Lock()
        self._dirty = False
        self._closed = False
        self._packer = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._stop = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_periodically,
            args=(flush_interval_s,),
            name=f"tlog-flush:{self.path.name}",
            daemon=True,  # never keeps a process alive; atexit/close do the last flush
        )
        self._flusher.start()
        atexit.register(self.close)

    # -- writing ------------------------------------------------------------------------------
    def write(self, message: mavlink.MAVLink_message, timestamp_us: int | None = None) -> None:
        """Log ``message`` (its wire bytes, packing it first if it never was)."""
        buf = message.get_msgbuf()
        if not buf:
            with self._lock:  # the packer's sequence counter is shared state
                buf = message.pack(self._packer)
                self._packer.seq = (self._packer.seq + 1) % 256
        self.write_bytes(bytes(buf), timestamp_us)

    def write_bytes(self, frame: bytes, timestamp_us: int | None = None) -> None:
        """Log one raw MAVLink frame."""
        t = time.time_ns() // 1000 if timestamp_us is None else int(timestamp_us)
        if not 0 <= t < 1 << 64:
            raise ValueError(f"timestamp_us: must be in [0, 2^64), got {t}")
        record = _STAMP.pack(t) + frame
        with self._lock:
            if self._closed:
                raise ValueError(f"tlog {self.path}: write after close")
            self._file.write(record)
            self._dirty = True
            self.messages_written += 1

    # -- durability ---------------------------------------------------------------------------
    def flush(self) -> None:
        """Hand everything written so far to the operating system."""
        with self._lock:
            if not self._closed:
                self._file.flush()
                self._dirty = False

    def close(self) -> None:
        """Flush and close (idempotent; also run at interpreter exit)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._file.flush()
            finally:
                self._file.close()
        self._stop.set()
        if self._flusher is not threading.current_thread():
            self._flusher.join(timeout=1.0)
        atexit.unregister(self.close)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _flush_periodically(self, interval: float) -> None:
        while not self._stop.wait(interval):
            with self._lock:
                if self._closed:
                    return
                if self._dirty:
                    try:
                        self._file.flush()
                    except OSError:  # disk full etc.: keep trying; close() will report
                        continue
                    self._dirty = False


def exit_on_sigterm() -> None:
    """Make SIGTERM raise ``SystemExit(143)`` in the main thread, so cleanup runs.

    Without a handler SIGTERM ends a Python process at once: no ``finally``, no atexit,
    buffered log data lost. With this, the process unwinds as for ``sys.exit`` and every
    :class:`TlogWriter` is flushed and closed. Call from the main thread (a Python rule for
    signal handlers); a handler already installed by the application is left alone.
    """
    if signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, None):
        return

    def _raise_exit(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _raise_exit)
