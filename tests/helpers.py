"""Small helpers the test modules share: free loopback ports, elementary rotations, and a
real `ams-fc` + `ams-plant` pair for the tests that drive standard ground tools."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import tomli_w
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from ams_common.typed_config import with_overrides
from mavlink_bridge.arm import encode_arm_setpoint
from mavlink_bridge.transport import free_udp_ports
from sim_plant.config import PlantConfig, dump_config
from tools.interrupts import terminate_with_parent
from tools.sitl_mavlink import stop_process

HOST = "127.0.0.1"


def default_sigint() -> None:
    """``preexec_fn`` of a child a test may send SIGINT: SIGINT's default disposition.

    A shell starts background jobs with SIGINT ignored and children inherit it, so a suite
    run from ``cmd &`` would otherwise start every child deaf to SIGINT."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def ignored_sigint() -> None:
    """``preexec_fn``: SIGINT ignored, as a background job starts — for the tests that a
    program promising a clean Ctrl-C keeps the promise even then."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# Elementary rotations written out by hand: an independent reference for the code's own.
def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def free_tcp_port() -> int:
    """A free TCP port on 127.0.0.1 (e.g. for mavsdk_server's gRPC)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def command(name: str, module: str) -> list[str]:
    """The installed console script, else ``python -m module``."""
    exe = shutil.which(name)
    return [exe] if exe else [sys.executable, "-m", module]


T = TypeVar("T")


async def first(stream: AsyncIterator[T], ok: Callable[[T], bool], timeout: float) -> T:
    """The first item of a MAVSDK subscription (either binding) satisfying ``ok``, within
    ``timeout`` s."""

    async def scan() -> T:
        async for item in stream:
            if ok(item):
                return item
        raise AssertionError("the stream ended")

    return await asyncio.wait_for(scan(), timeout)


@dataclass
class Sitl:
    """A running `ams-fc` + `ams-plant` pair on 127.0.0.1 (see :func:`sitl`)."""

    ground_ports: list[int]  # one per FC ground link: where the FC sends, a client listens
    stats: Path  # the FC's --stats JSON
    truth: Path  # the plant's --truth-log
    fc: subprocess.Popen
    plant: subprocess.Popen
    fc_ports: list[int]  # the FC's own port of each ground link (where it listens)
    plant_port: int  # the FC's plant port (where a plant sends)
    fc_started: float = 0.0  # time.monotonic() when the FC was started

    def fc_stderr(self) -> str:
        """What the FC has printed so far (its banner lines: boot, warm-up, serving)."""
        return (self.stats.parent / "fc_stderr.txt").read_text(errors="replace")

    def read_stats(self) -> dict:
        """The FC's stats file, once it exists: the FC writes it from the end of its boot
        (a first start compiles for minutes: the wait is against a hang, not a pace)."""
        booted = time.monotonic() + 600.0
        while not self.stats.exists():
            if time.monotonic() > booted:
                raise AssertionError(f"{self.stats} never appeared: the FC did not boot")
            time.sleep(0.2)
        return json.loads(self.stats.read_text())

    def wait_stats(self, ok: Callable[[dict], bool], timeout: float = 5.0) -> dict:
        """The FC's stats once ``ok`` holds (the file is rewritten every wall second, so a
        fresh state shows up there a little later); the last read if it never does. The
        file appears once the FC has booted (its warm-up compiles on a first start), so
        until then the wait is against a hang, not a pace (:meth:`read_stats`)."""
        deadline = time.monotonic() + timeout
        stats = self.read_stats()
        while not ok(stats) and time.monotonic() < deadline:
            time.sleep(0.2)
            stats = self.read_stats()
        return stats

    def truth_position_nwu(self, timeout: float = 60.0) -> np.ndarray:
        """The plant's latest logged body position, world NWU. The log is valid mid-run but
        written in chunks (a second of steps or 0.5 s of wall time): right after the start
        it may have no row yet, so this waits (up to ``timeout`` wall seconds) for one."""
        deadline = time.monotonic() + timeout
        while len(log := np.load(self.truth)) == 0:
            assert time.monotonic() < deadline, f"no row in {self.truth} within {timeout} s"
            time.sleep(0.1)
        return np.array(log["q"][-1, :3])


@contextlib.contextmanager
def sitl(
    tmp_path: Path,
    links: int = 1,
    params: dict[str, float] | None = None,
    fc_args: Sequence[str] = (),
    plant_extra: Sequence[str] = (),
    realtime: bool = False,
    fc_env: dict[str, str] | None = None,
) -> Iterator[Sitl]:
    """`ams-fc` with ``links`` ground links and `ams-plant` landed at the origin, calm.

    The plant's default configuration without the scored disturbance; the FC binds
    127.0.0.1 only, sends each link to a free port, loads ``params`` as its parameter
    file and takes ``fc_args`` as further options (e.g. ``--signing-key``); the plant waits
    for the FC (``--wait-for-fc``), logs its truth and takes ``plant_extra`` options
    (``--sensor-fault …``). ``realtime``: both on the wall clock. ``fc_env``: the FC's
    environment (e.g. an empty ``NUMBA_CACHE_DIR``: a first start). Both are stopped however
    the block ends; ``Sitl.fc_started`` is the monotonic time the FC was started at.
    """
    plant_port, *ports = free_udp_ports(1 + 2 * links)
    ground_ports, local_ports = ports[:links], ports[links:]
    config = tmp_path / "calm.toml"
    config.write_text(dump_config(with_overrides(PlantConfig(), {"disturbance.enabled": False})))
    stats, truth = tmp_path / "fc_stats.json", tmp_path / "truth.npy"
    args = ["--bind", HOST, "--plant-port", str(plant_port), *fc_args]
    for port, local in zip(ground_ports, local_ports, strict=True):
        args += ["--gcs", f"{HOST}:{port}@{local}"]
    args += ["--tlog", str(tmp_path / "fc.tlog"), "--stats", str(stats)]
    if params:
        param_file = tmp_path / "params.toml"
        param_file.write_text(tomli_w.dumps(params))
        args += ["--param-file", str(param_file)]
    plant_args = ["--fc", f"{HOST}:{plant_port}", "--config", str(config)]
    plant_args += ["--start", "landed", "--wait-for-fc", "--truth-log", str(truth)]
    # The FC's start-up (imports, warm-up) is wall time: 19 s on a machine loaded 5× over,
    # so the plant's default 30 s to hear from it is a bound a busy machine can reach.
    plant_args += ["--connect-timeout", "300"]
    plant_args += ["--stats", str(tmp_path / "plant_stats.json"), *plant_extra]
    if realtime:
        args.append("--realtime")
        plant_args.append("--realtime")
    procs: list[subprocess.Popen] = []
    worker = os.getpid()

    def child_setup() -> None:  # the tests may Ctrl-C it; it ends with a killed worker
        default_sigint()
        terminate_with_parent(worker)

    try:
        with (tmp_path / "fc_stderr.txt").open("w") as err:
            fc_started = time.monotonic()
            procs.append(
                subprocess.Popen(
                    command("ams-fc", "ams_fc.mavlink_fc") + args,
                    stderr=err,
                    preexec_fn=child_setup,
                    env=None if fc_env is None else {**os.environ, **fc_env},
                )
            )
        with (tmp_path / "plant_out.txt").open("w") as out:
            procs.append(
                subprocess.Popen(
                    command("ams-plant", "sim_plant.process") + plant_args,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    preexec_fn=child_setup,
                )
            )
        yield Sitl(
            ground_ports, stats, truth, procs[0], procs[1], local_ports, plant_port, fc_started
        )
    finally:
        for proc in reversed(procs):  # the plant first: it would wait for a dead FC
            stop_process(proc)


class ArmCompanion(threading.Thread):
    """A pymavlink client on its own FC link: streams a constant ``ARM_SP`` (which MAVSDK
    and MAVProxy cannot send) and records the FC's HEARTBEATs (armed flag, custom mode) and
    whether its SYS_STATUS reports the pre-arm checks passed (as QGroundControl's "Ready").

    It listens where the FC sends and answers from that socket, as a GCS does, so it never
    takes over the link of the tool under test.
    """

    def __init__(self, port: int, joints: tuple[float, float], rate_hz: float = 20.0) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(
            f"udpin:{HOST}:{port}", source_system=246, source_component=190
        )
        self.joints = joints
        self.period_s = 1.0 / rate_hz
        self.stop = threading.Event()
        self.heartbeats: list[tuple[float, bool, int]] = []  # (wall time, armed, custom_mode)
        self.prearm_ok = threading.Event()

    def run(self) -> None:
        next_send = 0.0
        kinds = ["HEARTBEAT", "SYS_STATUS"]
        while not self.stop.is_set():
            msg = self.conn.recv_match(type=kinds, blocking=True, timeout=self.period_s)
            if msg is not None and msg.get_srcSystem() == 1:
                if msg.get_type() == "SYS_STATUS":
                    if msg.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK:
                        self.prearm_ok.set()
                else:
                    armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.heartbeats.append((time.monotonic(), armed, int(msg.custom_mode)))
            now = time.monotonic()
            if self.heartbeats and now >= next_send:  # the FC's address is known from here on
                next_send = now + self.period_s
                self.conn.mav.send(encode_arm_setpoint(0, self.joints, (0.0, 0.0), (0.0, 0.0)))
        self.conn.close()

    def wait_armed(self, armed: bool, timeout: float) -> float:
        """Wall seconds until a HEARTBEAT with this armed state (AssertionError after
        ``timeout``)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if any(a == armed for t, a, _ in list(self.heartbeats) if t >= t0):
                return time.monotonic() - t0
            time.sleep(0.05)
        raise AssertionError(f"no HEARTBEAT with armed={armed} within {timeout} s")

    def wait_ready_to_arm(self, timeout: float) -> None:
        """Until SYS_STATUS says the pre-arm checks pass (AssertionError after ``timeout``)."""
        if not self.prearm_ok.wait(timeout):
            raise AssertionError(f"the pre-arm checks did not pass within {timeout} s")

    def __enter__(self) -> ArmCompanion:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.join(timeout=5.0)
