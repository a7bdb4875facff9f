"""`ams-sitl`: fly a scenario — plant, firmware and ground script — and score it.

    ams-sitl SCENARIO [--mode mavlink|inproc] [--fidelity paper|firmware[,…]]
             [--mass-error D[,…]] [--seed N] [--controller adaptive|baseline]
             [--duration S] [--out DIR] [--realtime] [--plant-timeout S]
             [--plant-link-loss P --plant-link-jitter-ms J …] [--ground-link-… ]

SCENARIO is a name from tools/scenarios (I, II, …), a TOML path, or ``all`` (I and II).
Several fidelities and mass errors may be given comma-separated; every combination is
flown. Each run writes DIR/<run>/metrics.json (scenarios.md schema plus extras), figures
(positions, angles, end effector) and the time series (series.npz); the table beside the
paper's is printed.

``--mode mavlink`` (default) runs ``ams-plant``, ``ams-fc`` and ``ams-ground`` as three
processes over UDP in lockstep (:mod:`tools.sitl_mavlink`); the run directory also holds
their logs (truth, setpoints, .tlog). The `paper` fidelity always runs in process.

In process, one loop drives all three parties at the plant's 1 kHz step:
ground setpoints (50 Hz offboard stream) → firmware tasks due now → actuator command
held over the step → plant step → sensor samples (or, `paper`, truth plus noise) back to
the firmware. Time is the plant's simulated clock (lockstep).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ams_common.vehicle import VehicleParams
from ams_fc.estimation.alignment import in_flight_alignment
from ams_fc.estimation.config import InitialGuess
from ams_fc.firmware import Firmware, FirmwareConfig
from ams_fc.topics import EncoderMeasurement, PoseMeasurement, TrajectorySetpoint
from sim_plant.commands import RotorCommand, WrenchCommand
from sim_plant.plant import Plant, PlantState
from sim_plant.sensors import SensorProfile
from tools.drivers import PaperStateSource, measurement
from tools.interrupts import ctrl_c_interrupts
from tools.metrics import ErrorLog, format_table
from tools.netem import add_fault_options, fault_from_args
from tools.plots import write_figures
from tools.run_spec import RunSpec, plant_config, run_metrics
from tools.scenario import CELLS, Scenario, load_scenario, scenario_names
from tools.sitl_mavlink import NetemSpec, run_mavlink

__all__ = ["RunSpec", "main", "run_inproc", "setpoint"]

OFFBOARD_RATE_HZ = 50.0
PARAM_DIR = Path(__file__).resolve().parent / "params"


def load_param_file(firmware: Firmware, path: Path) -> None:
    """Set every ``NAME = value`` of a TOML parameter file (ValueError names the bad one)."""
    for name, value in tomllib.loads(path.read_text(encoding="utf-8")).items():
        firmware.params.set(name, value)


def setpoint(scenario: Scenario, t: float, vehicle: VehicleParams, t_us: int) -> TrajectorySetpoint:
    """The offboard setpoint the ground script sends at scenario time t."""
    r = scenario.reference(t, vehicle)
    return TrajectorySetpoint(
        t_us=t_us, position=r.position, velocity=r.velocity, acceleration=r.acceleration,
        yaw=r.yaw, joint_angles=r.joints, joint_rates=r.joint_rates,
        joint_accelerations=r.joint_accelerations,
    )  # fmt: skip


def run_inproc(
    spec: RunSpec,
    firmware_config: FirmwareConfig | None = None,
    progress: bool = False,
    observer: Callable[[Firmware, Plant], None] | None = None,
    log: ErrorLog | None = None,
) -> tuple[dict, ErrorLog]:
    """Fly one run in process; returns (metrics.json content, the error log).

    ``observer(firmware, plant)`` is called after every step (tests and tools watching the
    adaptive estimates or the state over a run; it must not change either). ``log``
    (default: a new :class:`ErrorLog` of the true vehicle) receives every step's sample;
    the memory benchmark passes one that also samples the process's RSS.
    """
    scenario = load_scenario(spec.scenario)
    config = plant_config(scenario, spec.seed, spec.wind_scale)
    truth = config.vehicle
    nominal = truth.with_mass_error(spec.mass_error)
    fw_config = firmware_config or FirmwareConfig()
    fw_config = dataclasses.replace(
        fw_config, system=dataclasses.replace(fw_config.system, controller=spec.controller)
    )
    paper = spec.fidelity == "paper"
    firmware = Firmware(nominal, fw_config, external_state=paper)
    if paper:
        load_param_file(firmware, PARAM_DIR / "paper.toml")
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
    inner_period = firmware.scheduler.tasks[-1].period_us
    log = log if log is not None else ErrorLog(truth)

    failsafe: str | None = None  # the first failsafe of the flight, if any
    lost: str | None = None  # why the simulated vehicle was lost, if it was
    wall = time.perf_counter()
    # The run starts in flight: the offboard stream is already flowing (one setpoint a
    # period before t = 0), the vehicle armed and in offboard as a ground script leaves it.
    firmware.push(setpoint(scenario, 0.0, truth, -sp_period), -sp_period)
    for _ in tqdm(range(steps), disable=not progress, desc=spec.label, unit="ms", mininterval=0.5):
        t_us = plant.t_us
        if t_us % sp_period == 0:
            firmware.push(setpoint(scenario, t_us * 1e-6, truth, t_us), t_us)
        if paper and t_us % inner_period == 0:
            firmware.push(state_source.state(plant.truth()))
        for s in samples:
            firmware.push(measurement(s, profile))
        if t_us == 0:
            firmware.advance_to(0)  # the estimator publishes its first state
            firmware.start_in_flight(0)
        firmware.advance_to(t_us)
        if failsafe is None and firmware.commander.failsafe is not None:
            failsafe = f"{firmware.commander.failsafe} (t = {t_us * 1e-6:.2f} s)"
        if scenario.payload_mass and t_us == round(scenario.payload_time * 1e6):
            plant.set_vehicle(truth.with_payload(scenario.payload_mass))
        command = _command(firmware, paper)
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

    metrics = run_metrics(spec, scenario, log, duration, wall, {
        "mode": "inproc",
        "failsafe": failsafe,
        "lost": lost,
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


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="ams-sitl", description=__doc__.splitlines()[0])
    p.add_argument(
        "scenario", help=f"scenario name ({', '.join(scenario_names())}), a TOML path, or 'all'"
    )
    p.add_argument(
        "--mode",
        choices=["mavlink", "inproc"],
        default="mavlink",
        help="mavlink (default): ams-plant, ams-fc and ams-ground as three processes over "
        "UDP in lockstep; inproc: one process. The paper fidelity always runs in process "
        "(its generalized forces travel in no actuator message)",
    )
    p.add_argument(
        "--fidelity", help="paper, firmware, or both: paper,firmware (default firmware; all: both)"
    )
    p.add_argument(
        "--mass-error", help="δ, or several: --mass-error=-0.2,0.2 (default -0.2; all: both)"
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="--mode mavlink on the wall clock: the plant paced at 1 kHz with the latest "
        "command (no lockstep), the FC measuring its tasks' lateness (metrics: realtime)",
    )
    for link in ("plant", "ground"):  # network faults (--mode mavlink): a tools.netem relay
        add_fault_options(p, f"{link}-link-", f"the {link} link (--mode mavlink)")
    p.add_argument(
        "--plant-timeout",
        type=float,
        metavar="S",
        help="lockstep: the plant's wall seconds without an answer before it resends "
        "(ams-plant --timeout; default 2): a lossy plant link recovers that fast",
    )
    p.add_argument(
        "--plant-resends",
        type=int,
        metavar="N",
        help="lockstep: resends of one HIL_SENSOR before the plant gives up (ams-plant "
        "--resends; default 3)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=["adaptive", "baseline"], default="adaptive")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    p.add_argument("--out", default="out", help="output directory (default ./out)")
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    every = args.scenario == "all"
    args.fidelity = args.fidelity or ("paper,firmware" if every else "firmware")
    args.mass_error = args.mass_error or ("-0.2,0.2" if every else "-0.2")
    try:
        args.fidelities = [f.strip() for f in args.fidelity.split(",")]
        bad = [f for f in args.fidelities if f not in ("paper", "firmware")]
        if bad:
            raise ValueError(f"--fidelity: unknown {bad}")
        args.mass_errors = [float(x) for x in args.mass_error.split(",")]
        if any(not -0.9 <= d <= 2.0 for d in args.mass_errors):
            raise ValueError("--mass-error: must be in [-0.9, 2]")
        args.scenarios = ["I", "II"] if args.scenario == "all" else [args.scenario]
        for name in args.scenarios:
            load_scenario(name)
        if args.duration is not None and not 0.0 < args.duration <= 3600.0:
            raise ValueError("--duration: must be in (0, 3600] s")
        if args.seed < 0:
            raise ValueError("--seed: must be non-negative")
        if args.realtime and args.mode != "mavlink":
            raise ValueError("--realtime: only with --mode mavlink (in process is lockstep)")
        args.netem = NetemSpec(
            fault_from_args(args, "plant_link_"), fault_from_args(args, "ground_link_"), args.seed
        )
        if args.netem.links() and args.mode != "mavlink":
            raise ValueError("--plant-link-*/--ground-link-*: only with --mode mavlink")
        if args.plant_timeout is not None and not 0.0 < args.plant_timeout <= 3600.0:
            raise ValueError("--plant-timeout: must be in (0, 3600] s")
        if args.plant_resends is not None and not 0 <= args.plant_resends <= 1000:
            raise ValueError("--plant-resends: must be in [0, 1000]")
    except ValueError as err:
        p.error(str(err))
    return args


def summary_table(results: list[dict]) -> str:
    """All runs of one scenario side by side with the paper: RMS per cell."""
    lines = []
    for name in dict.fromkeys(r["scenario"] for r in results):
        runs = [r for r in results if r["scenario"] == name]
        paper = runs[0]["paper_table"]
        heads = [f"{r['fidelity'][:5]} δ{r['mass_error']:+.1f}" for r in runs]
        lines.append(f"scenario {name} — RMS errors (m, deg); ✓ at or below the paper")
        lines.append(f"{'cell':7s} {'paper':>8s} " + " ".join(f"{h:>13s}" for h in heads))
        for c in CELLS:
            ref = paper["rms"].get(c) if paper else None
            row = f"{c:7s} {ref if ref is not None else float('nan'):8.3f} "
            for r in runs:
                v = r["rms"][c]
                mark = "" if ref is None else (" ✓" if v <= ref else " ✗")
                row += f" {v:11.4f}{mark}"
            lines.append(row)
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    try:
        with ctrl_c_interrupts():  # even started as a background job (SIGINT ignored)
            return _main(argv)
    except KeyboardInterrupt:  # the children are already stopped (run_mavlink's finally)
        print("ams-sitl: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    args = _parse(argv)
    out_root = Path(args.out)
    failed = 0
    results = []
    for name in args.scenarios:
        for fidelity in args.fidelities:
            for delta in args.mass_errors:
                spec = RunSpec(name, fidelity, delta, args.seed, args.controller, args.duration)
                out = out_root / spec.label
                out.mkdir(parents=True, exist_ok=True)
                progress = sys.stderr.isatty()
                try:
                    if args.mode == "mavlink" and fidelity == "firmware":
                        metrics, log = run_mavlink(
                            spec, out, progress, args.realtime, args.netem,
                            args.plant_timeout, args.plant_resends,
                        )  # fmt: skip
                    else:
                        metrics, log = run_inproc(spec, progress=progress)
                except (RuntimeError, ValueError, FloatingPointError) as err:
                    print(f"ams-sitl: {spec.label}: {err}", file=sys.stderr)
                    failed += 1
                    continue
                (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
                np.savez_compressed(out / "series.npz", series=log.time_series())
                if not args.no_figures:
                    write_figures(log.time_series(), log.vehicle, out, spec.label)
                paper = load_scenario(name).paper
                title = (
                    f"scenario {name}, {fidelity} fidelity, {metrics['mode']}, {args.controller}, "
                    f"δ = {delta:+.1f}, seed {args.seed} — "
                    f"real-time factor {metrics['real_time_factor']:.1f}×"
                )
                print(format_table(title, metrics, paper))
                if metrics.get("failsafe"):  # scored as flown: up to the failsafe, and after
                    print(f"  ! the flight ended in a failsafe: {metrics['failsafe']}")
                if metrics.get("lost"):
                    print(f"  ! {metrics['lost']} (scored from t = {metrics['scored_from_s']} s)")
                print(f"  → {out}/metrics.json\n")
                results.append(metrics)
    if len(results) > 1:
        table = summary_table(results)
        print(table)
        (out_root / "summary.txt").write_text(table, encoding="utf-8")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
