"""`ams-fc`: the flight firmware as a process, speaking MAVLink like PX4 SITL.

    ams-fc [--plant-port 14560] [--gcs HOST:PORT[@LOCAL] ...] [--bind ADDR]
           [--mass-error D] [--vehicle-config FILE] [--param-file FILE]
           [--controller adaptive|baseline] [--home LAT,LON,ALT|first]
           [--tlog FILE] [--tlog-plant] [--ulog FILE] [--stats FILE]
           [--signing-key FILE [--allow-unsigned]] [--rx-rate N]
           [--task-fault NAME@START ...]

Links (docs/fc_process.md has the details):

* **Plant** — binds UDP ``--plant-port`` (PX4's ``simulator_mavlink -u 14560``) and
  answers the first sender. Lockstep: every HIL_SENSOR of IMU id 0 carries the simulated
  time; the FC pushes its measurements and every plant message received before it,
  advances the firmware to that time and answers with HIL_ACTUATOR_CONTROLS stamped with
  the same time. The plant waits for that answer before its next step.
* **Ground** — per ``--gcs HOST:PORT@LOCAL``, sends to HOST:PORT from local port LOCAL and
  answers whoever writes to LOCAL (PX4: 14540 from 14580 for the offboard API, 14550 from
  18570 for the GCS). The protocol lives in :mod:`ams_fc.gcs`. Each ground link parses at
  most ``--rx-rate`` datagrams per wall second (a flood beyond it is shed and counted), and
  with ``--signing-key`` it signs what it sends and refuses unsigned, forged and replayed
  input (docs/security.md).

There is no real-time mode: the firmware's clock is the plant's. While no plant sends
(before the first HIL_SENSOR, or more than a second of wall time without one) the ground
links are still served and HEARTBEAT and SYS_STATUS go out once a wall-clock second, so a
ground station connects and sees a vehicle that cannot arm yet.

SIGINT and SIGTERM end the process cleanly (exit 0): the .tlog and the stats file are
flushed and closed. The .tlog (``--tlog``) holds both directions of every ground link,
and with ``--tlog-plant`` the plant link too; it is flushed at least every 0.5 s. The
ULog flight log (``--ulog``, docs/ulog.md) is flushed as often.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import select
import signal
import sys
import time
import tomllib
import traceback
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_common import geodesy
from ams_common.cli import CliParser, write_json_atomic, write_ready_file
from ams_common.realtime import freeze_heap, request_fifo_priority
from ams_common.typed_config import from_mapping
from ams_common.vehicle import VehicleParams
from ams_fc.boot import BootBeacon
from ams_fc.estimation.alignment import ground_alignment, in_flight_alignment
from ams_fc.firmware import Firmware, FirmwareConfig
from ams_fc.flight_log import AttitudeSetpointLog
from ams_fc.gcs import (
    COMPONENT_ID,
    PX4_SITL_HOME,
    SYSTEM_ID,
    GroundLink,
    GroundProtocol,
    Home,
    Rejections,
)
from ams_fc.gcs.counters import counter_values
from ams_fc.link_latency import LatencyLevel, LatencyMonitor
from ams_fc.links import DEFAULT_GROUND, GroundSpec, add_link_arguments, link_options
from ams_fc.topics import (
    BaroMeasurement,
    EncoderMeasurement,
    GpsMeasurement,
    ImuMeasurement,
    MagMeasurement,
    Measurement,
    PoseMeasurement,
)
from ams_fc.ulog_writer import FirmwareUlog
from ams_fc.warmup import warm_up
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.signing import SigningPolicy, load_key
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.transport import PeerPolicy, UdpEndpoint, fast_crc_active

__all__ = ["FcProcess", "GroundSpec", "Options", "PlantInput", "build_firmware", "main"]

#: A HIL_SENSOR more than this ahead of the firmware clock restarts the firmware at the new
#: time instead of running every task over the gap (a restarted or paused simulator).
MAX_TIME_JUMP_US = 1_000_000
_IDLE_AFTER_S = 1.0  # wall time without HIL_SENSOR after which the wall-clock heartbeat runs
_STATS_PERIOD_S = 1.0
_POLL_S = 0.05
# --realtime: the plant silent for this long, the firmware runs on the wall clock instead
# (its estimator then reports the stale sensors and the failsafes act, as on hardware).
_REALTIME_SILENCE_US = 20_000
_MAX_PENDING = 1000  # aiding measurements waiting for a HIL_SENSOR (≈ 1 s of a busy plant)
#: Datagrams parsed per wall second and ground link. A setpoint costs ≈ 75 µs to parse and
#: handle, so 2000/s bounds a flood to ≈ 15 % of a core per link, while a ground script's
#: 100 messages per simulated second fit 20 times over.
DEFAULT_RX_RATE = 2000.0


# ---------------------------------------------------------------------------------------------
# Options
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# The firmware from the options
# ---------------------------------------------------------------------------------------------


def load_vehicle(path: Path) -> VehicleParams:
    """The vehicle of a TOML file: its ``[vehicle]`` table, or the file itself.

    Fields left out keep their defaults (Table I of the paper), so a file may say only
    what differs; unknown keys and wrong types are errors naming the field.
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"--vehicle-config {path}: {err}") from None
    table = data.get("vehicle", data)
    try:
        return from_mapping(VehicleParams, table, path="vehicle", partial=True)
    except ValueError as err:
        raise ValueError(f"--vehicle-config {path}: {err}") from None


