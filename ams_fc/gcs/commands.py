"""Commands: COMMAND_LONG, COMMAND_INT and SET_MODE → the commander, and their COMMAND_ACK.

Every command addressed to us gets exactly one COMMAND_ACK: ``UNSUPPORTED`` for a command
not implemented here, ``DENIED`` for a malformed argument, and for the commander's own
refusals the verdict it gives (``TEMPORARILY_REJECTED``: the state may change, PX4's
answer to a failed pre-arm check; ``DENIED``: never in this configuration). The reason
follows as STATUSTEXT, as PX4's ``mavlink_log_critical`` does; messages a command asks
for (REQUEST_MESSAGE) follow the ACK.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from ams_fc.commander import Answer, FlightMode, Verdict
from ams_fc.gcs.context import GroundContext, GroundLink, Message
from ams_fc.gcs.telemetry import HEARTBEAT_HZ, TICK_US, Telemetry

__all__ = ["CommandService", "Reply"]

FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm/disarm without checks (PX4, ArduPilot)

_OK = mavlink.MAV_RESULT_ACCEPTED
_LATER = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
_DENIED = mavlink.MAV_RESULT_DENIED
_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
_VERDICT_RESULTS = {
    Verdict.ACCEPTED: _OK,
    Verdict.TEMPORARILY_REJECTED: _LATER,
    Verdict.DENIED: _DENIED,
}
_RESULT_NAMES = {
    _OK: "ACCEPTED",
    _LATER: "TEMPORARILY_REJECTED",
    _DENIED: "DENIED",
    _UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED",
}


@dataclass(frozen=True)
class Reply:
    """What a command handler answers: the ACK result, an optional STATUSTEXT (why), and
    messages that follow the ACK (REQUEST_MESSAGE)."""

    result: int
    text: str | None = None
    then: tuple[Message, ...] = ()


class CommandService:
    """COMMAND_LONG / COMMAND_INT / SET_MODE of every link, answered with COMMAND_ACK."""

    def __init__(self, ctx: GroundContext, telemetry: Telemetry) -> None:
        self.ctx = ctx
        self.telemetry = telemetry
        self._handlers: dict[int, Callable[[GroundLink, Message, tuple[float, ...]], Reply]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
        }

    def on_command_long(self, link: GroundLink, msg: Message) -> None:
        params = tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8))
        self._command(link, msg, params)

    def on_command_int(self, link: GroundLink, msg: Message) -> None:
        # COMMAND_INT carries params 5 and 6 as scaled integers (lat/lon ×1e7); the commands
        # served here do not read them, so they pass as plain numbers.
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, tuple(float(p) for p in params))

    def _command(self, link: GroundLink, msg: Message, params: tuple[float, ...]) -> None:
        if not self.ctx.addressed_to_us(msg):
            return
        command = int(msg.command)
        handler = self._handlers.get(command)
        reply = Reply(_UNSUPPORTED) if handler is None else handler(link, msg, params)
        entry = mavlink.enums["MAV_CMD"].get(command)
        self._answer(link, msg, command, reply, entry.name if entry is not None else str(command))

    def _answer(
        self, link: GroundLink, msg: Message, command: int, reply: Reply, label: str
    ) -> None:
        """COMMAND_ACK to the sender, then the reason (STATUSTEXT) and any follow-ups."""
        ack = mavlink.MAVLink_command_ack_message(
            command, reply.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        link.send(ack)
        self.ctx.commands[f"{label}:{_RESULT_NAMES.get(reply.result, reply.result)}"] += 1
        if reply.text:
            ok = reply.result == _OK
            severity = mavlink.MAV_SEVERITY_INFO if ok else mavlink.MAV_SEVERITY_CRITICAL
            self.ctx.statustext(reply.text, severity, [link])
        for follow in reply.then:
            link.send(follow)
        self.ctx.flush_events()

    @staticmethod
    def _commander_reply(answer: Answer) -> Reply:
        # The commander classifies its refusals (retry may help or not); the reason goes
        # out as STATUSTEXT, an acceptance needs no words (the commander announces events).
        result = _VERDICT_RESULTS[answer.verdict]
        return Reply(result) if answer.accepted else Reply(result, answer.text)

    def _cmd_arm_disarm(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not math.isfinite(p[0]) or round(p[0]) not in (0, 1):
            return Reply(_DENIED, f"Unsupported ARM_DISARM param1: {p[0]!r}")
        force = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        c = self.ctx.fw.commander
        if round(p[0]) == 1:
            return self._commander_reply(c.arm(self.ctx.now_us, force=force))
        return self._commander_reply(c.disarm(force=force))

    def _set_mode(self, base_mode: float, main: float, sub: float) -> Reply:
        if not all(math.isfinite(v) for v in (base_mode, main, sub)):
            return Reply(_DENIED, "Mode change denied: non-finite mode numbers")
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Reply(_DENIED, "Mode change denied: only PX4 custom modes are supported")
        return self._commander_reply(
            self.ctx.fw.commander.set_px4_mode(round(main), round(sub), self.ctx.now_us)
        )

    def _cmd_set_mode(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        return self._set_mode(p[0], p[1], p[2])

    def _cmd_takeoff(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        # param7 is the target altitude AMSL, as PX4 reads it; NaN means "the default":
        # the commander's COM_TKO_ALT (PX4's MIS_TAKEOFF_ALT) above where it is.
        altitude = p[6]
        if math.isnan(altitude):
            return self._commander_reply(self.ctx.fw.commander.takeoff(self.ctx.now_us))
        if not math.isfinite(altitude):
            return Reply(_DENIED, f"Takeoff denied: altitude {altitude!r}")
        if self.ctx.home is None:  # AMSL needs the local frame's origin (--home first, no fix)
            return Reply(_LATER, "Takeoff denied: no home position yet")
        target_z = altitude - self.ctx.home.alt_m  # local NWU z is height above the home
        return self._commander_reply(self.ctx.fw.commander.takeoff(self.ctx.now_us, target_z))

    def _cmd_land(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        commander = self.ctx.fw.commander
        return self._commander_reply(commander.set_mode(FlightMode.AUTO_LAND, self.ctx.now_us))

    def _cmd_request_message(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not math.isfinite(p[0]):
            return Reply(_DENIED)
        wanted = round(p[0])
        if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return Reply(_OK, then=(self.telemetry.autopilot_version(),))
        if wanted == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return Reply(_OK, then=(self.telemetry.heartbeat(),))
        stream = self.telemetry.streams.get(wanted)
        if stream is None:
            return Reply(_DENIED)
        built = self.telemetry.build(stream, self.ctx.now_us)
        return Reply(_LATER) if built is None else Reply(_OK, then=(built,))

    def _cmd_capabilities(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        return Reply(_OK, then=(self.telemetry.autopilot_version(),))

    def _cmd_set_interval(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return Reply(_DENIED)
        msg_id, interval = round(p[0]), round(p[1])
        if msg_id not in self.telemetry.streams or interval < -1:
            return Reply(_DENIED)
        # Per link, as PX4's per-instance streams: the offboard API and the GCS each ask.
        if interval == 0:
            link.intervals_us.pop(msg_id, None)  # back to the default rate
        else:  # −1 switches the stream off; faster than the telemetry task is clamped
            link.intervals_us[msg_id] = interval if interval < 0 else max(interval, TICK_US)
        link.next_due_us.pop(msg_id, None)
        return Reply(_OK)

    def _cmd_get_interval(self, link: GroundLink, msg: Message, p: tuple[float, ...]) -> Reply:
        msg_id = round(p[0]) if math.isfinite(p[0]) else -1
        stream = self.telemetry.streams.get(msg_id)
        interval = 0  # "not available"
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval = round(1e6 / HEARTBEAT_HZ)
        elif stream is not None:
            interval = link.intervals_us.get(msg_id, stream.default_interval_us)
        return Reply(
            _OK, then=(mavlink.MAVLink_message_interval_message(max(msg_id, 0), interval),)
        )

    def on_set_mode(self, link: GroundLink, msg: Message) -> None:
        # PX4 turns SET_MODE into a DO_SET_MODE command, so the sender gets its ACK.
        if not self.ctx.addressed_to_us(msg):
            return
        custom = int(msg.custom_mode)
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        reply = self._set_mode(float(msg.base_mode), float(main), float(sub))
        self._answer(link, msg, mavlink.MAV_CMD_DO_SET_MODE, reply, "SET_MODE")
