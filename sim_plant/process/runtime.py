"""The plant's side of lockstep SITL: the exchange loop (what is sent when, how an answer is
waited for, resent and applied), its options, counters and outcome. The wire format is
:mod:`sim_plant.process.hil`'s, the command line :mod:`sim_plant.process.cli`'s."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from array import array
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import FieldError
from mavlink_bridge.transport import UdpEndpoint
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.exchange import exchange_period_us
from sim_plant.faults import SensorFault, without_faulty
from sim_plant.plant import Plant, PlantState
from sim_plant.process.hil import HilEncoder, decode_answer
from sim_plant.process.truth_log import TruthLog
from sim_plant.sensors import (
    Sample,
)

__all__ = [
    "LOST_EXIT",
    "LinkLostError",
    "NoControllerError",
    "PayloadEvent",
    "PlantProcess",
    "ProcessOptions",
    "ProcessStats",
    "RunResult",
]

DEFAULT_FC = ("127.0.0.1", 14560)  # PX4's UDP simulator port; the FC binds it
SYSTEM_ID = 1
COMPONENT_ID = 51  # the simulator's component id on the link (docs/mavlink.md example)
_WAIT_SLICE_S = 0.05  # longest uninterrupted wait: bounds the reaction to SIGINT/SIGTERM
_HELLO_INTERVAL_S = 0.1  # --wait-for-fc: how often the t = 0 messages are repeated
US = 1_000_000  # µs per s


#: Exit status of a run whose simulated vehicle was lost (diverged, tumbled).
LOST_EXIT = 3


@dataclass(frozen=True)
class PayloadEvent:
    """At simulated time ``t_us`` the gripper takes a point payload of ``mass`` kg.

    Applied at the first step starting at or after ``t_us``, after the FC's answer for
    that step and before the physics step: the same instant as ``tools.inproc.run_inproc``.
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


def _address(link: UdpEndpoint) -> str:
    peer = link.peer
    return f"{peer[0]}:{peer[1]}" if peer else "?"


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
        self._truth_period_us = round(US / self.options.truth_rate_hz)
        self.plant = Plant(config)
        vehicle = config.vehicle
        self._omega_max = vehicle.rotors.omega_max
        self._tau_max = vehicle.joint_torque_limit
        self._hil = HilEncoder(config)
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
        truth = self.plant.truth() if t_us % self._truth_period_us == 0 else None
        sent = self._hil.exchange(t_us, samples, truth, self._refused)
        link.send_many(sent)
        return sent

    def _refused(self, err: FieldError) -> None:
        """A codec refused a value: that message is not sent (counted, said once a field)."""
        self.stats.unencodable += 1
        self._warn_once(f"encode:{err.field}", f"not sent (counted from now on): {err}")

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
            command = decode_answer(msg, self._omega_max, self._tau_max)
        except FieldError as err:
            self.stats.rejected_answers += 1
            self._warn_once(f"decode:{err.field}", f"answer rejected, command held: {err}")
            return None
        self.stats.answers += 1
        return command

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