def _param_name(fw: Firmware, path: tuple[str, ...]) -> str:
    return next(name for name, spec in fw.params.specs.items() if spec.path == path)


def build_firmware(options: Options) -> Firmware:
    """The firmware the options describe; ``ValueError`` names what is wrong."""
    vehicle = (
        VehicleParams() if options.vehicle_config is None else load_vehicle(options.vehicle_config)
    )
    try:
        nominal = vehicle.with_mass_error(options.mass_error)
    except ValueError as err:
        raise ValueError(f"--mass-error: {err}") from None
    fw = Firmware(nominal, FirmwareConfig())
    if options.param_file is not None:
        path = options.param_file
        try:
            entries = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as err:
            raise ValueError(f"--param-file {path}: {err}") from None
        for name, value in entries.items():
            if not isinstance(value, int | float):  # TOML booleans are ints: 0/1
                raise ValueError(f"--param-file {path}: {name}: must be a number, got {value!r}")
            try:
                fw.params.set(name, value)
            except (ValueError, OverflowError) as err:
                raise ValueError(f"--param-file {path}: {err}") from None
    if options.controller is not None:
        name = _param_name(fw, ("system", "controller"))
        fw.params.set(name, fw.params.specs[name].choices.index(options.controller))
    if fw.params.config.system.output != "rotors":
        raise ValueError(
            f"{_param_name(fw, ('system', 'output'))}: the MAVLink plant link carries rotor "
            "speeds (HIL_ACTUATOR_CONTROLS); wrench output needs the in-process runner"
        )
    fw.reset(0)
    for name, start_us in options.task_faults:
        try:
            fw.inject_task_fault(name, start_us)
        except ValueError as err:
            raise ValueError(f"--task-fault {err}") from None
    return fw


# ---------------------------------------------------------------------------------------------
# The plant link: messages → measurements (PX4's simulator_mavlink)
# ---------------------------------------------------------------------------------------------


