"""`ams-fc` from its first second: HEARTBEAT at boot, before the firmware is loaded.

PX4 SITL is visible at once: its HEARTBEAT stream does not wait for anything
(``HEARTBEAT.hpp``: "always send the heartbeat"), with ``system_status`` MAV_STATE_UNINIT
until the commander is ready. ``ams-fc`` first needs seconds to import numpy, scipy,
filterpy and numba and to load its compiled kernels (on the first start after an install:
to compile them, minutes on a slow machine), then warms up (:mod:`ams_fc.warmup`). So the
console script starts here, in a module that imports only the UDP layer, pymavlink and the
command line's parser (:mod:`ams_fc.mavlink_fc.options`; ``--help`` and bad options answer
before anything is bound or loaded):

* :class:`BootResponder` (no I/O) says what the ground hears meanwhile: HEARTBEAT with
  PX4's identity, POSCTL (the commander's initial mode) and MAV_STATE_UNINIT; every
  command answered TEMPORARILY_REJECTED (it will work once booted), the ones that act on
  the vehicle (arm, mode, take-off, land) with a STATUSTEXT saying why.
* :class:`BootBeacon` binds the process's ports and serves them from a thread until the
  firmware is ready: HEARTBEAT at 1 Hz on every ground link, answers, and the plant's
  socket drained — what a plant sends before the firmware runs is stale by then (a plant
  that runs free sends thousands of datagrams a second, which used to pile up to the
  socket's 2 MB), and a lockstep plant repeats its step until it is answered.
  :meth:`BootBeacon.stop` releases the ports for :class:`~ams_fc.mavlink_fc.FcProcess`.

Not served while booting: parameters, offboard setpoints, MAVLink 2 signing (a keyed link
hears unsigned boot heartbeats and its commands are refused like any other).
"""

from __future__ import annotations

import contextlib
import select
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from ams_fc.links import GroundSpec
from ams_fc.mavlink_fc.options import Options, parse_args  # light: no firmware loaded
from mavlink_bridge.transport import UdpEndpoint

__all__ = [
    "AUTOPILOT",
    "COMPONENT_ID",
    "SYSTEM_ID",
    "VEHICLE_TYPE",
    "BootBeacon",
    "BootResponder",
    "BootSummary",
    "main",
]

SYSTEM_ID = 1
COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1, PX4's autopilot component
VEHICLE_TYPE = mavlink.MAV_TYPE_QUADROTOR
AUTOPILOT = mavlink.MAV_AUTOPILOT_PX4  # tools pick PX4's modes and parameter encoding by it
#: FlightMode.POSCTL.px4_custom_mode, the commander's initial mode (tests/test_boot.py checks).
BOOT_CUSTOM_MODE = 3 << 16
_HEARTBEAT_PERIOD_S = 1.0
_POLL_S = 0.1
_DRAIN_BYTES = 65_536
#: Commands that act on the vehicle: their refusal is said (STATUSTEXT) as well as ACKed.
_EXPLAINED = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "Arming denied",
    mavlink.MAV_CMD_DO_SET_MODE: "Mode change denied",
    mavlink.MAV_CMD_NAV_TAKEOFF: "Takeoff denied",
    mavlink.MAV_CMD_NAV_LAND: "Land denied",
}


class BootResponder:
    """What the FC says while it boots (pure: messages in, messages out).

    ``phase`` names what the process is doing (in every refusal's STATUSTEXT);
    ``refused`` counts the refused commands by name.
    """

    def __init__(self) -> None:
        self.phase = "starting"
        self.refused: Counter[str] = Counter()

    def heartbeat(self) -> mavlink.MAVLink_heartbeat_message:
        return mavlink.MAVLink_heartbeat_message(
            VEHICLE_TYPE,
            AUTOPILOT,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            BOOT_CUSTOM_MODE,
            mavlink.MAV_STATE_UNINIT,
            3,
        )

    def answer(self, msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
        """The replies to one received message: COMMAND_ACK (and why) for a command to us."""
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            command = int(msg.command)
        elif kind == "SET_MODE":  # PX4 answers it as DO_SET_MODE
            command = mavlink.MAV_CMD_DO_SET_MODE
        else:
            return []
        if int(msg.target_system) not in (0, SYSTEM_ID) or int(
            getattr(msg, "target_component", 0)
        ) not in (0, COMPONENT_ID):
            return []
        entry = mavlink.enums["MAV_CMD"].get(command)
        self.refused[entry.name if entry is not None else str(command)] += 1
        replies: list[mavlink.MAVLink_message] = [
            mavlink.MAVLink_command_ack_message(
                command,
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                0,
                0,
                msg.get_srcSystem(),
                msg.get_srcComponent(),
            )
        ]
        what = _EXPLAINED.get(command)
        if what is not None:
            text = f"{what}: booting ({self.phase})".encode("ascii", "replace")[:50]
            replies.append(
                mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, text, 0, 0)
            )
        return replies


