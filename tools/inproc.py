"""The in-process run: plant, firmware and ground setpoints in one loop (``ams-sitl --mode
inproc``, and every tool and test that flies a run without processes).

In process, one loop drives all three parties at the plant's 1 kHz step:
ground setpoints (50 Hz offboard stream) → firmware tasks due now → actuator command
held over the step → plant step → sensor samples (or, `paper`, truth plus noise) back to
the firmware. Time is the plant's simulated clock (lockstep).

:func:`run_inproc` flies one :class:`~tools.run_spec.RunSpec` and returns its metrics (the
``metrics.json`` content) and error log; ``ams-sitl`` (:mod:`tools.sitl`) writes and prints
them.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ams_common.typed_config import require_count
from ams_common.vehicle import VehicleParams
from ams_fc.estimation.alignment import in_flight_alignment
from ams_fc.estimation.config import InitialGuess
from ams_fc.firmware import Firmware, FirmwareConfig
from ams_fc.gcs.adaptation import mass_estimate
from ams_fc.params import load_param_file
from ams_fc.topics import EncoderMeasurement, PoseMeasurement, TrajectorySetpoint
from sim_plant.commands import RotorCommand, WrenchCommand
from sim_plant.plant import Plant, PlantState
from sim_plant.sensors import SensorProfile
from tools.drivers import PaperStateSource, measurement
from tools.goals import Outcome
from tools.kernels import warm_kernels
from tools.mass_estimate import MassTrace, pickup_adaptation
from tools.metrics import ErrorLog
from tools.run_spec import RunSpec, plant_config, run_metrics
from tools.scenario import Scenario, load_scenario

__all__ = ["OFFBOARD_RATE_HZ", "PARAM_DIR", "run_inproc", "setpoint"]

OFFBOARD_RATE_HZ = 50.0
PARAM_DIR = Path(__file__).resolve().parent / "params"


def setpoint(scenario: Scenario, t: float, vehicle: VehicleParams, t_us: int) -> TrajectorySetpoint:
    """The offboard setpoint the ground script sends at scenario time t.

    Its arrays are the message's own (new, writable), as a decoded setpoint's are: the
    reference's may be shared read-only constants, and numba compiles each kernel that
    reads a setpoint once more for read-only arrays."""
    r = scenario.reference(t, vehicle)
    return TrajectorySetpoint(
        t_us=t_us, position=np.array(r.position), velocity=np.array(r.velocity),
        acceleration=np.array(r.acceleration), yaw=r.yaw, joint_angles=np.array(r.joints),
        joint_rates=np.array(r.joint_rates), joint_accelerations=np.array(r.joint_accelerations),
    )  # fmt: skip


def run_inproc(
    spec: RunSpec,
    firmware_config: FirmwareConfig | None = None,
    progress: bool = False,
    observer: Callable[[Firmware, Plant], None] | None = None,
    log: ErrorLog | None = None,
    command_delay_steps: int = 0,
) -> tuple[dict, ErrorLog]:
    """Fly one run in process; returns (metrics.json content, the error log).

    ``command_delay_steps`` (n ≥ 0): the plant is stepped with the firmware's command of
    n physics steps before — a FIFO, the loop delay a HIL wire adds (the first command is
    held for the first n steps). ``tools.delay_tolerance`` measures how much of
    it the loops fly through (docs/network_faults.md).

    ``observer(firmware, plant)`` is called after every step (tests and tools watching the
    adaptive estimates or the state over a run; it must not change either). ``log``
    (default: a new :class:`ErrorLog` of the true vehicle) receives every step's sample;
    the memory benchmark passes one that also samples the process's RSS.
    """
    require_count(command_delay_steps, "command_delay_steps", low=0)
    scenario = load_scenario(spec.scenario)
    config = plant_config(scenario, spec)
    truth = config.vehicle
    nominal = truth.with_mass_error(spec.mass_error)
    fw_config = firmware_config or FirmwareConfig()
    fw_config = dataclasses.replace(
        fw_config, system=dataclasses.replace(fw_config.system, controller=spec.controller)
    )
    paper = spec.fidelity == "paper"
    external = paper or spec.state == "truth"  # the controller fed truth plus noise
    firmware = Firmware(nominal, fw_config, external_state=external)
    if paper:
        load_param_file(firmware.params, PARAM_DIR / "paper.toml")
    for name, value in spec.params:
        firmware.params.set(name, value)
    plant = Plant(config)

    # Start hovering at the scenario's first reference, converged and armed in offboard.
    q0 = np.zeros(8)
    q0[0:3] = scenario.initial_position()
    q0[6:8] = scenario.initial_joints(truth)
    samples = plant.reset(PlantState.hover(truth, position=q0[0:3], zeta=q0[6:8]))
    profile = config.sensors
    firmware.reset(0, _alignment(samples, profile))  # rebuilt from the parameters set above
    state_source = PaperStateSource(config.sensors, np.random.default_rng(spec.seed + 1))

    duration = spec.duration if spec.duration is not None else scenario.duration
    dt_us = config.sim.dt_us
    steps = round(duration * 1e6 / dt_us)
    sp_period = round(1e6 / OFFBOARD_RATE_HZ)
    # the paper fidelity's state is published once per inner-loop period, as the estimator
    # would (the period is whole µs: the scheduler requires it)
    inner_period = round(1e6 / firmware.params.config.system.rates.inner_hz)
    outer_period = round(1e6 / firmware.params.config.system.rates.outer_hz)
    mass_t: list[float] = []  # the outer loop's mass estimate, for a payload scenario
    mass_kg: list[float] = []
    record_mass = bool(scenario.payload_mass)
    log = log if log is not None else ErrorLog(truth)

    failsafe: str | None = None  # the first failsafe of the flight, if any
    failsafe_at: float | None = None  # s
    lost: str | None = None  # why the simulated vehicle was lost, if it was
    compile_s = warm_kernels(nominal, firmware.params.config, config)  # not timed
    wire: deque[RotorCommand | WrenchCommand] = deque()  # commands in transit (the delay)
    wall = time.perf_counter()
    # The run starts in flight: the offboard stream is already flowing (one setpoint a
    # period before t = 0), the vehicle armed and in offboard as a ground script leaves it.
    firmware.push(setpoint(scenario, 0.0, truth, -sp_period), -sp_period)
    for _ in tqdm(range(steps), disable=not progress, desc=spec.label, unit="ms", mininterval=0.5):
        t_us = plant.t_us
        if t_us % sp_period == 0:
            firmware.push(setpoint(scenario, t_us * 1e-6, truth, t_us), t_us)
        if external and t_us % inner_period == 0:
            firmware.push(state_source.state(plant.truth()))
        for s in samples:
            firmware.push(measurement(s, profile))
        if t_us == 0:
            firmware.advance_to(0)  # the estimator publishes its first state
            firmware.start_in_flight(0)
        firmware.advance_to(t_us)
        if record_mass and t_us % outer_period == 0:
            mass = mass_estimate(firmware.position_controller, truth.g)
            if mass is not None:  # the baseline holds none
                mass_t.append(t_us * 1e-6)
                mass_kg.append(mass)
        if failsafe is None and firmware.commander.failsafe is not None:
            failsafe, failsafe_at = firmware.commander.failsafe, t_us * 1e-6
        if scenario.payload_mass and t_us == round(scenario.payload_time * 1e6):
            plant.set_vehicle(truth.with_payload(scenario.payload_mass))
        command = _command(firmware, paper)
        if command_delay_steps:
            if not wire:  # the wire starts full of the first command
                wire.extend([command] * command_delay_steps)
            wire.append(command)
            command = wire.popleft()
        try:
            samples = plant.step(command)
        except FloatingPointError as err:  # the vehicle diverged or tumbled: an outcome
            lost = f"vehicle lost at t = {plant.t_us * 1e-6:.3f} s: {err}"
            break
        if observer is not None:
            observer(firmware, plant)

        t = plant.t_us * 1e-6
        att = firmware.topics.attitude_setpoint.latest
        euler_cmd = att.euler_at(plant.t_us)[0] if att is not None else np.zeros(3)
        log.add(
            t, plant.state[0:8], scenario.reference(t, truth), euler_cmd, t >= scenario.score_start
        )
    wall = time.perf_counter() - wall
    score_start = scenario.score_start
    if lost is not None and not log.any_scored:
        log.score_all()
        score_start = 0.0

    outcome = Outcome(failsafe, lost, failsafe_at_s=failsafe_at)
    log.mass_trace = MassTrace(np.array(mass_t), np.array(mass_kg))
    metrics = run_metrics(spec, scenario, config, log, outcome, (duration, wall), {
        "mode": "inproc",
        "compile_s": compile_s,
        "scored_from_s": score_start,
        "task_cpu_us": {t.name: t.stats.cpu_mean_us for t in firmware.scheduler.tasks},
        "task_runs": {t.name: t.stats.runs for t in firmware.scheduler.tasks},
        # a task's exceptions (the scheduler counts them, the flight goes on): the count
        # and the last message, as ams-fc's --stats
        "task_errors": {
            t.name: {"errors": t.stats.errors, "last_error": t.stats.last_error}
            for t in firmware.scheduler.tasks
        },
        "estimates": _estimates(firmware),
        "adaptation": pickup_adaptation(log.mass_trace, scenario, config),
    })  # fmt: skip
    return metrics, log


def _alignment(samples: list, profile: SensorProfile) -> InitialGuess:
    """The in-flight prior from the t = 0 pose and encoders, as ``ams-fc --in-flight``."""
    first = {type(m): m for m in reversed([measurement(s, profile) for s in samples])}
    pose, encoders = first.get(PoseMeasurement), first.get(EncoderMeasurement)
    if pose is None or encoders is None:
        raise ValueError("sensors: an in-flight start needs motion capture and joint encoders")
    return in_flight_alignment(pose, encoders.angles)


def _command(firmware: Firmware, paper: bool) -> RotorCommand | WrenchCommand:
    if paper:
        w = firmware.topics.wrench_setpoint.latest
        return WrenchCommand(w.thrust, w.moments, w.joint_torques)
    out = firmware.topics.actuator_outputs.latest
    return RotorCommand(out.rotor_speeds, out.joint_torques)


def _estimates(firmware: Firmware) -> dict:
    """The adaptive estimates at the end of the run (boundedness is part of the claim)."""
    pc, ac = firmware.position_controller, firmware.attitude_controller
    if not hasattr(pc, "mrac"):
        return {}
    m, law = pc.mrac, ac.law
    return {
        "mrac_D_hat": m.D_hat.tolist(),
        "mrac_K_x_hat_max_abs": float(np.abs(m.K_x_hat).max()),
        "mrac_K_r_hat_max_abs": float(np.abs(m.K_r_hat).max()),
        "inner_theta_hat_over_nominal": (
            law.theta_hat / np.where(law.theta_nominal > 0, law.theta_nominal, 1.0)
        ).tolist(),
        "inner_d_hat": law.d_hat.tolist(),
    }
