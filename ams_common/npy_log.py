"""A growing ``.npy`` record file that is a valid array after every write (crash-safe logs).

Both processes log this way — the plant its ground truth per step, the flight controller
its setpoints — so a log can be read with a bare ``np.load`` at any instant, even while it
is being written or after the writer was killed.

Rows are buffered in memory and written when the buffer is full or ``flush_interval_s`` of
wall time has passed, whichever comes first; each write appends the rows *and then*
rewrites the row count in the fixed-size header, so the file on disk is a complete, valid
array after every write. A crash (even SIGKILL) loses at most the unwritten buffer. Trailing
bytes of a write that was cut short are beyond the header's count, so ``np.load`` ignores
them, and the next write overwrites them (rows go to their computed offset, not to the end
of the file).
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np

__all__ = ["NpyLog"]

_NPY_MAGIC = b"\x93NUMPY\x01\x00"  # format version 1.0
_NPY_HEADER_BYTES = 512  # fixed, so the row count can be rewritten in place; 64-aligned


def _npy_header(dtype: np.dtype, rows: int) -> bytes:
    """The .npy v1.0 header of a 1-D array of ``rows`` records of ``dtype``."""
    descr = np.lib.format.dtype_to_descr(dtype)
    text = f"{{'descr': {descr!r}, 'fortran_order': False, 'shape': ({rows},), }}"
    body_len = _NPY_HEADER_BYTES - len(_NPY_MAGIC) - 2  # 2: the uint16 header length
    if len(text) >= body_len:
        raise ValueError(f"dtype: too many fields for a {_NPY_HEADER_BYTES}-byte header")
    body = text.encode("latin1").ljust(body_len - 1) + b"\n"
    return _NPY_MAGIC + struct.pack("<H", body_len) + body


class NpyLog:
    """Append records of ``dtype`` to ``path``; at most ``rows_per_flush`` rows (or
    ``flush_interval_s`` wall seconds) are ever only in memory."""

    def __init__(
        self, path: str | Path, dtype: np.dtype, rows_per_flush: int, flush_interval_s: float = 0.5
    ) -> None:
        if rows_per_flush < 1:
            raise ValueError(f"rows_per_flush: must be ≥ 1, got {rows_per_flush}")
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.rows_written = 0
        self._header = _npy_header(self.dtype, 0)  # checks the dtype before creating a file
        self._buffer = np.zeros(rows_per_flush, dtype=self.dtype)
        self._pending = 0
        self._interval = flush_interval_s
        self._last_flush = time.monotonic()
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._file.write(self._header)  # a valid, empty array from the first instant
        self._file.flush()

    def append(self, row: tuple) -> None:
        """Buffer one record (a tuple in the dtype's field order); write when due."""
        self._buffer[self._pending] = row
        self._pending += 1
        if self._pending == len(self._buffer):
            self.flush()
        else:
            self.flush_if_due()

    def flush_if_due(self) -> None:
        """Write the buffer if ``flush_interval_s`` of wall time passed since the last write."""
        if self._pending and time.monotonic() - self._last_flush >= self._interval:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows, then the new row count, and hand both to the OS."""
        self._last_flush = time.monotonic()
        if not self._pending or self._file.closed:
            return
        f = self._file
        f.seek(_NPY_HEADER_BYTES + self.rows_written * self.dtype.itemsize)
        f.write(self._buffer[: self._pending].tobytes())
        f.seek(0)
        f.write(_npy_header(self.dtype, self.rows_written + self._pending))
        f.flush()  # to the OS: survives the death of this process
        self.rows_written += self._pending
        self._pending = 0

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if not self._file.closed:
            try:
                self.flush()
            finally:
                self._file.close()

    def __enter__(self) -> NpyLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