@dataclass(frozen=True)
class BootSummary:
    seconds: float  # wall time served
    heartbeats: int  # HEARTBEATs sent (all links)
    refused: dict[str, int]  # commands refused, by name
    plant_datagrams: int  # plant datagrams drained unread
    plant_bytes: int
    ground: tuple[GroundSpec, ...]  # the links, with the local ports actually bound

    def line(self) -> str:
        refused = sum(self.refused.values())
        return (
            f"ams-fc: booted in {self.seconds:.2f} s (HEARTBEAT UNINIT meanwhile: "
            f"{self.heartbeats} sent, {refused} commands refused, "
            f"{self.plant_datagrams} plant datagrams ({self.plant_bytes} B) drained)"
        )


class BootBeacon:
    """Serve the FC's ports while it boots (see the module docstring); a thread.

    Binding errors are raised by the constructor (``OSError``); the caller may then go on
    without a beacon and let the process report the port as it always does.
    """

    def __init__(self, bind: str, plant_port: int, ground: Sequence[GroundSpec]) -> None:
        self.responder = BootResponder()
        self._stop = threading.Event()
        self._start = time.monotonic()
        self._heartbeats = 0
        self.errors = 0  # received messages the responder could not answer
        self._plant_datagrams = 0
        self._plant_bytes = 0
        self._links: list[UdpEndpoint] = []
        self._plant = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._plant.bind((bind, plant_port))
            self._plant.setblocking(False)
            for spec in ground:
                self._links.append(
                    UdpEndpoint(
                        (bind, spec.local_port),
                        (spec.host, spec.port),
                        peer_policy="latest",
                        system_id=SYSTEM_ID,
                        component_id=COMPONENT_ID,
                    )
                )
        except BaseException:
            self._close()
            raise
        self._ground = tuple(
            replace(spec, local_port=ep.local_address[1])
            for spec, ep in zip(ground, self._links, strict=True)
        )
        self._thread = threading.Thread(target=self._serve, name="ams-fc boot", daemon=True)
        self._thread.start()

    @property
    def phase(self) -> str:
        return self.responder.phase

    @phase.setter
    def phase(self, text: str) -> None:
        self.responder.phase = text

    def stop(self) -> BootSummary:
        """Stop serving and release the ports; what was done meanwhile."""
        self._stop.set()
        self._thread.join()
        self._close()
        return BootSummary(
            seconds=time.monotonic() - self._start,
            heartbeats=self._heartbeats,
            refused=dict(self.responder.refused),
            plant_datagrams=self._plant_datagrams,
            plant_bytes=self._plant_bytes,
            ground=self._ground,
        )

    def _close(self) -> None:
        self._plant.close()
        for ep in self._links:
            ep.close()

    def _serve(self) -> None:
        fds = {ep.fileno(): ep for ep in self._links}
        plant_fd = self._plant.fileno()
        next_beat = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                beat = self.responder.heartbeat()
                self._heartbeats += sum(ep.send(beat) for ep in self._links)
                next_beat = now + _HEARTBEAT_PERIOD_S
            timeout = min(_POLL_S, max(0.0, next_beat - now))
            ready, _, _ = select.select([plant_fd, *fds], [], [], timeout)
            for fd in ready:
                if fd == plant_fd:
                    self._drain_plant()
                    continue
                ep = fds[fd]
                for msg in ep.recv():
                    try:
                        replies = self.responder.answer(msg)
                    except Exception:  # a message pymavlink decoded oddly: count, go on
                        self.errors += 1
                        continue
                    for reply in replies:
                        ep.send(reply)

    def _drain_plant(self) -> None:
        while True:
            try:
                n = self._plant.recv_into(_SCRATCH)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error queued on the socket: nothing to read
                return
            self._plant_datagrams += 1
            self._plant_bytes += n


_SCRATCH = bytearray(_DRAIN_BYTES)


def start_beacon(options: Options) -> BootBeacon | None:
    """A beacon on the ports ``options`` name; None if they cannot be bound (the process
    then reports it, as without a beacon)."""
    with contextlib.suppress(OSError):
        return BootBeacon(options.bind, options.plant_port, options.ground)
    return None


def main(argv: list[str] | None = None) -> int:
    """The ``ams-fc`` console script: the options (``--help`` and bad input answer here, at
    once, exit 0 or 2 before any port is bound), the beacon, then the firmware process."""
    args = sys.argv[1:] if argv is None else argv
    beacon = start_beacon(parse_args(args))
    if beacon is not None:
        beacon.phase = "loading the firmware"
    from ams_fc import mavlink_fc  # the heavy imports: numpy, scipy, numba, the kernels

    return mavlink_fc.main(args, beacon=beacon)


if __name__ == "__main__":
    raise SystemExit(main())
