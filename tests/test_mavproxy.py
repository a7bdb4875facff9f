"""MAVProxy, headless, against the real `ams-plant` + `ams-fc` (docs/fc_process.md).

MAVProxy (PyPI ``MAVProxy``) connects as it connects to PX4 SITL, reads the PX4 mode from
the heartbeat (it prints ``POSCTL``), arms with ``arm throttle``, waits 10 s and disarms
with ``disarm``, its commands written to its standard input. Armed without a take-off the
vehicle idles on the ground (PX4's take-off handling: it must not lift, and the disarm is
accepted as landed). A pymavlink companion on the FC's second link sees the HEARTBEAT
armed flag change, the plant's truth shows the height, the FC's stats count the commands.
"""

from __future__ import annotations

import math
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from tests.helpers import HOST, ArmCompanion, sitl, stop_process

MAVPROXY = shutil.which("mavproxy.py")
pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is not installed")

JOINTS = (math.radians(20.0), math.radians(30.0))  # see tests/test_mavsdk.py
TIMEOUT_S = 30.0
BOOT_TIMEOUT_S = 900.0  # the FC heartbeats while it boots; a cold numba cache takes minutes
ARMED_IDLE_S = 10.0  # the wait between `arm throttle` and `disarm`
LIFT_M = 0.005  # higher than this above its feet, the idle vehicle lifted (it rose 1.3 cm)


class Console:
    """MAVProxy's output, line by line, read on a thread so that waits are bounded."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip())

    def wait_for(self, text: str, timeout: float = TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy did not print {text!r} in {timeout} s: {self.seen[-20:]}")

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()


def test_mavproxy_shows_mode_arms_and_disarms(tmp_path: Path) -> None:
    with sitl(tmp_path, links=2) as sim, ArmCompanion(sim.ground_ports[1], JOINTS) as companion:
        args = [MAVPROXY, f"--master=udpin:{HOST}:{sim.ground_ports[0]}", "--no-state"]
        args += ["--source-system=255", "--target-system=1"]
        proc = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=tmp_path,
        )  # fmt: skip
        try:
            console = Console(proc)
            console.wait_for("POSCTL")  # PX4's mode name, from the custom mode
            companion.wait_armed(False, TIMEOUT_S)
            companion.wait_ready_to_arm(BOOT_TIMEOUT_S)  # booted, the estimate aligned
            z_ground = sim.truth_position_nwu()[2]
            console.send("arm throttle")
            armed_after_s = companion.wait_armed(True, TIMEOUT_S)
            time.sleep(ARMED_IDLE_S)
            z_armed = sim.truth_position_nwu()[2]  # the truth log is ≤ 0.5 s old
            console.send("disarm")
            disarmed_after_s = companion.wait_armed(False, TIMEOUT_S)
            print(f"MAVProxy: armed after {armed_after_s:.2f} s, disarmed {disarmed_after_s:.2f} s")
        finally:
            stop_process(proc)
        stats = sim.wait_stats(
            lambda st: st["ground"]["commands"].get("MAV_CMD_COMPONENT_ARM_DISARM:ACCEPTED", 0) >= 2
        )
    commands = stats["ground"]["commands"]
    assert commands.get("MAV_CMD_COMPONENT_ARM_DISARM:ACCEPTED", 0) >= 2, commands
    assert stats["armed"] is False
    assert commands.get("MAV_CMD_COMPONENT_ARM_DISARM:TEMPORARILY_REJECTED", 0) == 0, commands
    assert z_armed - z_ground < LIFT_M, (z_ground, z_armed)
