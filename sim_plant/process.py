"""`ams-plant`: the physical world as a process, in lockstep with a flight controller over
MAVLink 2/UDP, the way PX4 SITL's simulators drive PX4 (docs/plant_process.md).

    ams-plant [--fc HOST:PORT] [--config FILE] [--profile lab|outdoor] [--seed N]
              [--start hover|landed] [--position X,Y[,Z]] [--zeta[-rad] Z1,Z2]
              [--payload-mass KG [--payload-time S]] [--duration S] [--realtime]
              [--wait-for-fc] [--truth-log FILE] [--truth-rate HZ] [--timeout S]
              [--resends N] [--connect-timeout S] [--exchange-rate HZ]

One exchange at simulated time t, every exchange period (in lockstep the IMU's, 2 ms by
default, ``--exchange-rate``, sim_plant/exchange.py; ``--realtime``: every step), then the
physics steps (1 kHz) up to the next:

1. send what fell due at t, each stamped t: ATT_POS_MOCAP, HIL_GPS, the ``ARM_ENC``
   DEBUG_FLOAT_ARRAY, the ground truth HIL_STATE_QUATERNION (50 Hz), and then *always*
   a HIL_SENSOR (``time_usec = t``; the IMU/mag/baro groups that are due, maybe none):
   it comes last because it is the time beacon the FC advances its clock to;
2. wait for the FC's HIL_ACTUATOR_CONTROLS for t (lockstep; resend the HIL_SENSOR after
   ``--timeout`` of silence, give up after ``--resends``);
3. for every physics step up to the next exchange: apply the payload events due, log
   truth and command, step the physics under the command (held, as the in-process run
   holds the mixer's output between inner-loop runs). Every sensor and the truth period
   are multiples of the exchange period (checked), so nothing falls due in between.

Before the first answer arrives the plant runs free on the wall clock, holding the
initial rotor speeds (PX4's simulators do not wait for an FC that is not there yet);
``--wait-for-fc`` instead holds t = 0 until an FC answers, so that no step is ever taken
without an answer (deterministic runs). ``--realtime`` runs on the wall clock throughout
with the latest command received.

The scenario-derived inputs are plain options (``--start``, ``--position``, ``--zeta*``,
``--payload-*``, and the disturbance inside ``--config``) because ``sim_plant`` may not
import ``tools``: the runner that knows the scenario (``ams-sitl --mode mavlink``) writes
the configuration file and passes the flags.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import signal
import socket
import sys
import time
from array import array
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_common.cli import CliParser, write_json_atomic
from ams_common.geodesy import local_to_geodetic
from ams_common.npy_log import NpyLog
from ams_common.realtime import freeze_heap, request_fifo_priority
from ams_common.rotations import quaternion_from_rotation
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from mavlink_bridge.transport import LinkStats, UdpEndpoint, fast_crc_active
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig, load_config
from sim_plant.exchange import exchange_period_us
from sim_plant.faults import SENSOR_KINDS, SensorFault, without_faulty
from sim_plant.plant import Plant, PlantState
from sim_plant.sensors import (
    BaroSample,
    EncoderSample,
    GpsConfig,
    GpsSample,
    ImuSample,
    MagSample,
    MocapSample,
    Sample,
    profile,
)

__all__ = [
    "TRUTH_DTYPE",
    "LinkLostError",
    "NoControllerError",
    "PayloadEvent",
    "PlantProcess",
    "ProcessOptions",
    "ProcessStats",
    "RunResult",
    "TruthLog",
    "main",
    "summary_line",
]

DEFAULT_FC = ("127.0.0.1", 14560)  # PX4's UDP simulator port; the FC binds it
SYSTEM_ID = 1
COMPONENT_ID = 51  # the simulator's component id on the link (docs/mavlink.md example)
_WAIT_SLICE_S = 0.05  # longest uninterrupted wait: bounds the reaction to SIGINT/SIGTERM
_HELLO_INTERVAL_S = 0.1  # --wait-for-fc: how often the t = 0 messages are repeated
_US = 1_000_000

# ---------------------------------------------------------------------------------------------
# Truth log: a .npy file that is valid after every flush
# ---------------------------------------------------------------------------------------------

#: One record per physics step: the state at the step's start time and the command held
#: over the step. ``answered``: in lockstep, the command is the FC's answer to the latest
#: exchange (the steps between two exchanges hold it, and are answered with it); False
#: while the command is held otherwise (free run before the first answer, a rejected
#: answer, a realtime step without news).
TRUTH_DTYPE = np.dtype(
    [
        ("t_us", "<i8"),  # µs, simulated time at the start of the step
        ("q", "<f8", (8,)),  # [X Y Z φ θ ψ ζ₁ ζ₂], m and rad (world NWU)
        ("qd", "<f8", (8,)),  # its time derivative (Euler rates)
        ("rotor_speeds", "<f8", (4,)),  # rad/s, the rotors' actual speeds (PX4 order)
        ("cmd_rotor_speeds", "<f8", (4,)),  # rad/s, commanded over [t, t + dt)
        ("cmd_joint_torques", "<f8", (2,)),  # N m, commanded over [t, t + dt)
        ("answered", "?"),  # the command answers this step's exchange (see above)
    ]
)


class TruthLog(NpyLog):
    """Ground truth and applied command per step, as a ``.npy`` file (``np.load`` reads it);
    valid after every write, so a crash loses under a second (:class:`NpyLog`)."""

    def __init__(self, path: str | Path, rows_per_flush: int, flush_interval_s: float = 0.5):
        super().__init__(path, TRUTH_DTYPE, rows_per_flush, flush_interval_s)

    def append_step(self, t_us: int, x: np.ndarray, command: RotorCommand, answered: bool) -> None:
        """Log the step starting at ``t_us`` from state ``x`` = [q, q̇, ω] under ``command``."""
        self.append(
            (t_us, x[0:8], x[8:16], x[16:20], command.rotor_speeds, command.joint_torques, answered)
        )


# ---------------------------------------------------------------------------------------------
# The process
# ---------------------------------------------------------------------------------------------


#: Exit status of a run whose simulated vehicle was lost (diverged, tumbled).
LOST_EXIT = 3


@dataclass(frozen=True)
class PayloadEvent:
    """At simulated time ``t_us`` the gripper takes a point payload of ``mass`` kg.

    Applied at the first step starting at or after ``t_us``, after the FC's answer for
    that step and before the physics step: the same instant as ``tools.sitl.run_inproc``.
    """

    t_us: int
    mass: float

    def __post_init__(self) -> None:
        if isinstance(self.t_us, bool) or not isinstance(self.t_us, int) or self.t_us < 0:
            raise ValueError(f"payload_time: must be a non-negative whole µs, got {self.t_us!r}")
        if not (math.isfinite(self.mass) and self.mass >= 0.0):
            raise ValueError(f"payload_mass: must be finite and ≥ 0 kg, got {self.mass!r}")


@dataclass(frozen=True)
class ProcessOptions:
    """How the process runs; the physics itself is the :class:`PlantConfig`."""

    duration_s: float | None = None  # simulated seconds; None = until stopped
    realtime: bool = False  # wall-clock steps, latest command (no lockstep)
    timeout_s: float = 2.0  # wall seconds of silence before a resend (lockstep)
    max_resends: int = 3  # resends of one HIL_SENSOR before giving up
    connect_timeout_s: float = 30.0  # wall seconds to wait for the first answer at all
    wait_for_fc: bool = False  # no free run: hold t = 0 until an FC answers (deterministic)
    truth_rate_hz: float = 50.0  # HIL_STATE_QUATERNION rate
    exchange_rate_hz: float | None = None  # lockstep exchanges per simulated s; None: IMU rate
    sensor_faults: tuple[SensorFault, ...] = ()  # sensors stopped in a time window

    def __post_init__(self) -> None:
        def positive(name: str, limit: float) -> None:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 < v <= limit):
                raise ValueError(f"{name}: must be in (0, {limit:g}], got {v!r}")

        if self.duration_s is not None:
            positive("duration_s", 1e7)
        positive("timeout_s", 3600.0)
        positive("connect_timeout_s", 1e6)
        positive("truth_rate_hz", 1e6)
        if self.exchange_rate_hz is not None:
            positive("exchange_rate_hz", 1e6)
        if isinstance(self.max_resends, bool) or not (
            isinstance(self.max_resends, int) and 0 <= self.max_resends <= 1000
        ):
            raise ValueError(
                f"max_resends: must be an integer in [0, 1000], got {self.max_resends!r}"
            )


@dataclass
class ProcessStats:
    """What happened on the plant's side of the link (the link's own counters are apart)."""

    steps: int = 0
    free_run_steps: int = 0  # stepped on the wall clock before the FC's first answer
    answers: int = 0  # valid HIL_ACTUATOR_CONTROLS applied
    stale_answers: int = 0  # lockstep: stamped before the step they would answer; realtime:
    # stamped before the newest command applied (a reordered link) — dropped either way
    rejected_answers: int = 0  # malformed HIL_ACTUATOR_CONTROLS (command held)
    resends: int = 0  # HIL_SENSOR sent again after a lockstep timeout
    ignored_messages: int = 0  # other message types from the FC
    unencodable: int = 0  # samples the codecs refused (a value beyond the wire's range)
    # From the FC's first answer to the end (the start-up and the wait for an FC apart):
    # simulated and wall seconds, whose ratio is the exchange's real-time factor.
    answered_sim_s: float = 0.0
    answered_wall_s: float = 0.0
    lateness_us: array = dataclasses.field(default_factory=lambda: array("d"))  # realtime

    def lateness(self) -> dict[str, float]:
        """Step lateness against the wall clock (realtime mode): mean, p99, max in µs."""
        if not self.lateness_us:
            return {}
        late = np.frombuffer(self.lateness_us, dtype=np.float64)
        return {
            "mean_us": float(late.mean()),
            "p99_us": float(np.percentile(late, 99)),
            "max_us": float(late.max()),
        }

    def lateness_summary(self) -> str:
        late = self.lateness()
        if not late:
            return "no steps"
        return (
            f"mean {late['mean_us'] * 1e-3:.3f} ms, p99 {late['p99_us'] * 1e-3:.3f} ms, "
            f"max {late['max_us'] * 1e-3:.3f} ms"
        )

    def as_dict(self) -> dict[str, Any]:
        """The counters, and the lateness summarized (the per-step array is not kept)."""
        counters = {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name != "lateness_us"
        }
        return {**counters, "lateness": self.lateness()}


class LinkLostError(RuntimeError):
    """The FC stopped answering in lockstep (after every resend)."""


class NoControllerError(RuntimeError):
    """No FC answered at all within the connect timeout."""


class _StopRequestedError(Exception):
    """SIGINT/SIGTERM arrived: unwind the loop, keep the logs."""


@dataclass(frozen=True)
class RunResult:
    """How a run ended. ``status``: done, stopped, link lost, no controller, vehicle lost
    (exit status LOST_EXIT: the simulated vehicle diverged or tumbled — the flight's
    outcome), plant failed."""

    exit_code: int  # 0 done, 1 link or plant failure, 128 + signal number when stopped
    status: str
    reason: str  # one line: why it ended (what main prints on failure)
    sim_time_s: float
    wall_time_s: float


class PlantProcess:
    """The plant's side of PX4-style lockstep SITL (module docstring; docs/plant_process.md).

    ``PlantProcess(config, initial_state, events, options).run(link, truth_log)`` steps
    ``Plant(config)`` from ``initial_state``, talking to the FC through ``link`` (an
    endpoint whose peer is the FC) until ``options.duration_s``, a stop request
    (:meth:`request_stop`, from a signal handler) or a link failure. The constructor
    checks everything it is given (``ValueError`` naming the field) and opens nothing.
    """

    def __init__(
        self,
        config: PlantConfig,
        initial_state: PlantState,
        events: Iterable[PayloadEvent] = (),
        options: ProcessOptions | None = None,
    ) -> None:
        self.options = options or ProcessOptions()
        self.config = config
        self.initial_state = initial_state
        self.events = sorted(events, key=lambda e: e.t_us)
        self.truth_log: TruthLog | None = None
        rates = {name: c.rate_hz for name, c in config.sensors.configs().items()}
        self._exchange_us = exchange_period_us(
            config.sim.dt_us, rates, self.options.truth_rate_hz, self.options.exchange_rate_hz
        )
        if self.options.realtime:
            # The IMU-rate exchange is lockstep's. On the wall clock a lost datagram holds a
            # command (or a task) until the next exchange: every step keeps that at 1 ms.
            if self.options.exchange_rate_hz is not None:
                raise ValueError("exchange_rate_hz: lockstep only (not with realtime)")
            self._exchange_us = config.sim.dt_us
        self._truth_period_us = round(_US / self.options.truth_rate_hz)
        self.plant = Plant(config)
        vehicle = config.vehicle
        self._omega_max = vehicle.rotors.omega_max
        self._tau_max = vehicle.joint_torque_limit
        gps = config.sensors.gps or GpsConfig()  # the truth's lat/lon use the GPS's home
        self._home = (gps.home_lat_deg, gps.home_lon_deg, gps.home_alt_m)
        self._mocap = config.sensors.mocap
        self._gps = config.sensors.gps
        self.stats = ProcessStats()
        self._inbox: deque[mavlink.MAVLink_hil_actuator_controls_message] = deque()
        self._warned: set[str] = set()
        self._stop_signal: int | None = None
        self._wall0 = 0.0  # monotonic start of run(): the connect timeout counts from here
        self._newest_answer_us = -1  # paced steps: time_usec of the newest command applied
        self._answered_from: tuple[int, float] | None = None  # (t_us, monotonic s) 1st answer

    def _mark_start(self, t_us: int) -> None:
        """The FC answered for the first time at ``t_us``: the exchange runs from here."""
        self._answered_from = (t_us, time.monotonic())

    def warm_up(self) -> float:
        """Load the compiled kernels (numba caches) with one step of a scratch plant, so
        that the run's first step is not the stall — a free run or a real-time plant would
        spend it on the wall clock. Returns the wall seconds spent."""
        wall = time.monotonic()
        scratch = Plant(self.config)
        scratch.reset(self.initial_state)
        scratch.step(RotorCommand(self.initial_state.rotor_speeds, np.zeros(2)))
        scratch.truth()
        return time.monotonic() - wall

    def request_stop(self, signum: int) -> None:
        """Ask the loop to end at its next check (safe to call from a signal handler)."""
        self._stop_signal = signum

    @property
    def stop_requested(self) -> bool:
        return self._stop_signal is not None

    # -- the loop ---------------------------------------------------------------------------
    def run(self, link: UdpEndpoint, truth_log: TruthLog | None = None) -> RunResult:
        """Run to the end; link and plant trouble end the run, they do not raise.

        ``truth_log`` gets one row per step and a flush at the end; the caller closes it.
        """
        self.truth_log = truth_log
        self._wall0 = time.monotonic()
        try:
            self._loop(link)
            code, status, reason = 0, "done", "done"
        except _StopRequestedError:
            signum = self._stop_signal or 0
            code, status = 128 + signum, "stopped"
            reason = f"stopped by signal {signum} at t = {self.plant.t_us * 1e-6:.3f} s"
        except LinkLostError as err:
            code, status, reason = 1, "link lost", str(err)
        except NoControllerError as err:
            code, status, reason = 1, "no controller", str(err)
        except FloatingPointError as err:  # the vehicle left what the model integrates
            code, status = LOST_EXIT, "vehicle lost"
            reason = f"vehicle lost at t = {self.plant.t_us * 1e-6:.3f} s: {err}"
        except ValueError as err:  # the truth left what the sensor models and codecs take
            code, status = 1, "plant failed"
            reason = f"plant failed at t = {self.plant.t_us * 1e-6:.3f} s: {err}"
        finally:
            if truth_log is not None:
                truth_log.flush()  # everything stepped is on disk, however the run ended
        wall = time.monotonic() - self._wall0
        if self._answered_from is not None:
            t0_us, wall0 = self._answered_from
            self.stats.answered_sim_s = (self.plant.t_us - t0_us) * 1e-6
            self.stats.answered_wall_s = time.monotonic() - wall0
        return RunResult(code, status, reason, self.plant.t_us * 1e-6, wall)

    def _loop(self, link: UdpEndpoint) -> None:
        plant, opts, stats, log = self.plant, self.options, self.stats, self.truth_log
        dt_s = self.config.sim.dt
        samples = plant.reset(self.initial_state)
        # PX4's simulators hold the last command; before the first one we hold what the
        # rotors are doing at t = 0, so a hover start hovers instead of dropping.
        command = RotorCommand(self.initial_state.rotor_speeds, np.zeros(2))
        events = deque(self.events)
        steps = None if opts.duration_s is None else round(opts.duration_s / dt_s)
        started = False  # has an FC answered yet?
        lockstep = False  # from the first answer on, unless realtime
        pace0 = time.monotonic()  # wall-clock origin of the paced steps: step k at pace0 + k dt
        exchange_us = self._exchange_us
        answered = False  # lockstep: the held command answers the latest exchange
        k = 0
        while steps is None or k < steps:
            t_us = plant.t_us
            if opts.realtime:
                stats.lateness_us.append(max(0.0, time.monotonic() - pace0 - k * dt_s) * 1e6)
            exchange = t_us % exchange_us == 0
            if exchange:
                if opts.sensor_faults:
                    samples = without_faulty(samples, opts.sensor_faults, t_us)
                sent = self._send_step(link, t_us, samples)
            # Between exchanges nothing falls due (exchange_period_us checks it): the
            # lockstep step holds the command, a paced step still waits for its wall time.
            if lockstep and not exchange:
                answer = None
            elif lockstep:
                answer = self._await_answer(link, t_us, sent)
                answered = answer is not None
            elif opts.wait_for_fc and not started:
                answer = self._await_answer(link, t_us, sent, first=True)
                started, lockstep = True, not opts.realtime
                self._mark_start(t_us)
                answered = answer is not None
                pace0 = time.monotonic() - dt_s  # a realtime clock starts with the FC: step 1 now
            else:
                answer = self._paced_wait(
                    link, pace0 + (k + 1) * dt_s, stop_early=not opts.realtime
                )
                if not started and answer is not None:
                    started, lockstep = True, not opts.realtime
                    self._mark_start(t_us)
                elif not started:
                    if time.monotonic() - self._wall0 > opts.connect_timeout_s:
                        raise NoControllerError(self._nobody_answered(link, t_us))
                    stats.free_run_steps += 1
                answered = answer is not None
            if answer is not None:
                command = answer
            while events and events[0].t_us <= t_us:
                plant.set_vehicle(plant.config.vehicle.with_payload(events.popleft().mass))
            if log is not None:
                log.append_step(t_us, plant.state, command, answered)
            samples = plant.step(command)
            stats.steps += 1
            k += 1

    # -- sending ----------------------------------------------------------------------------
    def _send_step(self, link: UdpEndpoint, t_us: int, samples: list[Sample]) -> list[Any]:
        """Send what is due at ``t_us`` in one datagram, HIL_SENSOR last; return the
        messages sent (one system call per exchange: the FC parses a datagram whole)."""
        hil: dict[str, Any] = {}
        sent: list[Any] = []
        for s in samples:
            if isinstance(s, ImuSample):
                hil["accel"], hil["gyro"] = s.accel, s.gyro
            elif isinstance(s, MagSample):
                hil["mag"] = s.field_body
            elif isinstance(s, BaroSample):
                hil["pressure_pa"] = s.pressure_pa
                hil["pressure_alt_m"] = s.altitude_m
                hil["temperature_c"] = s.temperature_c
            elif isinstance(s, MocapSample):
                sent.append(self._encode(self._encode_mocap, s))
            elif isinstance(s, GpsSample):
                sent.append(self._encode(self._encode_gps, s))
            elif isinstance(s, EncoderSample):
                sent.append(self._encode(mm.encode_arm_encoders, s.t_us, s.angles))
        if t_us % self._truth_period_us == 0:
            sent.append(self._encode(self._encode_truth, t_us))
        sensor = self._encode(partial(mm.encode_hil_sensor, t_us, **hil))
        if sensor is None:
            sensor = mm.encode_hil_sensor(t_us)  # the time beacon must go out regardless
        sent = [m for m in sent if m is not None]
        sent.append(sensor)
        link.send_many(sent)
        return sent

    def _encode(self, encoder: Callable[..., Any], *args: Any) -> Any:
        """``encoder(*args)``, or ``None`` (counted, reported once per field) if a codec
        refuses the value."""
        try:
            return encoder(*args)
        except FieldError as err:
            self.stats.unencodable += 1
            self._warn_once(f"encode:{err.field}", f"not sent (counted from now on): {err}")
            return None

    def _encode_mocap(self, s: MocapSample) -> Any:
        c = self._mocap  # present whenever mocap samples are
        pos_var = (c.position_noise**2,) * 3
        att_var = (math.radians(c.attitude_noise_deg) ** 2,) * 3
        return mm.encode_att_pos_mocap(
            s.t_us, s.position, s.quaternion, position_variance=pos_var, attitude_variance=att_var
        )

    def _encode_gps(self, s: GpsSample) -> Any:
        c = self._gps  # present whenever GPS samples are
        return mm.encode_hil_gps(
            s.t_us, s.lat_deg, s.lon_deg, s.alt_m, s.velocity,
            eph_m=c.horizontal_noise, epv_m=c.vertical_noise,
        )  # fmt: skip

    def _encode_truth(self, t_us: int) -> Any:
        truth = self.plant.truth()
        R = truth.R
        lat, lon, alt = local_to_geodetic(truth.position, *self._home)
        # p̈ = R f_b − g e₃: the kinematic acceleration HIL_STATE_QUATERNION carries.
        accel = R @ truth.specific_force_body - np.array([0.0, 0.0, self.config.vehicle.g])
        return mm.encode_hil_state_quaternion(
            t_us, quaternion_from_rotation(R), truth.omega_body, lat, lon, alt,
            truth.velocity, accel,
        )  # fmt: skip

    # -- receiving --------------------------------------------------------------------------
    def _receive(self, link: UdpEndpoint, timeout: float) -> None:
        """Move the FC's HIL_ACTUATOR_CONTROLS into the inbox; count anything else."""
        for m in link.recv(timeout):
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                self._inbox.append(m)
            else:
                self.stats.ignored_messages += 1

    def _decode(self, msg: Any) -> RotorCommand | None:
        """The answer as a command, or ``None`` (counted) if it is malformed."""
        try:
            c = mm.decode_hil_actuator_controls(
                msg, omega_max=self._omega_max, joint_torque_limit=self._tau_max
            )
        except FieldError as err:
            self.stats.rejected_answers += 1
            self._warn_once(f"decode:{err.field}", f"answer rejected, command held: {err}")
            return None
        self.stats.answers += 1
        return RotorCommand(c.rotor_speeds, c.joint_torques)

    def _check_stop(self) -> None:
        if self._stop_signal is not None:
            raise _StopRequestedError

    def _await_answer(
        self, link: UdpEndpoint, t_us: int, sent: list[Any], *, first: bool = False
    ) -> RotorCommand | None:
        """Lockstep: block until the FC answers the HIL_SENSOR of ``t_us``.

        An answer stamped before ``t_us`` answers an earlier HIL_SENSOR (the FC answered a
        resend twice, or is catching up after the free run) and is dropped. After
        ``timeout_s`` of silence the HIL_SENSOR is sent again, ``max_resends`` times at
        most; then :class:`LinkLostError`. Returns ``None`` for a malformed answer: the FC
        did answer, so the step goes ahead with the command held.

        ``sent`` are the step's messages, HIL_SENSOR last. A resend is that HIL_SENSOR only:
        the aiding samples before it were fused already or are lost for good, like any
        sample on a lossy link (fusing one twice would overweight it).

        ``first`` (``wait_for_fc``, nobody answered yet): the t = 0 messages are all
        repeated every ``_HELLO_INTERVAL_S``, for an FC that is still starting up, until one
        answers or ``connect_timeout_s`` has passed (:class:`NoControllerError`). All of
        them: an FC starting in flight aligns on the t = 0 pose and encoders, so a lost
        one must come again or the start would wait for ever.
        """
        opts, stats = self.options, self.stats
        interval = _HELLO_INTERVAL_S if first else opts.timeout_s
        deadline = time.monotonic() + interval
        resends = 0
        stale_before = stats.stale_answers
        while True:
            while self._inbox:
                msg = self._inbox.popleft()
                if msg.time_usec < t_us:
                    stats.stale_answers += 1
                    continue
                return self._decode(msg)
            self._check_stop()
            now = time.monotonic()
            if first and now - self._wall0 > opts.connect_timeout_s:
                raise NoControllerError(self._nobody_answered(link, t_us))
            remaining = deadline - now
            if remaining <= 0.0:
                if not first and resends == opts.max_resends:
                    raise LinkLostError(
                        self._stopped_answering(t_us, resends, stats.stale_answers - stale_before)
                    )
                link.send_many(sent if first else sent[-1:])
                resends += 1
                stats.resends += 1
                deadline = now + interval
                continue
            self._receive(link, min(remaining, _WAIT_SLICE_S))
            if self.truth_log is not None and not self._inbox:
                self.truth_log.flush_if_due()  # a stalled FC must not keep rows unwritten

    def _stopped_answering(self, t_us: int, resends: int, stale: int) -> str:
        hint = (
            f"; {stale} answers stamped before t were dropped as stale (stamp "
            f"HIL_ACTUATOR_CONTROLS with the lockstep clock)"
            if stale
            else ""
        )
        return (
            f"flight controller stopped answering at t = {t_us * 1e-6:.3f} s: no "
            f"HIL_ACTUATOR_CONTROLS within {resends + 1} × {self.options.timeout_s:g} s "
            f"({resends} resends of HIL_SENSOR){hint}"
        )

    def _nobody_answered(self, link: UdpEndpoint, t_us: int) -> str:
        return (
            f"no flight controller answered at {_address(link)} within "
            f"{self.options.connect_timeout_s:g} s (simulated time t = {t_us * 1e-6:.3f} s)"
        )

    def _paced_wait(
        self, link: UdpEndpoint, deadline: float, stop_early: bool
    ) -> RotorCommand | None:
        """Wall-clock pacing: collect answers until ``deadline`` (monotonic s).

        Returns the newest valid answer received, or ``None``. ``stop_early`` returns at
        the first valid answer (the free run ends there and lockstep begins).

        Newest by its ``time_usec``, not by arrival: on a link that reorders, an answer to
        an older HIL_SENSOR may arrive after a newer one, and applying it would step the
        rotors back to an older decision. Such an answer is dropped (``stale``). The FC's
        clock never goes back (it answers an older HIL_SENSOR with its newest outputs, and
        after running on its wall clock it steps again only on newer sensor time), so the
        largest stamp is its newest decision.
        """
        latest = None
        while True:
            self._check_stop()
            self._receive(link, min(max(0.0, deadline - time.monotonic()), _WAIT_SLICE_S))
            while self._inbox:
                msg = self._inbox.popleft()
                if msg.time_usec < self._newest_answer_us:
                    self.stats.stale_answers += 1
                    continue
                command = self._decode(msg)
                if command is not None:
                    latest = command
                    self._newest_answer_us = int(msg.time_usec)
            if (latest is not None and stop_early) or time.monotonic() >= deadline:
                return latest

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            print(f"ams-plant: t = {self.plant.t_us * 1e-6:.3f} s: {text}", file=sys.stderr)


def _address(link: UdpEndpoint) -> str:
    peer = link.peer
    return f"{peer[0]}:{peer[1]}" if peer else "?"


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
        events = (PayloadEvent(round((args.payload_time or 0.0) * _US), args.payload_mass),)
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
