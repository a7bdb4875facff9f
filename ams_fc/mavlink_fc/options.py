"""`ams-fc`'s command line: the options, parsed and checked (bad input: one line, exit 2).

Light on purpose (argparse, the link specs, the home point): :mod:`ams_fc.boot` parses with
it before the heavy imports, so ``ams-fc --help`` and a bad option answer at once.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

from ams_common.cli import CliParser
from ams_common.geodesy import PX4_SITL_HOME, Home
from ams_fc.links import DEFAULT_GROUND, GroundSpec, add_link_arguments, link_options

__all__ = ["DEFAULT_RX_RATE", "GroundSpec", "Options", "parse_args"]

#: Datagrams parsed per wall second and ground link. A setpoint costs ≈ 75 µs to parse and
#: handle, so 2000/s bounds a flood to ≈ 15 % of a core per link, while a ground script's
#: 100 messages per simulated second fit 20 times over.
DEFAULT_RX_RATE = 2000.0


@dataclass(frozen=True)
class Options:
    plant_port: int = 14560
    bind: str = "0.0.0.0"
    ground: tuple[GroundSpec, ...] = DEFAULT_GROUND
    mass_error: float = 0.0
    vehicle_config: Path | None = None
    param_file: Path | None = None
    controller: str | None = None  # None: as the parameters say (SYS_CTRL, default adaptive)
    home: Home | None = PX4_SITL_HOME  # None: the first GPS fix (and the first baro reading)
    tlog: Path = Path("ams_fc.tlog")
    tlog_plant: bool = False
    ulog: Path | None = None  # the ULog flight log (docs/ulog.md)
    stats: Path | None = None
    ready_file: Path | None = None  # written once serving (ams_common.cli.READY_KEYS)
    in_flight: bool = False  # start armed in OFFBOARD once the offboard stream flows
    setpoint_log: Path | None = None  # the outer loop's attitude setpoints (.npy)
    realtime: bool = False  # the plant runs on the wall clock: measure the tasks' lateness
    signing_key: Path | None = None  # MAVLink 2 signing on the ground links
    allow_unsigned: bool = False  # with a key: accept unsigned input (migration), not forged
    rx_rate: float = DEFAULT_RX_RATE  # datagrams parsed per wall second and ground link
    task_faults: tuple[tuple[str, int], ...] = ()  # test hook: (task, start µs) that raise


def _home(text: str) -> Home | None:
    if text == "first":
        return None
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON,ALT or 'first', got {text!r}") from None
    if not (-90.0 < lat < 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"home out of range: {text!r}")
    return Home(lat, lon, alt)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite: {text!r}")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return value


def _task_fault(text: str) -> tuple[str, int]:
    """``NAME@START`` (seconds of simulated time): the task raises from then on."""
    name, sep, start = text.partition("@")
    seconds = _finite(start) if sep else -1.0
    if not name or seconds < 0.0:
        raise argparse.ArgumentTypeError(f"expected NAME@START (s, ≥ 0), got {text!r}")
    return name, round(seconds * 1e6)


def parse_args(argv: list[str] | None = None) -> Options:
    p = CliParser(
        prog="ams-fc",
        description="The flight firmware as a process, speaking "
        "MAVLink like PX4 SITL (lockstep with the plant).",
    )
    add_link_arguments(p)
    p.add_argument(
        "--mass-error",
        type=_finite,
        default=0.0,
        metavar="D",
        help="nominal model = vehicle with every mass × (1 + D) (default 0)",
    )
    p.add_argument(
        "--vehicle-config",
        type=Path,
        metavar="FILE",
        help="TOML with the vehicle (a [vehicle] table, e.g. config/default.toml)",
    )
    p.add_argument(
        "--param-file",
        type=Path,
        metavar="FILE",
        help="TOML of NAME = value parameters (e.g. tools/params/paper.toml)",
    )
    p.add_argument(
        "--controller",
        choices=["adaptive", "baseline"],
        help="sets SYS_CTRL after the parameter file (default: adaptive)",
    )
    p.add_argument(
        "--home",
        type=_home,
        default=PX4_SITL_HOME,
        metavar="LAT,LON,ALT|first",
        help="geodetic origin of the local frame (default PX4 SITL's 47.397742,"
        "8.545594,488); 'first': the first GPS fix and the first baro reading",
    )
    p.add_argument(
        "--tlog",
        type=Path,
        default=Path("ams_fc.tlog"),
        metavar="FILE",
        help="telemetry log of the ground links (default ams_fc.tlog)",
    )
    p.add_argument("--tlog-plant", action="store_true", help="log the plant link too")
    p.add_argument(
        "--ulog",
        type=Path,
        metavar="FILE",
        help="ULog flight log (.ulg, PX4's format: pyulog, Flight Review, PlotJuggler read it)",
    )
    p.add_argument(
        "--stats",
        type=Path,
        metavar="FILE",
        help="JSON counters (rejections, commands, links), rewritten every second and at exit",
    )
    p.add_argument(
        "--ready-file",
        type=Path,
        metavar="FILE",
        help="written (JSON: program, pid, addresses) once the FC serves the plant and "
        "the ground links: a launcher waits for it instead of reading the log",
    )
    p.add_argument(
        "--in-flight",
        action="store_true",
        help="the run starts in the air (a scenario's initial hover, plant --start hover): "
        "align the estimator on the first pose and encoders, then arm in OFFBOARD as soon as "
        "an offboard setpoint stream flows; the first answer to the plant waits for that",
    )
    p.add_argument(
        "--setpoint-log",
        type=Path,
        metavar="FILE",
        help="every attitude setpoint of the outer loop (.npy; what scoring compares φ, θ to)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="the plant steps on the wall clock (ams-plant --realtime): every task's start "
        "is measured against the wall clock — lateness p99/max and overruns in --stats",
    )
    p.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing on the ground links: FILE holds the 32-byte key as 64 hex "
        "digits, mode 600 (docs/security.md); unsigned commands and setpoints are refused",
    )
    p.add_argument(
        "--allow-unsigned",
        action="store_true",
        help="with --signing-key: also accept unsigned input (still refuse forged or "
        "replayed signatures) while ground stations are being keyed",
    )
    p.add_argument(
        "--rx-rate",
        type=_positive,
        default=DEFAULT_RX_RATE,
        metavar="N",
        help=f"datagrams parsed per wall second and ground link; a flood beyond it is "
        f"dropped and counted (default {DEFAULT_RX_RATE:g})",
    )
    p.add_argument(
        "--task-fault",
        type=_task_fault,
        action="append",
        default=[],
        metavar="NAME@START",
        help="test hook: firmware task NAME (estimator, commander, outer, inner, mixer) "
        "raises at every run from START s of simulated time (repeatable; docs/faults.md)",
    )
    a = p.parse_args(argv)
    if a.allow_unsigned and a.signing_key is None:
        p.error("--allow-unsigned needs --signing-key")
    bind, plant_port, ground = link_options(a)
    return Options(
        plant_port=plant_port,
        bind=bind,
        ground=ground,
        mass_error=a.mass_error,
        vehicle_config=a.vehicle_config,
        param_file=a.param_file,
        controller=a.controller,
        home=a.home,
        tlog=a.tlog,
        tlog_plant=a.tlog_plant,
        ulog=a.ulog,
        stats=a.stats,
        ready_file=a.ready_file,
        in_flight=a.in_flight,
        setpoint_log=a.setpoint_log,
        realtime=a.realtime,
        signing_key=a.signing_key,
        allow_unsigned=a.allow_unsigned,
        rx_rate=a.rx_rate,
        task_faults=tuple(a.task_fault),
    )
