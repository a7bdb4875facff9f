"""`ams-plant`'s command line: options parsed and checked, the plant and the link set up,
signals wired to a clean stop, the exit summary and the stats file."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import numpy as np

from ams_common.cli import CliParser, write_json_atomic
from ams_common.realtime import freeze_heap, request_fifo_priority
from mavlink_bridge.transport import LinkStats, UdpEndpoint, fast_crc_active
from sim_plant.config import PlantConfig, load_config
from sim_plant.faults import SENSOR_KINDS, SensorFault
from sim_plant.plant import PlantState
from sim_plant.process.runtime import (
    COMPONENT_ID,
    DEFAULT_FC,
    LOST_EXIT,
    SYSTEM_ID,
    US,
    PayloadEvent,
    PlantProcess,
    ProcessOptions,
    ProcessStats,
    RunResult,
)
from sim_plant.process.truth_log import TruthLog
from sim_plant.sensors import (
    profile,
)

__all__ = ["main", "summary_line", "write_stats"]


def summary_line(result: RunResult, stats: ProcessStats, link: LinkStats) -> str:
    """The one line printed at exit: how it ended, how fast, and every counter."""
    rtf = result.sim_time_s / result.wall_time_s if result.wall_time_s > 0 else math.inf
    return (
        f"ams-plant: {result.status}: {stats.steps} steps, sim {result.sim_time_s:.3f} s, "
        f"wall {result.wall_time_s:.3f} s, real-time factor {rtf:.2f}, "
        f"free-run steps {stats.free_run_steps}, answers {stats.answers}, "
        f"resends {stats.resends}, stale {stats.stale_answers}, "
        f"rejected {stats.rejected_answers}, ignored {stats.ignored_messages}, "
        f"unencodable {stats.unencodable}; link: sent {link.messages_sent}, "
        f"received {link.messages_received}, receive errors {link.receive_errors}, "
        f"lost {link.lost_messages}, socket errors {link.socket_errors}"
    )


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def _number(low: float, high: float, *, integer: bool = False, open_low: bool = True):
    """An argparse ``type``: a finite number in (low, high] (or [low, high])."""

    def parse(text: str) -> float | int:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, got {text!r}") from None
        below = value <= low if open_low else value < low
        if not math.isfinite(value) or below or value > high:
            bracket = "(" if open_low else "["
            raise argparse.ArgumentTypeError(f"must be in {bracket}{low:g}, {high:g}], got {text}")
        return value

    return parse


def _floats(text: str, count: int, option: str) -> tuple[float, ...]:
    """``count`` comma-separated finite numbers, else ``ValueError`` naming ``option``."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if len(values) != count:
        raise ValueError(f"{option}: expected {count} numbers, got {len(values)} in {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"{option}: must be finite, got {text!r}")
    return values


def _fc_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"--fc: expected HOST:PORT with a port in 1..65535, got {text!r}")
    try:
        socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        raise ValueError(f"--fc: cannot resolve host {host!r}") from None
    return host, int(port)


