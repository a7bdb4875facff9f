"""The flight controller: tasks on a scheduler, wired by topics. Knows nothing of the plant.

Drivers (in-process runner, MAVLink bridge, later hardware) call :meth:`Firmware.push` with
measurements and offboard setpoints and :meth:`Firmware.advance_to` with the time; the
outputs are read from the ``actuator_outputs`` (rotor speeds) or ``wrench_setpoint``
(the paper's U₁…U₄, τ) topics.

Tasks, in priority order at equal due times (docs/conventions.md rates by default):

    estimator  250 Hz   IMU prediction for every queued sample, aiding updates → vehicle_state
    commander  100 Hz   arming, modes, failsafes → trajectory_setpoint (what to fly)
    outer      100 Hz   MRAC or baseline position loop → attitude_setpoint (a position-only
                        setpoint is first shaped into a limited trajectory, MPC_* limits)
    inner      500 Hz   nonlinear adaptive or baseline attitude + arm loop → wrench_setpoint
    mixer      500 Hz   U₁…U₄ → rotor speeds with desaturation, then the motor-lag lead
                        → actuator_outputs (only with ``system.output = "rotors"``)

With ``external_state`` (the `paper` fidelity) the estimator task is not scheduled: the
driver publishes ``vehicle_state`` itself (truth plus noise).

A task that raises is counted by the scheduler (``scheduler.tasks[i].stats``) and the
others run on; a control task that keeps raising for FS_TASK_TO triggers the failsafe of
:data:`ams_fc.failsafe.TASK_ACTIONS`, checked after every advance (not in the commander's
task, which may be the one failing). :meth:`Firmware.inject_task_fault` makes a task raise
on purpose (a test hook, ``ams-fc --task-fault``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ams_common.typed_config import require
from ams_common.vehicle import VehicleParams
from ams_fc.commander import Commander, CommanderConfig, FlightMode
from ams_fc.control.adaptive import AdaptiveAttitudeController, AdaptivePositionController
from ams_fc.control.baseline import (
    BaselineAttitudeController,
    BaselineConfig,
    BaselinePositionController,
)
from ams_fc.control.command_filter import CommandFilterConfig
from ams_fc.control.contracts import AttitudeController, PositionController
from ams_fc.control.descend import descent_setpoint
from ams_fc.control.inner_adaptive import InnerLoopConfig
from ams_fc.control.mixer import Mixer, MixerConfig
from ams_fc.control.motor_lag import MotorLagCompensator, MotorLagConfig
from ams_fc.control.mrac import MracConfig
from ams_fc.control.setpoint_shaping import SetpointShaper, ShapingConfig
from ams_fc.estimation.config import EstimatorConfig, InitialGuess
from ams_fc.estimation.estimator import Estimator
from ams_fc.failsafe import FailsafeConfig, TaskHealthMonitor
from ams_fc.params import ParameterStore, param
from ams_fc.scheduler import Scheduler
from ams_fc.topics import (
    ActuatorOutputs,
    AttitudeSetpoint,
    ImuMeasurement,
    Topic,
    TrajectorySetpoint,
    VehicleState,
    WrenchSetpoint,
)

__all__ = ["Firmware", "FirmwareConfig", "InjectedTaskError", "RatesConfig", "SystemConfig"]


@dataclass(frozen=True)
class RatesConfig:
    estimator_hz: float = param(250.0, "Estimator task rate", "Hz", min=50.0, max=1000.0)
    commander_hz: float = param(100.0, "Commander task rate", "Hz", min=10.0, max=500.0)
    outer_hz: float = param(100.0, "Outer (position) loop rate", "Hz", min=20.0, max=500.0)
    inner_hz: float = param(
        500.0, "Inner (attitude and arm) loop and mixer rate", "Hz", min=100.0, max=2000.0
    )

    def __post_init__(self) -> None:
        for name in ("estimator_hz", "commander_hz", "outer_hz", "inner_hz"):
            value = getattr(self, name)
            require(0.0 < value <= 2000.0, name, f"must be in (0, 2000] Hz, got {value}")
            require(round(1e6 / value) * value == 1e6, name, "period must be whole µs")


@dataclass(frozen=True)
class SystemConfig:
    controller: Literal["adaptive", "baseline"] = param(
        "adaptive", "Controller: the paper's adaptive pair or the PX4-like PID baseline"
    )
    # What the firmware drives: rotor speeds through the mixer, or the paper's U₁…U₄ and
    # joint torques directly (the `paper` fidelity: no mixer, nothing saturates).
    output: Literal["rotors", "wrench"] = param(
        "rotors", "Output: rotor speeds through the mixer, or U1..U4 and joint torques"
    )
    rates: RatesConfig = field(default_factory=RatesConfig)
    # The adaptive laws' estimates as NAMED_VALUE_FLOAT on the ground links
    # (ams_fc/gcs/adaptation.py); 0 = off.
    adaptive_estimates_hz: float = param(
        5.0, "Rate of the adaptive estimates' NAMED_VALUE_FLOAT stream (0: off)", "Hz",
        min=0.0, max=50.0,
    )  # fmt: skip

    def __post_init__(self) -> None:
        hz = self.adaptive_estimates_hz
        whole_us = hz == 0.0 or round(1e6 / hz) * hz == 1e6
        require(whole_us, "adaptive_estimates_hz", "period must be whole µs (or 0: off)")


@dataclass(frozen=True)
class FirmwareConfig:
    system: SystemConfig = field(default_factory=SystemConfig)
    mrac: MracConfig = field(default_factory=MracConfig)
    inner: InnerLoopConfig = field(default_factory=InnerLoopConfig)
    cmd_filter: CommandFilterConfig = field(default_factory=CommandFilterConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    mixer: MixerConfig = field(default_factory=MixerConfig)
    motor_lag: MotorLagConfig = field(default_factory=MotorLagConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    commander: CommanderConfig = field(default_factory=CommanderConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)


#: Below this the attitude loop has too little authority left at hover to fly safely.
MIN_THRUST_TO_WEIGHT = 1.3

PARAM_PREFIXES = {
    "system": "SYS", "mrac": "MRAC", "inner": "NAC", "cmd_filter": "CMDF", "baseline": "BL",
    "mixer": "MIX", "motor_lag": "MOT", "estimator": "EKF", "commander": "COM", "shaping": "MPC",
    "failsafe": "FS",
}  # fmt: skip
#: Each prefix's group, as ground stations list them (parameters.json ``group``).
PARAM_GROUPS = {
    "SYS": "System", "MRAC": "MRAC position loop", "NAC": "Adaptive attitude and arm loop",
    "CMDF": "Command filter", "BL": "Baseline PID controller", "MIX": "Mixer",
    "MOT": "Motor-lag compensation",
    "EKF": "Estimator", "COM": "Commander", "MPC": "Setpoint shaping", "FS": "Failsafe",
}  # fmt: skip


class InjectedTaskError(RuntimeError):
    """What a task made to fail by :meth:`Firmware.inject_task_fault` raises."""


@dataclass
class Topics:
    vehicle_state: Topic[VehicleState] = field(default_factory=lambda: Topic("vehicle_state"))
    trajectory_setpoint: Topic[TrajectorySetpoint] = field(
        default_factory=lambda: Topic("trajectory_setpoint")
    )
    attitude_setpoint: Topic[AttitudeSetpoint] = field(
        default_factory=lambda: Topic("attitude_setpoint")
    )
    wrench_setpoint: Topic[WrenchSetpoint] = field(default_factory=lambda: Topic("wrench_setpoint"))
    actuator_outputs: Topic[ActuatorOutputs] = field(
        default_factory=lambda: Topic("actuator_outputs")
    )


class Firmware:
    def __init__(
        self,
        vehicle: VehicleParams,
        config: FirmwareConfig | None = None,
        *,
        external_state: bool = False,
    ) -> None:
        """``vehicle`` is the controller's *nominal* model, never the plant's truth."""
        self.vehicle = vehicle
        self.params = ParameterStore(config or FirmwareConfig(), PARAM_PREFIXES)
        self.external_state = external_state
        self.rejected_inputs = 0
        self._task_faults: dict[str, int] = {}  # task → simulated time (µs) it raises from
        self._build()

    # -- construction ----------------------------------------------------------------------
    def _build(self) -> None:
        c: FirmwareConfig = self.params.config
        v = self.vehicle
        rates = c.system.rates
        self.topics = Topics()
        self.commander = Commander(c.commander, c.failsafe, preflight=self.preflight_problems)
        self.estimator = Estimator(c.estimator)
        self.mixer = Mixer(v, c.mixer)
        self.motor_lag = MotorLagCompensator(v.rotors, c.motor_lag, 1.0 / rates.inner_hz)
        self.shaper = SetpointShaper(c.shaping)
        self.position_controller: PositionController
        self.attitude_controller: AttitudeController
        if c.system.controller == "adaptive":
            self.position_controller = AdaptivePositionController(
                v, 1.0 / rates.outer_hz, c.mrac, c.cmd_filter
            )
            self.attitude_controller = AdaptiveAttitudeController(v, c.inner)
        else:
            self.position_controller = BaselinePositionController(v, c.baseline)
            self.attitude_controller = BaselineAttitudeController(v, c.baseline)
        self._queue: list = []
        self._built_generation = self.params.generation
        s = self.scheduler = Scheduler()
        if not self.external_state:
            s.add("estimator", rates.estimator_hz, self._estimator_task)
        s.add("commander", rates.commander_hz, self._commander_task)
        s.add("outer", rates.outer_hz, self._outer_task)
        s.add("inner", rates.inner_hz, self._inner_task)
        if c.system.output == "rotors":
            s.add("mixer", rates.inner_hz, self._mixer_task)
        for task in s.tasks:
            if task.name in self._task_faults:
                task.run = _raising_from(self._task_faults[task.name], task.name, task.run)
        self.task_health = TaskHealthMonitor(c.failsafe.task_timeout)
        self._descending = False  # the outer task failed: the inner loop flies a descent
        self._dt_outer = 1.0 / rates.outer_hz
        self._dt_inner = 1.0 / rates.inner_hz

    def reset(self, now_us: int = 0, initial: InitialGuess | None = None) -> None:
        """Rebuild from the current parameters and start the clock at ``now_us``."""
        self._build()
        if initial is not None:
            self.estimator.reset(initial)
        self.scheduler.reset(now_us)

    def start_in_flight(self, now_us: int) -> None:
        """Arm and enter OFFBOARD now, as a ground script leaves a vehicle that is already
        flying — for runs that start in the air (a scenario's initial hover).

        Call after the estimator has been aligned (``reset(now_us, in_flight_alignment(…))``)
        and has published its state at ``now_us`` (``advance_to(now_us)``), with the offboard
        stream already flowing: the commander's own checks apply (an unhealthy estimate or no
        stream raise ``RuntimeError`` with its reason). This instant's tasks then run again,
        armed, so the first output already flies.
        """
        answer = self.commander.arm(now_us, in_air=True)
        if answer.accepted:
            answer = self.commander.set_mode(FlightMode.OFFBOARD, now_us)
            if not answer.accepted:
                self.commander.disarm(force=True)  # all or nothing
        if not answer.accepted:
            raise RuntimeError(answer.text)
        self.scheduler.reset(now_us)
        self.scheduler.run_due(now_us)

    def inject_task_fault(self, name: str, start_us: int) -> None:
        """Test hook: task ``name`` raises :class:`InjectedTaskError` at every run from
        simulated time ``start_us`` on (kept across rebuilds, like a bug would be)."""
        names = [t.name for t in self.scheduler.tasks]
        require(name in names, "task_fault", f"one of {', '.join(names)}, got {name!r}")
        require(start_us >= 0, "task_fault", f"start must be ≥ 0, got {start_us} µs")
        self._task_faults[name] = start_us
        task = next(t for t in self.scheduler.tasks if t.name == name)
        task.run = _raising_from(start_us, name, task.run)

    def preflight_problems(self) -> list[str]:
        """The firmware's pre-arm checks beyond the estimate's health (the commander's own):
        a task whose latest run raised (PX4's module health), parameters set but not
        applied yet, and a vehicle that cannot lift itself with margin (PX4's preflight
        checks refuse such configurations too)."""
        problems = [
            f"task {t.name} failing ({t.stats.last_error})"
            for t in self.scheduler.tasks
            if t.stats.failing_since_us is not None
        ]
        if self.params.generation != self._built_generation:
            problems.append("parameters changed, not applied yet (the FC applies them disarmed)")
        v = self.vehicle
        ratio = 4.0 * v.rotors.k_f * v.rotors.omega_max**2 / (v.total_mass * v.g)
        if ratio < MIN_THRUST_TO_WEIGHT:
            problems.append(
                f"thrust/weight {ratio:.2f} < {MIN_THRUST_TO_WEIGHT} (check the vehicle)"
            )
        return problems

    # -- inputs ----------------------------------------------------------------------------
    def push(self, message: object, now_us: int | None = None) -> None:
        """A measurement, an offboard ``TrajectorySetpoint`` or (external state) a state."""
        if isinstance(message, TrajectorySetpoint):
            self.commander.offboard_setpoint(message, message.t_us if now_us is None else now_us)
        elif isinstance(message, VehicleState):
            if not self.external_state:
                raise ValueError("vehicle_state: only an external-state firmware takes states")
            self.topics.vehicle_state.publish(message)
        elif not self.external_state:
            self._queue.append(message)

    def advance_to(
        self,
        t_us: int,
        wall_clock: Callable[[], int] | None = None,
        skip_until_us: int | None = None,
    ) -> None:
        """Run every task due by ``t_us``. ``wall_clock`` (µs on the same axis) measures each
        task's start lateness when the clock is real time; None in lockstep.
        ``skip_until_us``: periods before it are skipped (a backlog to catch up on;
        :meth:`Scheduler.run_due`)."""
        self.scheduler.run_due(t_us, wall_clock=wall_clock, skip_until_us=skip_until_us)
        self._check_tasks(t_us)

    def _check_tasks(self, now_us: int) -> None:
        """Act on the control tasks that keep raising (failsafe.TASK_ACTIONS)."""
        if not self.commander.armed:
            self._descending = False  # a new flight needs the arming checks, passed again
            return  # disarmed the outputs are off already
        for failure in self.task_health.check(now_us, self.scheduler.tasks):
            self.commander.fail(failure, now_us)
            if failure.task == "outer":
                self._descending = True
            if failure.action == "terminate" and self.params.config.system.output == "rotors":
                # The mixer may be the task that fails: the motors stop without it.
                off = ActuatorOutputs(now_us, np.zeros(4), np.zeros(2), False)
                self.topics.actuator_outputs.publish(off)

    # -- tasks -----------------------------------------------------------------------------
    def _estimator_task(self, now_us: int) -> None:
        queue, self._queue = self._queue, []
        queue.sort(key=lambda m: m.t_us)  # IMU before the aiding sample of the same instant
        for m in queue:
            if isinstance(m, ImuMeasurement):
                self.estimator.predict_imu(m)
            else:
                self.estimator.update(m)
        self.topics.vehicle_state.publish(self.estimator.state(now_us))

    def _commander_task(self, now_us: int) -> None:
        state = self.topics.vehicle_state.latest
        if state is None:
            return
        wrench = self.topics.wrench_setpoint.latest
        hover = self.vehicle.total_mass * self.vehicle.g
        sp = self.commander.update(now_us, state, None if wrench is None else wrench.thrust / hover)
        if sp is not None:
            self.topics.trajectory_setpoint.publish(sp)

    def _active(self) -> tuple[VehicleState, TrajectorySetpoint] | None:
        state = self.topics.vehicle_state.latest
        sp = self.topics.trajectory_setpoint.latest
        if state is None or sp is None or not self.commander.armed:
            return None
        return state, sp

    def _outer_task(self, now_us: int) -> None:
        active = self._active()
        if active is None:
            self.shaper.reset()
            return
        state, sp = active
        if self.commander.idle:
            # Armed, not taking off yet: no thrust, level, the position loop reset — PX4's
            # "not taking off" setpoint; the vehicle stays on the ground (commander.py).
            self.shaper.reset()
            self.position_controller.reset()
            level = np.array([0.0, 0.0, sp.yaw])
            self.topics.attitude_setpoint.publish(AttitudeSetpoint(now_us, level, np.zeros(3), 0.0))
            return
        if sp.position_only:  # a step: fly it as a limited trajectory
            sp = self.shaper.shape(sp, state, now_us, self._dt_outer)
        else:
            self.shaper.reset()
        att = self.position_controller.update(state, sp, self._dt_outer, self.commander.on_ground)
        self.topics.attitude_setpoint.publish(att)

    def _inner_task(self, now_us: int) -> None:
        active = self._active()
        att = self.topics.attitude_setpoint.latest
        if active is not None and self._descending:  # no position loop: descend level
            v = self.vehicle
            land_speed = self.params.config.commander.land_speed
            att = descent_setpoint(active[0], v.total_mass, v.g, land_speed, now_us)
        if active is None or att is None:
            self.topics.wrench_setpoint.publish(
                WrenchSetpoint(now_us, 0.0, np.zeros(3), np.zeros(2))
            )
            return
        state, sp = active
        outputs = self.topics.actuator_outputs.latest
        # Adaptation and integrators hold while the mixer saturates or the vehicle is on the
        # ground: the error then measures the actuators' limits or the ground, not the model.
        hold = self.commander.on_ground or (outputs is not None and outputs.saturated)
        self.topics.wrench_setpoint.publish(
            self.attitude_controller.update(state, att, sp, self._dt_inner, hold)
        )

    def _mixer_task(self, now_us: int) -> None:
        wrench = self.topics.wrench_setpoint.latest
        if wrench is None or not self.commander.armed:
            speeds = np.zeros(4)
            torques = np.zeros(2)
            saturated = False
            self.motor_lag.reset()
        else:
            mixed = self.mixer.mix(wrench.thrust, wrench.moments)
            speeds, saturated = self.motor_lag.update(mixed.rotor_speeds), mixed.saturated
            lim = self.vehicle.joint_torque_limit
            # np.clip's value, without its wrapper's overhead (this runs at 500 Hz)
            torques = np.minimum(np.maximum(wrench.joint_torques, -lim), lim)
        self.topics.actuator_outputs.publish(ActuatorOutputs(now_us, speeds, torques, saturated))


def _raising_from(start_us: int, name: str, run: Callable[[int], None]) -> Callable[[int], None]:
    def run_or_raise(now_us: int) -> None:
        if now_us >= start_us:
            raise InjectedTaskError(f"{name}: injected task fault (test hook)")
        run(now_us)

    return run_or_raise
