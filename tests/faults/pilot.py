"""A pymavlink ground pilot for the fault tests: flies the real FC as a script flies PX4.

One thread owns the connection: it receives (HEARTBEAT, STATUSTEXT, LOCAL_POSITION_NED,
COMMAND_ACK are recorded), streams the offboard position target at 20 Hz while
``streaming`` is set, and sends the commands the test thread queues. Every wait is bounded.
"""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests.helpers import HOST

POSITION_ONLY = 0b0000_1101_1111_1000  # x, y, z and yaw used
PX4_OFFBOARD = (6, 0)
PX4_AUTO_LOITER = (4, 3)
PX4_AUTO_LAND = (4, 6)


@dataclass
class Heartbeat:
    wall: float
    armed: bool
    main_mode: int
    sub_mode: int
    system_status: int


class Pilot(threading.Thread):
    def __init__(self, port: int, watch: Sequence[subprocess.Popen] = ()) -> None:
        """Listen on ``port``; ``watch``: the processes flown (their exit ends any wait)."""
        super().__init__(daemon=True)
        self._watched = tuple(watch)
        self.conn = mavutil.mavlink_connection(
            f"udpin:{HOST}:{port}", source_system=245, source_component=190
        )
        self.target_ned = (0.0, 0.0, -2.0)
        self.streaming = threading.Event()
        self.heartbeats: list[Heartbeat] = []
        self.texts: list[str] = []
        self.critical_texts: list[str] = []  # STATUSTEXT of severity CRITICAL or worse
        self.position_ned: tuple[float, float, float] | None = None
        self.acks: dict[int, int] = {}
        self._outbox: queue.Queue[mavlink.MAVLink_message] = queue.Queue()
        self._quit = threading.Event()

    # -- the thread ---------------------------------------------------------------------------
    def run(self) -> None:
        next_send = 0.0
        while not self._quit.is_set():
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            while msg is not None:
                self._record(msg)
                msg = self.conn.recv_match(blocking=False)
            if not self.heartbeats:
                continue  # the FC's address is not known yet
            while not self._outbox.empty():
                self.conn.mav.send(self._outbox.get())
            now = time.monotonic()
            if self.streaming.is_set() and now >= next_send:
                next_send = now + 0.05
                self.conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                    *self.target_ned, 0, 0, 0, 0, 0, 0, 0.0, 0.0,
                )  # fmt: skip
        self.conn.close()

    def _record(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcSystem() == 1:
            mode = int(msg.custom_mode)
            self.heartbeats.append(
                Heartbeat(
                    time.monotonic(),
                    bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                    (mode >> 16) & 0xFF,
                    (mode >> 24) & 0xFF,
                    int(msg.system_status),
                )
            )
        elif kind == "STATUSTEXT":
            self.texts.append(str(msg.text))
            if msg.severity <= mavlink.MAV_SEVERITY_CRITICAL:
                self.critical_texts.append(str(msg.text))
        elif kind == "LOCAL_POSITION_NED":
            self.position_ned = (msg.x, msg.y, msg.z)
        elif kind == "COMMAND_ACK":
            self.acks[int(msg.command)] = int(msg.result)

    # -- the test thread ----------------------------------------------------------------------
    def wait(self, what: str, done: Callable[[], bool], timeout: float = 300.0) -> float:
        """Wall seconds until ``done()``; AssertionError naming ``what`` after ``timeout``.

        The flights are lockstep, so what is awaited comes after so many *simulated*
        seconds; on a loaded machine lockstep runs well below real time, and the default
        bound is against a hang, not a pace."""
        t0 = time.monotonic()
        while not done():
            ended = [proc for proc in self._watched if proc.poll() is not None]
            if ended:  # a crashed process answers nothing: say so now, not at the bound
                codes = ", ".join(
                    f"{' '.join(map(str, p.args[:2]))} → {p.returncode}" for p in ended
                )
                raise AssertionError(f"waiting for {what}: process ended ({codes})")
            if time.monotonic() - t0 > timeout:
                raise AssertionError(f"timed out waiting for {what}; FC said {self.texts[-8:]}")
            time.sleep(0.02)
        return time.monotonic() - t0

    def command(self, command: int, *params: float, timeout: float = 10.0) -> int:
        """COMMAND_LONG; the MAV_RESULT of its COMMAND_ACK."""
        self.acks.pop(command, None)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self._outbox.put(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        self.wait(f"the answer to command {command}", lambda: command in self.acks, timeout)
        return self.acks[command]

    def heartbeat(self) -> Heartbeat:
        """The FC's latest HEARTBEAT once it is past its boot: a booting FC heartbeats
        MAV_STATE_UNINIT from the start (ams_fc/boot.py) and refuses what it cannot serve yet.
        The bound is against a hang: a loaded machine's first start compiles for minutes."""
        self.wait(
            "a heartbeat of the booted FC",
            lambda: (
                bool(self.heartbeats)
                and self.heartbeats[-1].system_status != mavlink.MAV_STATE_UNINIT
            ),
            timeout=600.0,
        )
        return self.heartbeats[-1]

    def text_seen(self, part: str) -> bool:
        """Has the FC said ``part``? (STATUSTEXT splits long texts into 50-byte chunks.)"""
        return part in "".join(self.texts)

    def critical_seen(self, part: str) -> bool:
        """Has the FC said ``part`` at severity CRITICAL (or worse)?"""
        return part in "".join(self.critical_texts)

    def take_off(self, altitude: float = 2.0, timeout: float = 120.0) -> None:
        """Stream, arm (retrying while the pre-arm checks deny), OFFBOARD, climb, settle."""
        self.heartbeat()
        self.target_ned = (0.0, 0.0, -altitude)
        self.streaming.set()
        time.sleep(0.5)  # PX4's rule: the setpoint stream flows before the switch
        deadline = time.monotonic() + timeout
        while self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != 0:  # ACCEPTED
            assert time.monotonic() < deadline, f"arming refused: {self.texts[-3:]}"
            time.sleep(0.3)
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert self.command(mavlink.MAV_CMD_DO_SET_MODE, custom, *PX4_OFFBOARD) == 0
        self.fly_to(self.target_ned, timeout)

    def fly_to(self, target_ned: tuple[float, float, float], timeout: float = 120.0) -> None:
        self.target_ned = target_ned

        def near() -> bool:
            p = self.position_ned
            return (
                p is not None and max(abs(a - b) for a, b in zip(p, target_ned, strict=True)) < 0.1
            )

        self.wait(f"the vehicle at {target_ned}", near, timeout)

    def mode(self) -> tuple[int, int]:
        hb = self.heartbeat()
        return hb.main_mode, hb.sub_mode

    def __enter__(self) -> Pilot:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._quit.set()
        self.join(timeout=5.0)
