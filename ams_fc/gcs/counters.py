"""The FC's rejection counters, by name, for NAMED_VALUE_INT and the stats file.

Every piece of input the FC refuses is counted somewhere: the transport counts what is not
an acceptable frame (:class:`~mavlink_bridge.transport.LinkStats`), the ground protocol
what is a frame but not an acceptable message (:class:`Rejections`, by ``field:reason``),
the plant side likewise. :func:`counter_values` folds them into a fixed set of names of at
most 10 characters (NAMED_VALUE_INT's ``name`` is char[10]) that the FC sends once a
second on every ground link (:func:`named_values`), so QGroundControl's MAVLink inspector,
MAVProxy (``graph NAMED_VALUE_INT[RX_BADCRC].value``) or a pymavlink script can watch them
as they watch any PX4 debug value. The same dict goes into the ``--stats`` JSON.
docs/mavlink.md lists the names.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.transport import LinkStats

__all__ = [
    "LINK_COUNTERS",
    "REASON_COUNTERS",
    "CounterSources",
    "Rejections",
    "counter_values",
    "named_values",
]

#: Transport counters, summed over the ground links: name → LinkStats field.
LINK_COUNTERS = {
    "RX_BADCRC": "bad_crc",
    "RX_GARBAGE": "bad_prefix",
    "RX_UNKNOWN": "unknown_message",
    "RX_MALFORM": "malformed",
    "RX_TRUNC": "truncated",
    "RX_SHED": "shed",
    "RX_LOST": "lost_messages",
    "RX_UNSIGN": "unsigned",
    "RX_BADSIG": "bad_signature",
    "RX_REPLAY": "replayed",
}

#: Ground-message rejections by FieldError reason: name → reason. Other reasons (wrong
#: layout, wrong type, …) are summed in RX_OTHER.
REASON_COUNTERS = {
    "RX_NAN": "not_finite",
    "RX_RANGE": "out_of_range",
    "RX_UNSUPP": "unsupported",
    "RX_TARGET": "other_target",
    "RX_STALE": "not_increasing",
    "RX_REFUSED": "refused",
}

_INT32_MAX = 2**31 - 1


class Rejections:
    """Rejected input counted by ``"<field>:<reason>"`` (``FieldError.field``/``.reason``)."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def add(self, field: str, reason: str) -> int:
        """Count one rejection; returns how many of this kind there have been."""
        key = f"{field}:{reason}"
        self.counts[key] += 1
        return self.counts[key]

    def by_reason(self) -> Counter[str]:
        """The counts summed over fields, by reason."""
        out: Counter[str] = Counter()
        for key, n in self.counts.items():
            out[key.rpartition(":")[2]] += n
        return out

    @property
    def total(self) -> int:
        return sum(self.counts.values())


@dataclass(frozen=True)
class CounterSources:
    """Where the counters come from (all live objects; read when the values are built)."""

    ground_links: tuple[LinkStats, ...]
    plant_link: LinkStats
    rejected: Rejections  # ground messages
    plant_rejected: Rejections
    commands: Counter[str]  # "COMMAND_NAME:RESULT"
    ignored: Counter[str]  # valid ground messages of a type the FC does not act on


def counter_values(src: CounterSources) -> dict[str, int]:
    """Every counter by its NAMED_VALUE_INT name (docs/mavlink.md, "Rejection counters")."""
    values = {
        name: sum(getattr(s, field) for s in src.ground_links)
        for name, field in LINK_COUNTERS.items()
    }
    by_reason = src.rejected.by_reason()
    for name, reason in REASON_COUNTERS.items():
        values[name] = by_reason.pop(reason, 0)
    values["RX_OTHER"] = sum(by_reason.values())
    values["RX_IGNORED"] = sum(src.ignored.values())
    values["CMD_UNSUP"] = sum(n for k, n in src.commands.items() if k.endswith(":UNSUPPORTED"))
    values["PL_RXERR"] = src.plant_link.receive_errors
    values["PL_REJECT"] = src.plant_rejected.total
    return values


def named_values(values: dict[str, int], time_boot_ms: int) -> Iterable[mavlink.MAVLink_message]:
    """One NAMED_VALUE_INT per counter (int32, saturated: a counter never wraps negative)."""
    t = time_boot_ms % (1 << 32)
    for name, value in values.items():
        wire = min(value, _INT32_MAX)
        yield mavlink.MAVLink_named_value_int_message(t, name.encode("ascii"), wire)
