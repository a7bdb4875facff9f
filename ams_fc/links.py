"""The FC process's UDP links as options: the plant port, the ground links, the bind address.

Shared by :mod:`ams_fc.mavlink_fc` (the full command line) and :mod:`ams_fc.boot` (which
binds the same ports before the firmware is loaded), so it imports nothing heavy.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

__all__ = ["DEFAULT_GROUND", "GroundSpec", "add_link_arguments", "link_options", "port_number"]


@dataclass(frozen=True)
class GroundSpec:
    """One ground link: send to ``host:port`` from ``local_port`` (0 = any free port)."""

    host: str
    port: int
    local_port: int

    @property
    def name(self) -> str:
        return f"{self.host}:{self.port}"


#: PX4 SITL's two links: the offboard API (MAVSDK) and the GCS (QGroundControl).
DEFAULT_GROUND = (GroundSpec("127.0.0.1", 14540, 14580), GroundSpec("127.0.0.1", 14550, 18570))
DEFAULT_PLANT_PORT = 14560  # PX4's simulator_mavlink -u 14560
DEFAULT_BIND = "0.0.0.0"


def port_number(text: str, *, allow_zero: bool = False) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not (0 if allow_zero else 1) <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range: {port}")
    return port


def _ground_spec(text: str) -> GroundSpec:
    """``HOST:PORT`` or ``HOST:PORT@LOCAL`` (LOCAL defaults to 0: a free port)."""
    remote, _, local = text.partition("@")
    host, sep, port = remote.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT[@LOCAL], got {text!r}")
    return GroundSpec(host, port_number(port), port_number(local, allow_zero=True) if local else 0)


def add_link_arguments(p: argparse.ArgumentParser) -> None:
    """``--plant-port``, ``--gcs`` (repeatable) and ``--bind``."""
    p.add_argument(
        "--plant-port",
        type=port_number,
        default=DEFAULT_PLANT_PORT,
        help="UDP port the plant sends to (default 14560, PX4's simulator port)",
    )
    p.add_argument(
        "--gcs",
        type=_ground_spec,
        action="append",
        metavar="HOST:PORT[@LOCAL]",
        help="a ground link: send to HOST:PORT from local port LOCAL (repeatable; "
        "default 127.0.0.1:14540@14580 and 127.0.0.1:14550@18570, as PX4 SITL)",
    )
    p.add_argument(
        "--bind",
        default=DEFAULT_BIND,
        metavar="ADDR",
        help="local address of every socket (default 0.0.0.0, as PX4)",
    )


def link_options(a: argparse.Namespace) -> tuple[str, int, tuple[GroundSpec, ...]]:
    """(bind address, plant port, ground links) of parsed :func:`add_link_arguments`."""
    return a.bind, a.plant_port, tuple(a.gcs) if a.gcs else DEFAULT_GROUND