def _parser() -> CliParser:
    p = CliParser(
        prog="ams-plant",
        description="The plant as a process: lockstep SITL over MAVLink/UDP, like PX4's "
        "simulators (docs/plant_process.md).",
    )
    a = p.add_argument
    a(
        "--fc",
        default=f"{DEFAULT_FC[0]}:{DEFAULT_FC[1]}",
        metavar="HOST:PORT",
        help="where the flight controller listens (default %(default)s)",
    )
    a(
        "--config",
        metavar="FILE",
        help="complete plant configuration TOML, as "
        "config/default.toml (the scenario's disturbance goes here); default: built-in",
    )
    a("--profile", choices=["lab", "outdoor"], help="sensor profile (default: the config's)")
    a(
        "--seed",
        type=_number(0, 2**63 - 1, integer=True, open_low=False),
        help="random seed (default: the config's sim.seed)",
    )
    a(
        "--start",
        choices=["hover", "landed"],
        default="landed",
        help="initial state: at rest in the air at the hover rotor speed, or standing on the "
        "ground with the rotors stopped (default %(default)s)",
    )
    a(
        "--position",
        metavar="X,Y[,Z]",
        help="start position, m, world NWU: X,Y,Z for "
        "hover (default 0,0,1), X,Y for landed (default 0,0)",
    )
    zeta = p.add_mutually_exclusive_group()
    zeta.add_argument(
        "--zeta", metavar="Z1,Z2", help="hover start joint angles ζ₁,ζ₂, deg (default 0,0)"
    )
    zeta.add_argument(
        "--zeta-rad",
        metavar="Z1,Z2",
        help="the same in rad: what a runner passes to start exactly where an in-process "
        "run starts (a degree round trip can change the last bit)",
    )
    a(
        "--payload-mass",
        type=_number(0.0, 100.0),
        metavar="KG",
        help="payload taken by the gripper at --payload-time",
    )
    a(
        "--payload-time",
        type=_number(0.0, 1e7, open_low=False),
        metavar="S",
        help="simulated time of the payload event (default 0)",
    )
    a(
        "--duration",
        type=_number(0.0, 1e7),
        metavar="S",
        help="simulated seconds (default: until stopped)",
    )
    a(
        "--realtime",
        action="store_true",
        help="step on the wall clock with the latest command received (no lockstep)",
    )
    a(
        "--wait-for-fc",
        action="store_true",
        help="no free run: repeat the t = 0 HIL_SENSOR until an FC answers, so that no step "
        "is taken without an answer (deterministic runs)",
    )
    a("--truth-log", metavar="FILE", help="truth and command of every step (.npy)")
    a("--stats", metavar="FILE", help="the exit summary and every counter as JSON")
    a(
        "--sensor-fault",
        action="append",
        metavar="NAME@START[+DUR]",
        help=f"stop a sensor ({', '.join(SENSOR_KINDS)}) at START s of simulated time, "
        "for DUR s or for ever (repeatable; sim_plant/faults.py)",
    )
    a(
        "--truth-rate",
        type=_number(0.0, 1e6),
        default=50.0,
        metavar="HZ",
        help="HIL_STATE_QUATERNION rate (default %(default)g)",
    )
    a(
        "--exchange-rate",
        type=_number(0.0, 1e6),
        metavar="HZ",
        help="lockstep exchanges per simulated second (default: the IMU rate, 500 Hz); "
        "every sensor rate and --truth-rate must divide it (--realtime: every step)",
    )
    a(
        "--timeout",
        type=_number(0.0, 3600.0),
        default=2.0,
        metavar="S",
        help="lockstep: wall seconds without an answer before a resend (default %(default)g)",
    )
    a(
        "--resends",
        type=_number(0, 1000, integer=True, open_low=False),
        default=3,
        metavar="N",
        help="lockstep: resends of one HIL_SENSOR before giving up (default %(default)d)",
    )
    a(
        "--connect-timeout",
        type=_number(0.0, 1e6),
        default=30.0,
        metavar="S",
        help="wall seconds to wait for the first answer (default %(default)g)",
    )
    return p


@dataclass(frozen=True)
class _Setup:
    process: PlantProcess
    fc: tuple[str, int]
    description: str