class PlantInput:
    """Turns plant messages into the firmware's measurement topics.

    Aiding messages (ATT_POS_MOCAP, HIL_GPS, ARM_ENC) are queued by :meth:`take` until the
    next HIL_SENSOR, whose measurements :meth:`sensor` returns; :meth:`drain` then hands the
    queue over *restamped* with that HIL_SENSOR's time, as PX4 stamps simulator messages on
    its lockstep clock at receipt (the estimator fuses aiding data at the latest IMU time
    anyway). Decode errors are counted in :attr:`rejections` by field and reason.

    ``home`` None means "the first fix": it is set by the first HIL_GPS, and the barometer's
    zero is its first reading; otherwise altitude = ``pressure_alt`` − ``home.alt_m``.
    """

    def __init__(self, home: Home | None) -> None:
        self.home = home
        self._baro_zero = home.alt_m if home is not None else None
        self.rejections = Rejections()
        self.ignored: Counter[str] = Counter()
        self.sensors_seen: set[str] = set()
        self.pending: list[Measurement] = []
        self.joint_angles: np.ndarray | None = None  # latest encoder reading (seeding)

    def take(self, msg: mavlink.MAVLink_message) -> None:
        """Queue the measurement of one aiding message (HIL_SENSOR goes to :meth:`sensor`)."""
        kind = msg.get_type()
        try:
            if kind == "ATT_POS_MOCAP":
                pose = mm.decode_att_pos_mocap(msg)
                self._queue("pose", PoseMeasurement(pose.t_us, pose.position, pose.quaternion))
            elif kind == "HIL_GPS":
                self._queue("gps", self._gps(mm.decode_hil_gps(msg)))
            elif kind == "DEBUG_FLOAT_ARRAY" and mm.arm_message_kind(msg) is mm.ARM_ENCODERS:
                enc = mm.decode_arm_encoders(msg)
                self.joint_angles = np.array(enc.angles)
                self._queue("encoders", EncoderMeasurement(enc.t_us, enc.angles))
            else:  # ground truth (HIL_STATE_QUATERNION), heartbeats, anything else
                self.ignored[kind] += 1
        except FieldError as err:
            self.rejections.add(err.field, err.reason)

    def _queue(self, sensor: str, m: Measurement) -> None:
        self.sensors_seen.add(sensor)
        if len(self.pending) >= _MAX_PENDING:  # a plant that sends no HIL_SENSOR: stay bounded
            self.pending.pop(0)
            self.ignored["queue_overflow"] += 1
        self.pending.append(m)

    def _gps(self, fix: mm.GpsFix) -> GpsMeasurement:
        if self.home is None:
            self.home = Home(fix.lat_deg, fix.lon_deg, fix.alt_m)
        h = self.home
        p = geodesy.geodetic_to_local(
            fix.lat_deg, fix.lon_deg, fix.alt_m, h.lat_deg, h.lon_deg, h.alt_m
        )
        return GpsMeasurement(fix.t_us, p, np.array(fix.velocity))

    def sensor(self, msg: mavlink.MAVLink_message) -> list[Measurement]:
        """IMU (first: the estimator predicts before it fuses), mag and baro of a HIL_SENSOR."""
        try:
            s = mm.decode_hil_sensor(msg)
        except FieldError as err:
            self.rejections.add(err.field, err.reason)
            return []
        out: list[Measurement] = []
        if s.accel is not None and s.gyro is not None:
            self.sensors_seen.add("imu")
            out.append(ImuMeasurement(s.t_us, s.gyro, s.accel))
        elif s.accel is not None or s.gyro is not None:  # the filter needs both together
            self.rejections.add("HIL_SENSOR.fields_updated", "inconsistent")
        if s.mag is not None:
            self.sensors_seen.add("mag")
            out.append(MagMeasurement(s.t_us, s.mag))
        if s.pressure_alt_m is not None:
            if self._baro_zero is None:
                self._baro_zero = s.pressure_alt_m
            self.sensors_seen.add("baro")
            out.append(BaroMeasurement(s.t_us, s.pressure_alt_m - self._baro_zero))
        return out

    def drain(self, t_us: int) -> list[Measurement]:
        queued, self.pending = self.pending, []
        return [dataclasses.replace(m, t_us=t_us) for m in queued]


def _is_time_beacon(msg: mavlink.MAVLink_message) -> bool:
    """A HIL_SENSOR of IMU id 0: its ``time_usec`` drives the clock (PX4's rule)."""
    return msg.get_type() == "HIL_SENSOR" and int(msg.id) == 0


# ---------------------------------------------------------------------------------------------
# The process
# ---------------------------------------------------------------------------------------------


