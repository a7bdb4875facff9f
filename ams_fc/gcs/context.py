"""What every part of the ground protocol shares: identity, links, the firmware, counters.

:class:`GroundContext` is handed to each service (commands, setpoints, parameters,
telemetry): the firmware and its clock, the links, the home, the rejection counters, and
the two ways back to the ground that every service uses — STATUSTEXT and a counted,
rate-limited rejection notice.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from ams_common.geodesy import PX4_SITL_HOME, Home  # their home; still exported from here
from ams_fc.boot import COMPONENT_ID, SYSTEM_ID  # the identity, from the first heartbeat on
from ams_fc.firmware import Firmware
from ams_fc.gcs.counters import CounterSources, Rejections
from ams_fc.gcs.statustext import statustext_chunks
from mavlink_bridge.errors import FieldError
from mavlink_bridge.transport import LinkStats, UdpEndpoint

__all__ = [
    "COMPONENT_ID",
    "PX4_SITL_HOME",
    "SYSTEM_ID",
    "GroundContext",
    "GroundLink",
    "Home",
    "Message",
    "Rejections",
    "clamp_int",
    "other_target",
]

Message = mavlink.MAVLink_message

_WARN_INTERVAL_S = 1.0  # at most one STATUSTEXT per rejection kind per second (wall clock)
_STATUSTEXT_LEN = 50


class GroundLink:
    """One ground link: its endpoint and its own stream configuration (PX4: per instance).

    ``intervals_us`` holds SET_MESSAGE_INTERVAL overrides (−1 = stream off); streams not
    in it run at their default rate. ``param_queue`` holds the parameter indices still to
    send for a PARAM_REQUEST_LIST.
    """

    def __init__(self, name: str, endpoint: UdpEndpoint) -> None:
        self.name = name
        self.endpoint = endpoint
        self.intervals_us: dict[int, int] = {}
        self.next_due_us: dict[int, int] = {}
        self.param_queue: deque[int] = deque()
        self.heartbeats_received = 0

    def send(self, message: Message) -> bool:
        return self.endpoint.send(message)

    def send_many(self, messages: Sequence[Message]) -> bool:
        """``messages`` in one datagram (what falls due at one instant)."""
        return self.endpoint.send_many(messages)


def other_target(msg: Message) -> str | None:
    """The target field that addresses another system or component, else None.

    PX4 checks every targeted message so: system 0 (broadcast) or ours, component 0 or
    ours; anything else is meant for another vehicle on the same network and is ignored.
    SET_MODE has no target component.
    """
    if int(msg.target_system) not in (0, SYSTEM_ID):
        return "target_system"
    if int(getattr(msg, "target_component", 0)) not in (0, COMPONENT_ID):
        return "target_component"
    return None


def clamp_int(value: float, lo: int, hi: int) -> int:
    return int(min(max(round(value), lo), hi))


class GroundContext:
    """The state the ground services share (see the module docstring).

    ``home`` may be None until the plant's first GPS fix sets it (``--home first``);
    ``sensors_seen``, ``output_fault``, ``plant_link`` and ``plant_rejections`` are the
    process's plant side, reported in SYS_STATUS and the rejection counters.
    """

    def __init__(self, firmware: Firmware, links: Iterable[GroundLink], home: Home | None) -> None:
        self.fw = firmware
        self.links = list(links)
        self.home = home
        self.rejections = Rejections()
        self.ignored: Counter[str] = Counter()  # messages we do not act on, by type
        self.commands: Counter[str] = Counter()  # "COMMAND_NAME:RESULT"
        self.sensors_seen: set[str] = set()  # filled by the plant side (SYS_STATUS present)
        self.plant_link = LinkStats()  # the process puts its plant endpoint's stats here
        self.plant_rejections = Rejections()  # and its plant decoder's rejections
        self.output_fault = False  # the process sets it when the outputs were not finite
        # The plant link's latency (p50, p99) in ms, None until measured (--realtime), and
        # whether it has exceeded the delay margin long enough for HEARTBEAT CRITICAL.
        self.plant_latency_ms: tuple[float, float] | None = None
        self.plant_link_critical = False
        # Sees every STATUSTEXT (text, MAV_SEVERITY): the process logs them (ULog 'L').
        self.on_statustext: Callable[[str, int], None] | None = None
        self._text_id = 0
        self._warned: dict[str, float] = {}

    @property
    def now_us(self) -> int:
        """The firmware's clock (simulated time in lockstep)."""
        return self.fw.scheduler.now_us

    def statustext(
        self, text: str, severity: int, links: Iterable[GroundLink] | None = None
    ) -> None:
        """STATUSTEXT, split into MAVLink 2 chunks (id, chunk_seq) beyond 50 bytes."""
        if self.on_statustext is not None:
            self.on_statustext(text, severity)
        chunks = statustext_chunks(text, _STATUSTEXT_LEN)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 65535 + 1
            text_id = self._text_id
        targets = self.links if links is None else list(links)
        for seq, chunk in enumerate(chunks):
            msg = mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
            for link in targets:
                link.send(msg)

    def flush_events(self) -> None:
        """Commander announcements → STATUSTEXT on every link (PX4's mavlink_log)."""
        events = self.fw.commander.events
        while events:
            text = events.pop(0)
            critical = text.startswith("Failsafe") or "denied" in text
            severity = mavlink.MAV_SEVERITY_CRITICAL if critical else mavlink.MAV_SEVERITY_INFO
            self.statustext(text, severity)

    def counter_sources(self) -> CounterSources:
        return CounterSources(
            tuple(lk.endpoint.stats for lk in self.links),
            self.plant_link,
            self.rejections,
            self.plant_rejections,
            self.commands,
            self.ignored,
        )

    def addressed_to_us(self, msg: Message) -> bool:
        """True if ``msg`` is for us or broadcast; else counted (``<MSG>.target_system:
        other_target``) and False. No STATUSTEXT: on a shared network another vehicle's
        traffic is normal, not an error of the sender."""
        field = other_target(msg)
        if field is None:
            return True
        self.rejections.add(f"{msg.get_type()}.{field}", "other_target")
        return False

    def reject(self, link: GroundLink, err: FieldError, what: str) -> None:
        """Count a rejected input; tell the sender, at most once a second per kind."""
        n = self.rejections.add(err.field, err.reason)
        key = f"{err.field}:{err.reason}"
        now = time.monotonic()
        if now - self._warned.get(key, -math.inf) >= _WARN_INTERVAL_S:
            self._warned[key] = now
            self.statustext(
                f"{what} rejected: {err} ({n} so far)", mavlink.MAV_SEVERITY_WARNING, [link]
            )
