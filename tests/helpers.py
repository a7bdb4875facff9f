"""Small helpers the test modules share: free loopback ports, elementary rotations, a real
plant + FC pair for ground tools."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

from ams_common.typed_config import with_overrides
from sim_plant.config import PlantConfig, dump_config

HOST = "127.0.0.1"


def free_udp_ports(n: int) -> list[int]:
    """n distinct free UDP ports on 127.0.0.1."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind((HOST, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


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


class SitlStack:
    """A real ``ams-plant`` + ``ams-fc`` pair in lockstep on free loopback ports, for ground
    tools to connect to on ``udpin:127.0.0.1:<ground_port>``. The plant starts landed at the
    origin, without the scored disturbance, for ``duration`` simulated seconds; both
    processes are killed on exit. Their output goes to ``<tmp>/fc.log`` and ``plant.log``."""

    def __init__(self, tmp: Path, duration: float = 120.0, plant_args: tuple[str, ...] = ()):
        self.tmp = tmp
        self.duration = duration
        self.plant_args = plant_args
        self.plant_port, self.ground_port, self.local_port, self.gcs_local = free_udp_ports(4)
        self.truth = tmp / "truth.npy"
        self.procs: list[subprocess.Popen] = []

    def _start(self, name: str, args: list[str]) -> None:
        log = open(self.tmp / f"{name}.log", "w")  # noqa: SIM115 - closed with the process
        self.procs.append(
            subprocess.Popen([sys.executable, "-m", *args], stdout=log, stderr=subprocess.STDOUT)
        )
        log.close()

    def __enter__(self) -> SitlStack:
        calm = self.tmp / "calm.toml"
        calm.write_text(dump_config(with_overrides(PlantConfig(), {"disturbance.enabled": False})))
        self._start("fc", [
            "ams_fc.mavlink_fc", "--bind", HOST, "--plant-port", str(self.plant_port),
            "--gcs", f"{HOST}:{self.ground_port}@{self.local_port}",
            "--gcs", f"{HOST}:{free_udp_ports(1)[0]}@{self.gcs_local}",
            "--tlog", str(self.tmp / "fc.tlog"), "--stats", str(self.tmp / "fc_stats.json"),
        ])  # fmt: skip
        self._start("plant", [
            "sim_plant.process", "--fc", f"{HOST}:{self.plant_port}", "--config", str(calm),
            "--start", "landed", "--duration", str(self.duration), "--truth-log", str(self.truth),
            *self.plant_args,
        ])  # fmt: skip
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