class FcProcess:
    """Sockets, the lockstep loop, logs. Construct, :meth:`run`, done (it closes itself)."""

    def __init__(self, options: Options, firmware: Firmware) -> None:
        self.options = options
        self.fw = firmware
        if options.stats is not None and not options.stats.parent.is_dir():
            raise ValueError(f"--stats {options.stats}: no such directory")
        try:
            self.tlog = TlogWriter(options.tlog, system_id=SYSTEM_ID, component_id=COMPONENT_ID)
        except OSError as err:
            raise ValueError(f"--tlog {options.tlog}: {err.strerror or err}") from None
        self.setpoint_log: AttitudeSetpointLog | None = None
        if options.setpoint_log is not None:
            try:
                self.setpoint_log = AttitudeSetpointLog(options.setpoint_log)
            except OSError as err:
                self.tlog.close()
                raise ValueError(
                    f"--setpoint-log {options.setpoint_log}: {err.strerror or err}"
                ) from None
        self.ulog: FirmwareUlog | None = None
        if options.ulog is not None:
            try:
                self.ulog = FirmwareUlog(options.ulog, firmware)
            except OSError as err:
                self.tlog.close()
                if self.setpoint_log is not None:
                    self.setpoint_log.close()
                raise ValueError(f"--ulog {options.ulog}: {err.strerror or err}") from None
        self._logged_generation = firmware.topics.attitude_setpoint.generation
        self._endpoints: list[UdpEndpoint] = []
        try:
            signing = self._signing_policy()
            # The plant link has neither defence: it is lockstep on loopback, where a rate
            # limit would throttle the simulation itself and a signature would only cost
            # time (docs/security.md).
            self.plant = self._bind(options.plant_port, None, "first", options.tlog_plant)
            links = [
                GroundLink(
                    spec.name,
                    self._bind(
                        spec.local_port,
                        spec,
                        "latest",
                        True,
                        max_rate=options.rx_rate,
                        signing=signing,
                        link_id=i,
                    ),
                )
                for i, spec in enumerate(options.ground)
            ]
        except BaseException:
            self.close()
            raise
        self.input = PlantInput(options.home)
        self.protocol = GroundProtocol(firmware, links, options.home)
        self.protocol.plant_link = self.plant.stats
        self.protocol.plant_rejections = self.input.rejections
        if self.ulog is not None:
            self.protocol.on_statustext = self.ulog.statustext
        self.protocol.install()
        self.steps = 0
        self.restarts = 0
        self.firmware_exceptions = 0  # the tasks' errors and any outside them
        self._announced_tasks: set[str] = set()  # tasks whose first error was announced
        self.output_faults = 0
        self.wall_clock_steps = 0  # --realtime: firmware runs while the plant was silent
        # --realtime: the plant link's latency against our clock (docs/network_faults.md)
        self.latency = LatencyMonitor(firmware.params.config.failsafe.link_latency_max * 1e6)
        self._latency_sync = False  # the next answer starts a waiting plant's clock
        self._started = False
        self._seeded = False
        self._applied_generation = firmware.params.generation
        self._last_sensor_wall = -math.inf
        self._last_sensor_us = 0  # time_usec of the HIL_SENSOR that arrived last
        self._newest_sensor_us = 0  # the newest HIL_SENSOR time of the batch being handled
        # --realtime: wall clock (µs) minus simulated time, the smallest seen — the sensor
        # message that travelled fastest. Lateness is measured against that mapping, so it
        # is what the link and this process add (jitter), not a constant offset.
        self._wall_offset_us = math.inf
        self._stop = False
        # --in-flight: the start is still to come; while it waits for the offboard stream
        # the answer to the plant's HIL_SENSOR of this time is held (the plant waits).
        self._in_flight_pending = options.in_flight
        self._held_us: int | None = None
        self._in_flight_refusal = ""
        try:  # an unwritable stats path is bad input: say so now, not at exit
            self.write_stats()
        except OSError as err:
            self.close()
            raise ValueError(f"--stats {options.stats}: {err.strerror or err}") from None

    @staticmethod
    def check(options: Options) -> None:
        """What the constructor would refuse in the options' files, checked before the
        warm-up so that a typo is reported at once (``ValueError``)."""
        files = (("--stats", options.stats), ("--tlog", options.tlog))
        for flag, path in (*files, ("--setpoint-log", options.setpoint_log)):
            if path is not None and not path.parent.is_dir():
                raise ValueError(f"{flag} {path}: no such directory")
        if options.signing_key is not None:
            load_key(options.signing_key)

    def _signing_policy(self) -> SigningPolicy | None:
        path = self.options.signing_key
        if path is None:
            return None
        return SigningPolicy(load_key(path), require=not self.options.allow_unsigned)

    def _bind(
        self,
        port: int,
        remote: GroundSpec | None,
        policy: PeerPolicy,
        log: bool,
        *,
        max_rate: float | None = None,
        signing: SigningPolicy | None = None,
        link_id: int = 0,
    ) -> UdpEndpoint:
        host = self.options.bind
        try:
            ep = UdpEndpoint(
                (host, port),
                None if remote is None else (remote.host, remote.port),
                peer_policy=policy,
                system_id=SYSTEM_ID,
                component_id=COMPONENT_ID,
                tlog=self.tlog if log else None,
                max_rate=max_rate,
                signing=signing,
                link_id=link_id,
            )
        except OSError as err:
            raise ValueError(f"cannot bind UDP {host}:{port}: {err.strerror or err}") from None
        self._endpoints.append(ep)
        return ep

    # -- life cycle -----------------------------------------------------------------------------
    def run(self) -> int:
        """Serve until SIGINT/SIGTERM; returns the exit status (0)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._request_stop)
        print(self._banner(), file=sys.stderr, flush=True)
        addresses = {"plant": f"{self.options.bind}:{self.plant.local_address[1]}"} | {
            lk.name: f"{self.options.bind}:{lk.endpoint.local_address[1]}"
            for lk in self.protocol.links
        }
        write_ready_file(self.options.ready_file, "ams-fc", addresses)
        next_idle = next_stats = time.monotonic()
        fds = {self.plant.fileno(): None} | {lk.endpoint.fileno(): lk for lk in self.protocol.links}
        try:
            while not self._stop:
                poll = _REALTIME_SILENCE_US * 1e-6 if self.options.realtime else _POLL_S
                ready, _, _ = select.select(list(fds), [], [], poll)
                for fd in ready:
                    link = fds[fd]
                    if link is None:
                        batch = self.plant.recv()
                        self._newest_sensor_us = max(
                            (int(m.time_usec) for m in batch if _is_time_beacon(m)), default=0
                        )
                        for msg in batch:
                            self._on_plant(msg)
                    else:
                        for msg in link.endpoint.recv():
                            self.protocol.handle(link, msg)
                self.protocol.service()
                if self.options.realtime:
                    self._run_on_wall_clock()
                if self._held_us is not None:
                    self._try_in_flight_start()
                now = time.monotonic()
                idle = now - self._last_sensor_wall > _IDLE_AFTER_S or self._held_us is not None
                if idle and now >= next_idle:
                    # No plant (yet), or the clock held for the in-flight start: keep the
                    # ground links alive on the wall clock.
                    self.protocol.send_heartbeat()
                    self.protocol.send_sys_status()
                    self.protocol.send_counters()
                    next_idle = now + 1.0
                if self.ulog is not None:
                    self.ulog.maybe_flush()
                if now >= next_stats:
                    if self.options.realtime:
                        self._check_latency()
                    with contextlib.suppress(OSError):  # a full disk must not stop the flight
                        self.write_stats()
                    next_stats = now + _STATS_PERIOD_S
        finally:
            self.close()
        return 0

    def _request_stop(self, signum: int, frame: FrameType | None) -> None:
        self._stop = True

    def close(self) -> None:
        """Write the stats, close the sockets and the log (idempotent)."""
        if hasattr(self, "protocol"):
            with contextlib.suppress(OSError):
                self.write_stats()
        for ep in self._endpoints:
            ep.close()
        self.tlog.close()
        if self.setpoint_log is not None:
            self.setpoint_log.close()
        if self.ulog is not None:
            self.ulog.close()

    def _banner(self) -> str:
        links = ", ".join(
            f"{lk.name} from :{lk.endpoint.local_address[1]}" for lk in self.protocol.links
        )
        return (
            f"ams-fc: plant on udp {self.options.bind}:{self.plant.local_address[1]} "
            f"({'realtime' if self.options.realtime else 'lockstep'}), "
            f"ground {links}; tlog {self.options.tlog}"
        )

    # -- the plant link -------------------------------------------------------------------------
    def _on_plant(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() != "HIL_SENSOR":
            self.input.take(msg)
            return
        if not _is_time_beacon(msg):  # a secondary IMU: its time does not drive the clock (PX4)
            self.input.ignored["HIL_SENSOR(id!=0)"] += 1
            return
        self._last_sensor_wall = time.monotonic()
        self._last_sensor_us = int(msg.time_usec)
        if self.options.realtime and self._started and self._held_us is None:
            self.latency.sample(time.monotonic_ns() // 1000, self._last_sensor_us)
        self._step(msg)

    def _step(self, msg: mavlink.MAVLink_message) -> None:
        """One lockstep step: measurements in, firmware to ``time_usec``, outputs back."""
        t_us = int(msg.time_usec)
        fw = self.fw
        measurements = self.input.sensor(msg)
        reset = bool(int(msg.fields_updated) & mm.HIL_SENSOR_RESET)
        if not self._started:
            self._restart(t_us, None)
        elif reset or t_us - fw.scheduler.now_us > MAX_TIME_JUMP_US:
            why = "simulation reset" if reset else "time jump"
            self._restart(t_us, f"Firmware restarted: {why} to t={t_us * 1e-6:.3f} s")
        elif t_us <= fw.scheduler.now_us:
            # Not newer than the clock. The same time is a plant's resend (our answer was
            # lost or late): answer again. An older one is a reordered or broken datagram.
            # Either way the aiding data waits for the next step and the plant is answered,
            # so a lockstep plant is never left waiting.
            if t_us == fw.scheduler.now_us:
                self.input.ignored["HIL_SENSOR(repeated time)"] += 1
            else:
                self.input.rejections.add("HIL_SENSOR.time_usec", "not_increasing")
            if self._held_us is None:
                self._reply(t_us)
            elif not self._seeded:
                self._retry_alignment(t_us, measurements)
            return
        elif fw.params.generation != self._applied_generation and not fw.commander.armed:
            self._restart(t_us, "Parameters applied (firmware rebuilt while disarmed)")
        self._push(measurements + self.input.drain(t_us))
        self.protocol.home = self.input.home
        self.protocol.sensors_seen |= self.input.sensors_seen
        wall_clock = skip_until = None
        if self.options.realtime:
            offset = time.monotonic_ns() // 1000 - t_us
            self._wall_offset_us = min(self._wall_offset_us, offset)
            wall_clock = self._wall_clock
            # Behind = newer sensor data already here (a backlog): skip what it supersedes.
            # Not the wall clock: data late on the link is not a period the plant has passed.
            skip_until = self._newest_sensor_us
        self._advance(t_us, wall_clock=wall_clock, skip_until_us=skip_until)
        self.steps += 1
        self._log_setpoint()
        if self._in_flight_pending:
            self._held_us = t_us
            self._try_in_flight_start()
        else:
            self._reply(t_us)
        self.protocol.flush_events()

    def _advance(self, t_us: int, **clock: Any) -> None:
        """The firmware to ``t_us`` (``Firmware.advance_to``'s clock options). A task's
        exception (the scheduler catches and counts it, the other tasks run on) is counted
        here and the first of each task announced: a CRITICAL STATUSTEXT, the traceback on
        stderr. A flight process must not die of a task's bug, nor hide it."""
        tasks = self.fw.scheduler.tasks
        before = sum(t.stats.errors for t in tasks)
        try:
            self.fw.advance_to(t_us, **clock)
        except Exception as err:  # outside the tasks: the same rule
            self.firmware_exceptions += 1
            if self.firmware_exceptions == 1:
                traceback.print_exc()
            self.protocol.statustext(f"Firmware error: {err}", mavlink.MAV_SEVERITY_CRITICAL)
        self.firmware_exceptions += sum(t.stats.errors for t in tasks) - before
        for t in tasks:
            if t.stats.errors and t.name not in self._announced_tasks:
                self._announced_tasks.add(t.name)
                print(f"ams-fc: task {t.name} raised:\n{t.stats.first_traceback}", file=sys.stderr)
                text = f"Firmware task {t.name} error: {t.stats.last_error}"
                self.protocol.statustext(text, mavlink.MAV_SEVERITY_CRITICAL)

    def _push(self, measurements: list[Measurement]) -> None:
        for m in measurements:
            if isinstance(m, PoseMeasurement | GpsMeasurement):
                self._seed(m)
            self.fw.push(m)

    def _retry_alignment(self, t_us: int, imu: list[Measurement]) -> None:
        """--in-flight, held at ``t_us`` without the pose or the encoders to align on (lost
        on the way): the plant repeats its t = 0 messages, so take what came with this
        repeat (``imu``: its HIL_SENSOR's samples) and run the held instant again."""
        self._push(self.input.drain(t_us))
        if self._seeded:  # the estimator starts over from the alignment: give it the IMU
            self._push(imu)
            self.fw.scheduler.reset(t_us)
            self.fw.scheduler.run_due(t_us)  # the estimator publishes the aligned state

    def _run_on_wall_clock(self) -> None:
        """--realtime with a silent plant: advance the firmware by the silence, so that
        the estimator sees its sensors go stale and the failsafes act; the outputs still go
        to the plant (a one-way failure may let them through)."""
        if not self._started or self._held_us is not None or math.isinf(self._wall_offset_us):
            return
        # Silent = no HIL_SENSOR has *arrived* for a while, and the clock moves on from the
        # last one by the silence. Not the wall clock mapped by the fastest message ever
        # (what lateness is measured on): on a link with jitter, or from a plant running
        # behind, the stream flows later than that, and a clock run ahead to it would refuse
        # every sample still in flight.
        silence_us = round((time.monotonic() - self._last_sensor_wall) * 1e6)
        now_us = self._last_sensor_us + silence_us
        if min(silence_us, now_us - self.fw.scheduler.now_us) < _REALTIME_SILENCE_US:
            return
        self._advance(now_us, wall_clock=self._wall_clock)
        self.wall_clock_steps += 1
        if self.ulog is not None:
            self.ulog.sample()
        self._reply(now_us)
        self.protocol.flush_events()

    def _wall_clock(self) -> int:
        """The wall clock on the simulated time axis (µs), for the tasks' lateness."""
        return time.monotonic_ns() // 1000 - int(self._wall_offset_us)

    def _try_in_flight_start(self) -> None:
        """--in-flight: arm in OFFBOARD at the held time once the commander accepts; then
        answer the plant. Until then the reason is announced once (and in ``--stats``)."""
        t_us = self._held_us
        assert t_us is not None
        try:
            self.fw.start_in_flight(t_us)
        except RuntimeError as err:
            if str(err) != self._in_flight_refusal:
                self._in_flight_refusal = str(err)
                self.protocol.statustext(
                    f"In-flight start waiting: {err}", mavlink.MAV_SEVERITY_INFO
                )
                self.protocol.flush_events()
            return
        self._in_flight_pending = False
        self._held_us = None
        self._wall_offset_us = math.inf  # a realtime plant starts its clock on this answer
        self._log_setpoint()
        self._latency_sync = True  # the plant was held: its clock starts with this answer
        self._reply(t_us)
        self.protocol.flush_events()

    def _log_setpoint(self) -> None:
        if self.ulog is not None:
            self.ulog.sample()
        topic = self.fw.topics.attitude_setpoint
        if self.setpoint_log is None or not topic.updated_since(self._logged_generation):
            return
        self._logged_generation = topic.generation
        with contextlib.suppress(OSError):  # a full disk must not stop the flight
            self.setpoint_log.log(topic.latest)

    def _restart(self, t_us: int, announcement: str | None) -> None:
        """(Re)build the firmware from its parameters with the clock at ``t_us``."""
        self.fw.reset(t_us)
        self._wall_offset_us = math.inf  # the plant's clock may start anew: measure again
        self.latency.reset()
        self.latency.margin_us = self.fw.params.config.failsafe.link_latency_max * 1e6
        self._latency_sync = True  # a plant that waits for the FC starts with the next answer
        self.protocol.install()
        if self.ulog is not None:
            self.ulog.attach()
        self._started = True
        self._seeded = False
        self._applied_generation = self.fw.params.generation
        if announcement is not None:
            self.restarts += 1
            self.protocol.statustext(announcement, mavlink.MAV_SEVERITY_NOTICE)

    def _seed(self, m: PoseMeasurement | GpsMeasurement) -> None:
        if self._seeded or self.fw.commander.armed:
            return
        joints = self.input.joint_angles
        if self._in_flight_pending and (not isinstance(m, PoseMeasurement) or joints is None):
            return  # in flight the prior is the pose and the encoders, nothing less
        self._seeded = True
        try:
            if self._in_flight_pending:
                guess = in_flight_alignment(m, joints)
            else:
                guess = ground_alignment(m, joints)
        except ValueError:  # e.g. a pitch of ±90°: start from the default guess
            return
        self.fw.estimator.reset(guess)

    def _reply(self, t_us: int) -> None:
        """HIL_ACTUATOR_CONTROLS for ``t_us`` (all zero while disarmed, as PX4)."""
        fw, v = self.fw, self.fw.vehicle
        out = fw.topics.actuator_outputs.latest
        speeds = out.rotor_speeds if out is not None else np.zeros(4)
        torques = out.joint_torques if out is not None else np.zeros(2)
        limits = {"omega_max": v.rotors.omega_max, "joint_torque_limit": v.joint_torque_limit}
        try:
            reply = mm.encode_hil_actuator_controls(
                t_us, speeds, torques, armed=fw.commander.armed, **limits
            )
            self.protocol.output_fault = False
        except FieldError:  # NaN outputs: stop the motors rather than send garbage
            self.output_faults += 1
            self.protocol.output_fault = True
            reply = mm.encode_hil_actuator_controls(
                t_us, np.zeros(4), np.zeros(2), armed=False, **limits
            )
        self.plant.send(reply)
        if self._latency_sync and self.options.realtime and self._held_us is None:
            self._latency_sync = False
            self.latency.sync(time.monotonic_ns() // 1000, t_us)

    def _check_latency(self) -> None:
        """Once a wall second: report the plant link's latency, announce crossing the margin."""
        report = self.latency.report()
        if report is None:
            return
        p50, p99 = report.p50_us * 1e-3, report.p99_us * 1e-3
        self.protocol.plant_latency_ms = (p50, p99)
        if self.ulog is not None:
            self.ulog.plant_latency(self.fw.scheduler.now_us, report.p50_us, report.p99_us,
                                    report.samples)  # fmt: skip
        previous, level = self.latency.evaluate(time.monotonic_ns() // 1000)
        self.protocol.plant_link_critical = level is LatencyLevel.CRITICAL
        if level != previous:
            self.protocol.statustext(*self.latency.announcement(report))

    # -- counters -------------------------------------------------------------------------------
    def stats(self) -> dict:
        fw = self.fw
        est = fw.estimator.health.stats
        return {
            "sim_time_us": fw.scheduler.now_us,
            "lockstep_steps": self.steps,
            "restarts": self.restarts,
            "firmware_exceptions": self.firmware_exceptions,
            "output_faults": self.output_faults,
            "wall_clock_steps": self.wall_clock_steps,
            "fast_crc": fast_crc_active(),  # pymavlink's C CRC (not its Python fallback)
            "armed": fw.commander.armed,
            "mode": fw.commander.mode.name,
            "counters": counter_values(self.protocol.counter_sources()),
            "plant": {
                "peer": list(self.plant.peer) if self.plant.peer else None,
                "rejected": dict(self.input.rejections.counts),
                "ignored": dict(self.input.ignored),
                "sensors_seen": sorted(self.input.sensors_seen),
                "latency": self._latency_stats(),
                **self.plant.stats.as_dict(),
            },
            "ground": self.protocol.stats(),
            "estimator": {
                name: {"accepted": s.accepted, "gated": s.gated, "invalid": s.invalid}
                for name, s in est.items()
            },
            "tasks": {
                t.name: {
                    "runs": t.stats.runs,
                    "cpu_mean_us": round(t.stats.cpu_mean_us, 1),
                    "cpu_max_us": round(t.stats.cpu_max_s * 1e6, 1),
                    # start lateness against the wall clock (--realtime; 0 in lockstep)
                    "late_p99_us": t.stats.late_percentile_us(99.0),
                    "late_max_us": round(t.stats.late_max_us, 1),
                    "overruns": t.stats.overruns,
                    "errors": t.stats.errors,
                    "last_error": t.stats.last_error,
                    "period_us": t.period_us,
                }
                for t in fw.scheduler.tasks
            },
        }

    def _latency_stats(self) -> dict:
        """The plant link's latency (µs; --realtime only), how it is referenced, the alarm."""
        report = self.latency.report()
        return {
            "p50_us": None if report is None else round(report.p50_us, 1),
            "p99_us": None if report is None else round(report.p99_us, 1),
            "samples": 0 if report is None else report.samples,
            "synchronised": self.latency.synchronised,
            "margin_us": self.latency.margin_us,
            "level": self.latency.level.name,
        }

    def write_stats(self) -> None:
        """Replace the stats file atomically (a reader never sees half a file)."""
        path = self.options.stats
        if path is None:
            return
        write_json_atomic(path, self.stats())


def main(argv: list[str] | None = None, beacon: BootBeacon | None = None) -> int:
    """``beacon``: the boot beacon :mod:`ams_fc.boot` started on this process's ports (the
    ``ams-fc`` script); it serves them until the firmware is warm, then hands them over."""
    try:
        options = parse_args(argv)
        firmware = build_firmware(options)
        FcProcess.check(options)
    except (ValueError, SystemExit) as err:  # bad input (argparse exits 2 itself)
        if beacon is not None:
            beacon.stop()
        if isinstance(err, SystemExit):
            raise
        print(f"ams-fc: error: {err}", file=sys.stderr)
        return 2
    if not fast_crc_active():
        print("ams-fc: warning: pymavlink's C CRC (fastcrc) is missing", file=sys.stderr)
    if options.realtime:
        print(f"ams-fc: {request_fifo_priority()}", file=sys.stderr, flush=True)
    if beacon is not None:
        beacon.phase = "warming up"
    try:  # before serving: a real-time plant must not meet the kernels' first-call stall
        spent = warm_up(firmware.vehicle, firmware.params.config, firmware.external_state)
        print(f"ams-fc: warm-up {spent:.2f} s", file=sys.stderr, flush=True)
    except RuntimeError as err:  # parameters the synthetic hover cannot arm with
        print(f"ams-fc: warm-up skipped: {err}", file=sys.stderr, flush=True)
    if beacon is not None:  # the same ports (a free local port as the beacon got it)
        summary = beacon.stop()
        options = dataclasses.replace(options, ground=summary.ground)
        print(summary.line(), file=sys.stderr, flush=True)
    try:
        process = FcProcess(options, firmware)
    except ValueError as err:
        print(f"ams-fc: error: {err}", file=sys.stderr)
        return 2
    freeze_heap()  # the start-up's objects out of the collector's reach (no 40 ms pauses)
    return process.run()


if __name__ == "__main__":
    raise SystemExit(main())
