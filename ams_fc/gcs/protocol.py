"""The ground protocol: one object per ``ams-fc`` process that wires the services together.

:class:`GroundProtocol` is the shared :class:`~ams_fc.gcs.context.GroundContext` (links,
firmware, home, counters, STATUSTEXT) plus the services that act on it — commands,
offboard setpoints, parameters, telemetry — and the dispatch of received messages to them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from ams_fc.firmware import Firmware
from ams_fc.gcs.commands import CommandService
from ams_fc.gcs.context import GroundContext, GroundLink, Home, Message
from ams_fc.gcs.parameters import ParameterService
from ams_fc.gcs.setpoints import OffboardInput
from ams_fc.gcs.telemetry import Telemetry

__all__ = ["GroundProtocol"]


class GroundProtocol(GroundContext):
    """PX4's ground-side MAVLink behaviour over a :class:`~ams_fc.firmware.Firmware`.

    The process calls :meth:`handle` for every message a ground link receives,
    :meth:`service` once per loop (parameter streaming, commander events) and
    :meth:`install` after every ``firmware.reset()`` (which rebuilds the scheduler).
    ``home`` may be None until the plant's first GPS fix sets it (``--home first``).
    ``plant_link`` and ``plant_rejections`` are the process's plant side (SYS_STATUS, counters).
    """

    def __init__(self, firmware: Firmware, links: Iterable[GroundLink], home: Home | None) -> None:
        super().__init__(firmware, links, home)
        self.telemetry = Telemetry(self)
        self.command_service = CommandService(self, self.telemetry)
        self.offboard = OffboardInput(self)
        self.parameters = ParameterService(self)
        self._handlers: dict[str, Callable[[GroundLink, Message], None]] = {
            "COMMAND_LONG": self.command_service.on_command_long,
            "COMMAND_INT": self.command_service.on_command_int,
            "SET_MODE": self.command_service.on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self.offboard.on_setpoint,
            "DEBUG_FLOAT_ARRAY": self.offboard.on_debug_array,
            "PARAM_REQUEST_LIST": self.parameters.on_request_list,
            "PARAM_REQUEST_READ": self.parameters.on_request_read,
            "PARAM_SET": self.parameters.on_set,
            "TIMESYNC": self.telemetry.on_timesync,
            "PING": self.telemetry.on_ping,
        }

    def install(self) -> None:
        """Register heartbeat and telemetry on the firmware's scheduler (after each reset)."""
        self.telemetry.install()

    def service(self) -> None:
        """Per loop: stream pending PARAM_VALUEs and announce commander events."""
        self.parameters.service()
        self.flush_events()

    def handle(self, link: GroundLink, msg: Message) -> None:
        """Act on one message received on ``link``."""
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if kind == "HEARTBEAT":
            link.heartbeats_received += 1
        elif handler is None:
            self.ignored[kind] += 1
        else:
            handler(link, msg)

    def send_heartbeat(self) -> None:
        self.telemetry.send_heartbeat()

    def send_sys_status(self) -> None:
        self.telemetry.send_sys_status()

    def send_counters(self) -> None:
        self.telemetry.send_counters()

    def stats(self) -> dict:
        """Counters for the process's stats file."""
        return {
            "rejected": dict(self.rejections.counts),
            "ignored": dict(self.ignored),
            "commands": dict(self.commands),
            "telemetry_errors": self.telemetry.telemetry_errors,
            "links": {
                lk.name: {
                    "peer": list(lk.endpoint.peer) if lk.endpoint.peer else None,
                    "heartbeats_received": lk.heartbeats_received,
                    "intervals_us": {str(k): v for k, v in lk.intervals_us.items()},
                    **lk.endpoint.stats.as_dict(),
                }
                for lk in self.links
            },
        }