def _setup(args: argparse.Namespace) -> _Setup:
    """Build the process the command line asks for; ``ValueError`` names the bad option."""
    fc = _fc_address(args.fc)
    try:
        config = load_config(args.config) if args.config else PlantConfig()
    except OSError as err:
        raise ValueError(f"--config: {err.strerror or err}: {args.config}") from None
    if args.seed is not None:
        config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, seed=args.seed))
    if args.profile is not None:
        config = dataclasses.replace(config, sensors=profile(args.profile))
    if args.start == "hover":
        position = _floats(args.position, 3, "--position") if args.position else (0.0, 0.0, 1.0)
        if args.zeta_rad:
            zeta = np.array(_floats(args.zeta_rad, 2, "--zeta-rad"))
            if np.any(np.abs(zeta) > math.pi):
                raise ValueError(f"--zeta-rad: rad in [-π, π], got {args.zeta_rad!r}")
        else:
            zeta_deg = _floats(args.zeta, 2, "--zeta") if args.zeta else (0.0, 0.0)
            if any(abs(z) > 180.0 for z in zeta_deg):
                raise ValueError(f"--zeta: degrees in [-180, 180], got {args.zeta!r}")
            zeta = np.deg2rad(zeta_deg)
        c = config.contact
        if c.enabled and position[2] + min(f[2] for f in c.feet) <= c.ground_z:
            raise ValueError(
                f"--position: a hover start at Z = {position[2]:g} m puts the landing gear "
                f"into the ground (use --start landed)"
            )
        state = PlantState.hover(config.vehicle, position=position, zeta=zeta)
        where = f"hover at ({', '.join(f'{v:g}' for v in position)}) m"
    else:
        if args.zeta or args.zeta_rad:
            raise ValueError("--zeta: only with --start hover (landed, the arm hangs at 0)")
        xy = _floats(args.position, 2, "--position") if args.position else (0.0, 0.0)
        state = PlantState.landed(config, xy=xy)
        where = f"landed at ({xy[0]:g}, {xy[1]:g}) m"
    if args.payload_time is not None and args.payload_mass is None:
        raise ValueError("--payload-time: needs --payload-mass")
    events = ()
    if args.payload_mass is not None:
        events = (PayloadEvent(round((args.payload_time or 0.0) * US), args.payload_mass),)
    options = ProcessOptions(
        duration_s=args.duration,
        realtime=args.realtime,
        timeout_s=args.timeout,
        max_resends=args.resends,
        connect_timeout_s=args.connect_timeout,
        wait_for_fc=args.wait_for_fc,
        truth_rate_hz=args.truth_rate,
        exchange_rate_hz=args.exchange_rate,
        sensor_faults=tuple(SensorFault.parse(text) for text in args.sensor_fault or ()),
    )
    try:
        process = PlantProcess(config, state, events, options)
    except ValueError as err:  # the rates checked against the config
        text = str(err).replace("truth_rate_hz:", "--truth-rate:", 1)
        raise ValueError(text.replace("exchange_rate_hz:", "--exchange-rate:", 1)) from None
    mode = "realtime" if args.realtime else "lockstep"
    description = (
        f"{where}, sensors {', '.join(config.sensors.configs())}, seed {config.sim.seed}, "
        f"{mode}, FC at {fc[0]}:{fc[1]}"
    )
    return _Setup(process, fc, description)


def _install_stop_handlers(process: PlantProcess) -> None:
    """SIGINT/SIGTERM: the first asks the loop to stop cleanly (truth log complete, summary
    printed); a second exits at once, should the loop not come round."""

    def handler(signum: int, frame: FrameType | None) -> None:
        if process.stop_requested:
            raise SystemExit(128 + signum)
        process.request_stop(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        setup = _setup(args)
    except ValueError as err:
        parser.error(str(err))
    process = setup.process
    with contextlib.ExitStack() as stack:
        log = None
        if args.truth_log:
            try:
                rows = round(1.0 / process.config.sim.dt)  # one simulated second
                log = stack.enter_context(TruthLog(args.truth_log, rows_per_flush=rows))
            except OSError as err:
                parser.error(f"--truth-log: {err.strerror or err}: {args.truth_log}")
        _install_stop_handlers(process)
        print(f"ams-plant: {setup.description}", flush=True)
        if not fast_crc_active():
            print("ams-plant: warning: pymavlink's C CRC (fastcrc) is missing", file=sys.stderr)
        if process.options.realtime:
            print(f"ams-plant: {request_fifo_priority()}", flush=True)
        process.warm_up()
        freeze_heap()  # no full-collection pauses over the start-up's objects
        link = stack.enter_context(
            UdpEndpoint.client(*setup.fc, system_id=SYSTEM_ID, component_id=COMPONENT_ID)
        )
        result = process.run(link, log)
    if result.exit_code in (1, LOST_EXIT):
        print(f"ams-plant: {result.reason}", file=sys.stderr)
    print(summary_line(result, process.stats, link.stats), flush=True)
    if process.options.realtime:
        print(f"ams-plant: step lateness {process.stats.lateness_summary()}", flush=True)
    if args.stats:
        write_stats(Path(args.stats), result, process.stats, link.stats)
    return result.exit_code


def write_stats(path: Path, result: RunResult, stats: ProcessStats, link: LinkStats) -> None:
    """The exit summary as JSON (replaced atomically: a reader never sees half a file)."""
    content = {
        "status": result.status,
        "exit_code": result.exit_code,
        "reason": result.reason,
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
        "cpu_s": time.process_time(),  # this process's CPU, start-up included
        "fast_crc": fast_crc_active(),  # pymavlink's C CRC (not its Python fallback)
        "process": stats.as_dict(),
        "link": link.as_dict(),
    }
    try:
        write_json_atomic(path, content)
    except OSError as err:
        print(f"ams-plant: --stats {path}: {err.strerror or err}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())
