"""The FC process's runtime: the plant link in lockstep (or on the wall clock), the ground
links, the logs and the stats — what :func:`ams_fc.mavlink_fc.main` runs."""

from __future__ import annotations

import contextlib
import math
import select
import signal
import sys
import time
import traceback
from types import FrameType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_common.cli import write_json_atomic, write_ready_file
from ams_fc.estimation.alignment import ground_alignment, in_flight_alignment
from ams_fc.firmware import Firmware
from ams_fc.flight_log import AttitudeSetpointLog
from ams_fc.gcs import (
    COMPONENT_ID,
    SYSTEM_ID,
    GroundLink,
    GroundProtocol,
)
from ams_fc.gcs.counters import counter_values
from ams_fc.link_latency import LatencyLevel, LatencyMonitor
from ams_fc.links import GroundSpec
from ams_fc.mavlink_fc.options import Options
from ams_fc.mavlink_fc.plant_input import PlantInput, is_time_beacon
from ams_fc.topics import (
    GpsMeasurement,
    Measurement,
    PoseMeasurement,
)
from ams_fc.ulog_writer import FirmwareUlog
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.signing import SigningPolicy, load_key
from mavlink_bridge.tlog import TlogWriter
from mavlink_bridge.transport import PeerPolicy, UdpEndpoint, fast_crc_active

__all__ = ["MAX_TIME_JUMP_US", "FcProcess"]

#: A HIL_SENSOR more than this ahead of the firmware clock restarts the firmware at the new
#: time instead of running every task over the gap (a restarted or paused simulator).
MAX_TIME_JUMP_US = 1_000_000
_IDLE_AFTER_S = 1.0  # wall time without HIL_SENSOR after which the wall-clock heartbeat runs
_STATS_PERIOD_S = 1.0
_POLL_S = 0.05
# --realtime: the plant silent for this long, the firmware runs on the wall clock instead
# (its estimator then reports the stale sensors and the failsafes act, as on hardware).
_REALTIME_SILENCE_US = 20_000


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
                            (int(m.time_usec) for m in batch if is_time_beacon(m)), default=0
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
        if not is_time_beacon(msg):  # a secondary IMU: its time does not drive the clock (PX4)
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
