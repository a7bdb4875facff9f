"""ULog encoding: PX4's flight-log format, message by message (no files, no policy).

The format is PX4's developer guide's "ULog File Format" (version 1), as pyulog reads it:

* a 16-byte header: magic ``ULog\\x01\\x12\\x35``, version 1, the start time (uint64 µs);
* the definitions section: the flag bits (``B``, first), information (``I``), formats
  (``F``) and the initial parameters (``P``);
* the data section, from the first subscription on: subscriptions (``A``), data (``D``),
  parameter changes (``P``), log messages (``L``), dropouts (``O``) and sync markers (``S``).

Every message is ``uint16 msg_size, uint8 msg_type`` and ``msg_size`` bytes, little endian.
A data message's payload is its format's fields packed without padding (pyulog unpacks
by the format's field sizes), the first field ``uint64_t timestamp`` (µs).
:mod:`ams_fc.ulog_writer` decides what is written when.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

__all__ = [
    "FILE_MAGIC",
    "SYNC_MAGIC",
    "UlogFormat",
    "add_logged",
    "data",
    "dropout",
    "file_header",
    "flag_bits",
    "format_definition",
    "info",
    "logging",
    "parameter",
    "sync",
]

FILE_MAGIC = b"ULog\x01\x12\x35"
FILE_VERSION = 1
SYNC_MAGIC = b"\x2f\x73\x13\x20\x25\x0c\xbb\x12"
_MAX_PAYLOAD = 0xFFFF  # msg_size is a uint16

#: ULog's basic types and their struct codes.
TYPE_CODES = {
    "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H", "int32_t": "i",
    "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "float": "f", "double": "d",
    "bool": "?", "char": "c",
}  # fmt: skip
_NAME = re.compile(r"[a-zA-Z_][a-zA-Z0-9_]*\Z")


@dataclass(frozen=True)
class UlogFormat:
    """A message format: ``fields`` are (type, name, array length; 0 = a scalar).

    The first field is ``uint64_t timestamp``, as ULog requires of logged messages.
    """

    name: str
    fields: tuple[tuple[str, str, int], ...]

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"ULog format name {self.name!r} is not an identifier")
        if not self.fields or self.fields[0] != ("uint64_t", "timestamp", 0):
            raise ValueError(f"{self.name}: the first field must be uint64_t timestamp")
        names = [name for _, name, _ in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: duplicate field names")
        for type_, name, length in self.fields:
            if type_ not in TYPE_CODES or not _NAME.match(name) or length < 0:
                raise ValueError(f"{self.name}: bad field {type_} {name}[{length}]")

    @property
    def definition(self) -> str:
        """The ``F`` message's text: ``name:type field;type[n] field;...``."""
        parts = (f"{t}[{n}] {f}" if n else f"{t} {f}" for t, f, n in self.fields)
        return f"{self.name}:" + "".join(f"{p};" for p in parts)

    @cached_property
    def packer(self) -> struct.Struct:
        return struct.Struct("<" + "".join(f"{n or ''}{TYPE_CODES[t]}" for t, _, n in self.fields))

    @cached_property
    def value_count(self) -> int:
        """How many scalars :meth:`pack` takes (arrays flattened)."""
        return sum(max(n, 1) for _, _, n in self.fields)

    def pack(self, values: Sequence[float | int | bool]) -> bytes:
        """The payload of a data message: ``values`` flat, in field order."""
        if len(values) != self.value_count:
            raise ValueError(f"{self.name}: {self.value_count} values expected, got {len(values)}")
        return self.packer.pack(*values)


def _message(kind: str, payload: bytes) -> bytes:
    if len(payload) > _MAX_PAYLOAD:
        raise ValueError(f"ULog {kind!r} message of {len(payload)} bytes exceeds {_MAX_PAYLOAD}")
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _key(type_: str, name: str) -> bytes:
    key = f"{type_} {name}".encode()
    if len(key) > 255:
        raise ValueError(f"ULog key {name!r} too long")
    return bytes([len(key)]) + key


def file_header(start_us: int) -> bytes:
    return FILE_MAGIC + bytes([FILE_VERSION]) + struct.pack("<Q", start_us)


def flag_bits() -> bytes:
    """``B``: no compatible or incompatible flags, no appended data (all zero)."""
    return _message("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))


def info(name: str, value: str | int | float) -> bytes:
    """``I``: a string as ``char[len]``, an int as ``int32_t``, a float as ``float``."""
    if isinstance(value, str):
        raw = value.encode()
        return _message("I", _key(f"char[{len(raw)}]", name) + raw)
    if isinstance(value, int):
        return _message("I", _key("int32_t", name) + struct.pack("<i", value))
    return _message("I", _key("float", name) + struct.pack("<f", value))


def format_definition(fmt: UlogFormat) -> bytes:
    return _message("F", fmt.definition.encode())


def parameter(name: str, value: int | float) -> bytes:
    """``P``: PX4's two parameter types, ``int32_t`` and ``float``."""
    if isinstance(value, int):
        return _message("P", _key("int32_t", name) + struct.pack("<i", value))
    return _message("P", _key("float", name) + struct.pack("<f", value))


def add_logged(msg_id: int, fmt: UlogFormat, multi_id: int = 0) -> bytes:
    """``A``: subscribe ``msg_id`` (the ids of ``D`` messages) to a format."""
    return _message("A", struct.pack("<BH", multi_id, msg_id) + fmt.name.encode())


def data(msg_id: int, payload: bytes) -> bytes:
    return _message("D", struct.pack("<H", msg_id) + payload)


def logging(severity: int, t_us: int, text: str) -> bytes:
    """``L``: a log message; ``severity`` is MAVLink's (0 emergency … 7 debug), which ULog
    stores as the ASCII digit (the Linux kernel's levels, ``'0'`` … ``'7'``)."""
    if not 0 <= severity <= 7:
        raise ValueError(f"log severity {severity} not in 0..7")
    raw = text.encode()[: _MAX_PAYLOAD - 9]
    return _message("L", struct.pack("<BQ", ord("0") + severity, t_us) + raw)


def dropout(duration_ms: int) -> bytes:
    """``O``: ``duration_ms`` of data lost (clamped to the field's uint16)."""
    return _message("O", struct.pack("<H", min(max(duration_ms, 0), 0xFFFF)))


def sync() -> bytes:
    """``S``: a marker a reader can resynchronise on after a corrupt stretch."""
    return _message("S", SYNC_MAGIC)
