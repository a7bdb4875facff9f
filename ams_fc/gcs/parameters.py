"""PX4's parameter protocol over the firmware's :class:`~ams_fc.params.ParameterStore`.

PARAM_REQUEST_LIST streams every PARAM_VALUE (a burst per link and loop), PARAM_REQUEST_READ
answers one, PARAM_SET validates through the store and echoes the stored value on every
link. Integers travel **bytewise** in the float field, as PX4 sends them
(:func:`param_float_from_int32`), which MAVSDK and QGC decode for a PX4 heartbeat.
"""

from __future__ import annotations

import math
import struct
from collections import deque

from pymavlink.dialects.v20 import common as mavlink

from ams_fc.gcs.context import GroundContext, GroundLink, Message

__all__ = ["ParameterService", "int32_from_param_float", "param_float_from_int32"]

_PARAM_BURST = 20  # PARAM_VALUEs per link and service() call while streaming the list


def param_float_from_int32(value: int) -> float:
    """PX4's bytewise encoding: the int32's four bytes read as the float32 ``param_value``.

    MAVLink's parameter messages have one float field for every type; PX4 (and hence
    MAVSDK and QGC when the heartbeat says PX4) copy an INT32 parameter's bytes into it
    (``memcpy``), not its numeric value: 1 travels as 1.4e-45. ArduPilot casts instead.
    """
    return struct.unpack("<f", struct.pack("<i", value))[0]


def int32_from_param_float(value: float) -> int:
    """Inverse of :func:`param_float_from_int32` (pymavlink hands the float as a double;
    packing it back to float32 recovers the exact four bytes)."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


class ParameterService:
    """The parameter messages of every link (PARAM_REQUEST_LIST/READ, PARAM_SET)."""

    def __init__(self, ctx: GroundContext) -> None:
        self.ctx = ctx

    def service(self) -> None:
        """Per loop: stream the pending PARAM_VALUEs of each link."""
        streaming = [link for link in self.ctx.links if link.param_queue]
        if not streaming:  # the common case, at every wake-up of the FC's loop
            return
        names = self.ctx.fw.params.names()
        for link in streaming:
            for _ in range(min(_PARAM_BURST, len(link.param_queue))):
                i = link.param_queue.popleft()
                link.send(self._param_value(names[i], i, len(names)))

    def _param_value(self, name: str, index: int, count: int) -> Message:
        spec = self.ctx.fw.params.specs[name]
        value = self.ctx.fw.params.get(name)
        if spec.kind == "float":
            wire, ptype = float(value), mavlink.MAV_PARAM_TYPE_REAL32
        else:  # int, bool, enum: INT32, bit-cast (PX4)
            wire, ptype = param_float_from_int32(int(value)), mavlink.MAV_PARAM_TYPE_INT32
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), wire, ptype, count, index)

    def on_request_list(self, link: GroundLink, msg: Message) -> None:
        if not self.ctx.addressed_to_us(msg):
            return
        link.param_queue = deque(range(len(self.ctx.fw.params.names())))

    def on_request_read(self, link: GroundLink, msg: Message) -> None:
        if not self.ctx.addressed_to_us(msg):
            return
        names = self.ctx.fw.params.names()
        index = int(msg.param_index)
        name = str(msg.param_id).rstrip("\0")
        if index >= 0:
            if index >= len(names):
                self.ctx.rejections.add("PARAM_REQUEST_READ.param_index", "out_of_range")
                self.ctx.statustext(
                    f"Parameter index {index} unknown ({len(names)} parameters)",
                    mavlink.MAV_SEVERITY_WARNING,
                    [link],
                )
                return
            name = names[index]
        elif name not in self.ctx.fw.params.specs:
            self.ctx.rejections.add("PARAM_REQUEST_READ.param_id", "unsupported")
            self.ctx.statustext(f"Parameter {name!r} unknown", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        link.send(self._param_value(name, names.index(name), len(names)))

    def on_set(self, link: GroundLink, msg: Message) -> None:
        if not self.ctx.addressed_to_us(msg):
            return
        store = self.ctx.fw.params
        names = store.names()
        name = str(msg.param_id).rstrip("\0")
        if name not in store.specs:
            self.ctx.rejections.add("PARAM_SET.param_id", "unsupported")
            self.ctx.statustext(f"Parameter {name!r} unknown", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        index = names.index(name)
        try:
            value = self._param_from_wire(name, float(msg.param_value), int(msg.param_type))
            store.set(name, value)
        except ValueError as err:
            self.ctx.rejections.add("PARAM_SET.param_value", "refused")
            link.send(self._param_value(name, index, len(names)))  # unchanged
            self.ctx.statustext(f"Param {err}", mavlink.MAV_SEVERITY_WARNING, [link])
            return
        echo = self._param_value(name, index, len(names))
        for other in self.ctx.links:  # PX4 announces a change on every link
            other.send(echo)
        if self.ctx.fw.commander.armed:
            self.ctx.statustext(
                f"{name} stored; takes effect after disarming", mavlink.MAV_SEVERITY_INFO, [link]
            )

    def _param_from_wire(self, name: str, value: float, ptype: int) -> float | int:
        """The value a PARAM_SET carries, by its declared type (ValueError says why not)."""
        spec = self.ctx.fw.params.specs[name]
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            if spec.kind == "float":
                raise ValueError(f"{name}: type mismatch: REAL32 expected, got INT32")
            typed: float | int = int32_from_param_float(value)
        elif ptype == mavlink.MAV_PARAM_TYPE_REAL32:
            # A float for an integer parameter is read by value (pymavlink's param_set_send
            # sends REAL32 by default); ParameterStore.set refuses non-integers.
            if not math.isfinite(value):
                raise ValueError(f"{name}: must be finite, got {value!r}")
            typed = value
        else:
            raise ValueError(f"{name}: param_type {ptype} unsupported (REAL32 or INT32)")
        if spec.path == ("system", "output") and typed == spec.choices.index("wrench"):
            raise ValueError(
                f"{name}: wrench output cannot drive a plant over HIL_ACTUATOR_CONTROLS"
            )
        return typed
