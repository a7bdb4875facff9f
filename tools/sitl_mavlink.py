"""`ams-sitl --mode mavlink`: the scenario flown by three processes over MAVLink/UDP.

    ams-plant  ──HIL_SENSOR, ATT_POS_MOCAP, ARM_ENC──▶  ams-fc  ◀──setpoints──  ams-ground
               ◀──────HIL_ACTUATOR_CONTROLS─────────          ──telemetry──▶

The runner writes the plant's configuration (the scenario's disturbance, the seed), picks
free loopback ports, starts the flight controller, the ground script and the plant — in
that order, so that each finds its peer — and waits for the plant to finish the scenario's
duration in lockstep. The run starts as the in-process one does: hovering at the first
reference (``ams-plant --start hover``), the estimator aligned on the t = 0 pose and the
vehicle armed in OFFBOARD once the ground's stream flows (``ams-fc --in-flight``,
``ams-ground --in-flight``).

Scoring reads the two logs the processes write as they fly: the plant's ground truth of
every step (``truth.npy``) and the outer loop's attitude setpoints (``setpoints.npy``, for the
φ, θ cells) — the same errors as in process, sampled at the same instants. The run
directory keeps everything: both logs, the FC's telemetry log (``ams_fc.tlog``), its
ULog flight log (``ams_fc.ulg``, docs/ulog.md), its counters (``fc_stats.json``) and each
process's output (``*.log``).

Network faults (``netem``, docs/network_faults.md): a :mod:`tools.netem` relay process on the
plant link (the plant sends to the relay, the relay to the FC's plant port) and/or on the
offboard ground link (the FC sends to the relay, the relay to the ground's port); replies
come back through it. Its counters land in ``netem_<link>.json`` and the metrics.

Every child is killed on failure, time-out or Ctrl-C; a failure names the process and the
last line it printed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w
from tqdm import tqdm

from ams_common.cli import read_ready_file
from ams_common.vehicle import VehicleParams
from ams_fc.firmware import FirmwareConfig
from ams_fc.flight_log import attitude_setpoints
from mavlink_bridge.transport import free_udp_ports
from sim_plant.config import dump_config
from sim_plant.process import LOST_EXIT
from tools.goals import Outcome
from tools.ground import FAILSAFE_EXIT
from tools.interrupts import terminate_with_parent
from tools.kernels import warm_kernels
from tools.mass_estimate import pickup_adaptation, trace_from_tlog
from tools.metrics import ErrorLog
from tools.netem import LinkFault, fault_args
from tools.run_spec import RunSpec, plant_config, run_metrics
from tools.scenario import Scenario, load_scenario

__all__ = ["NetemSpec", "run_mavlink", "stop_process"]

# Wall seconds for the processes to find each other: a bound against a hang (the FC's
# start-up alone took 19 s on a machine loaded 5× over).
_START_TIMEOUT_S = 180.0
_STALL_TIMEOUT_S = 30.0  # wall seconds without simulated progress
_POLL_S = 0.2
_HOST = "127.0.0.1"


@dataclass(frozen=True)
class NetemSpec:
    """Network faults for a run: a relay on each link that has a (non-clean) fault."""

    plant: LinkFault | None = None  # plant ⇄ FC: forward = sensors, back = actuator commands
    ground: LinkFault | None = None  # FC ⇄ ams-ground: forward = telemetry, back = setpoints
    seed: int = 0

    def links(self) -> dict[str, LinkFault]:
        faults = {"plant": self.plant, "ground": self.ground}
        return {name: f for name, f in faults.items() if f is not None and not f.clean}


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM (the processes write their logs on it), SIGKILL if that is not enough."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout)


def _csv(values: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in values)  # repr: the exact float, no rounding


class _Children:
    """The three processes: started with their output in the run directory, all killed
    when the run ends, however it ends — and, on Linux, when the runner itself is killed."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen] = {}
        self.failsafe = ""  # the ground's failsafe line, if the flight ended in one
        self.lost = ""  # the plant's line, if the simulated vehicle was lost
        self._files: list = []

    def start(self, name: str, module: str, args: list[str]) -> None:
        log = open(self.out / f"{name}.log", "w", encoding="utf-8")  # noqa: SIM115
        self._files.append(log)
        runner = os.getpid()
        self.procs[name] = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=lambda: terminate_with_parent(runner),
        )

    def ready_file(self, name: str) -> Path:
        """Where the child ``name`` announces it serves (its ``--ready-file``)."""
        return self.out / f"{name}.ready.json"

    def wait_until_ready(self, name: str, timeout: float) -> dict:
        """Until the child has written its ready file (ams_common.cli.READY_KEYS) and return
        it; RuntimeError if the child exits or ``timeout`` wall seconds pass."""
        deadline = time.monotonic() + timeout
        while (ready := read_ready_file(self.ready_file(name))) is None:
            why = self.failed()
            if why is not None:
                raise RuntimeError(why)
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name} not ready after {timeout:g} s: {self.last_line(name)}")
            time.sleep(0.05)
        return ready

    def failed(self) -> str | None:
        """The first child that exited with an error, named with its last output line.

        The ground script ending on the vehicle's failsafe (exit status FAILSAFE_EXIT) is
        the flight's outcome, not a failure of the run: it is kept in ``failsafe`` and the
        plant flies on to the end of the scenario (the FC lands the vehicle)."""
        for name, proc in self.procs.items():
            code = proc.poll()
            if name == "ground" and code == FAILSAFE_EXIT:
                self.failsafe = self.failsafe or self.last_line(name)
                continue
            if name == "plant" and code == LOST_EXIT:  # also an outcome: scored as flown
                self.lost = self.lost or self.last_line(name, containing="vehicle lost at")
                continue
            if code not in (None, 0):
                return f"{name} exited with status {code}: {self.last_line(name)}"
        return None

    def last_line(self, name: str, containing: str = "") -> str:
        """The child's last non-empty output line (that contains ``containing``)."""
        lines = (self.out / f"{name}.log").read_text(encoding="utf-8", errors="replace")
        lines = [ln for ln in lines.splitlines() if ln.strip() and containing in ln]
        return lines[-1] if lines else "(no output)"

    def stop(self, name: str, timeout: float = 10.0) -> None:
        stop_process(self.procs[name], timeout)

    def cpu_seconds(self, name: str) -> float | None:
        """User + system CPU time the child has used so far (Linux /proc), else None."""
        try:
            fields = Path(f"/proc/{self.procs[name].pid}/stat").read_text().rsplit(")", 1)[1]
        except OSError:  # exited already, or no /proc
            return None
        utime, stime = (int(v) for v in fields.split()[11:13])
        return (utime + stime) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        for name in self.procs:
            self.stop(name, timeout=5.0)
        for f in self._files:
            f.close()


def _rows(path: Path) -> int:
    """Rows in a growing .npy log (its header is rewritten after every flush)."""
    with contextlib.suppress(OSError, ValueError, EOFError):  # EOFError: created, not written
        return len(np.load(path, mmap_mode="r"))
    return 0


def run_mavlink(
    spec: RunSpec,
    out: Path,
    progress: bool = False,
    realtime: bool = False,
    netem: NetemSpec | None = None,
    plant_timeout_s: float | None = None,
    plant_resends: int | None = None,
) -> tuple[dict, ErrorLog]:
    """Fly one run as three processes; returns (metrics.json content, the error log).

    ``realtime``: the plant steps on the wall clock with the latest command (no lockstep)
    and the FC measures its tasks' start lateness; the metrics gain a ``realtime`` entry.
    ``netem``: relays injecting network faults (the metrics gain their counters, ``netem``).
    ``plant_timeout_s``, ``plant_resends``: the plant's lockstep resend time-out and how
    many resends it makes before giving up (``ams-plant --timeout``, ``--resends``).
    """
    if spec.fidelity != "firmware":
        raise ValueError(
            "--mode mavlink: only the firmware fidelity (the paper fidelity applies the "
            "generalized forces directly, which no actuator message carries); use --mode inproc"
        )
    if spec.ablated:
        raise ValueError(
            "--mode mavlink: the ideal-part runs (true state, no motor lag) fly in process"
        )
    scenario = load_scenario(spec.scenario)
    config = plant_config(scenario, spec)
    truth = config.vehicle
    duration = spec.duration if spec.duration is not None else scenario.duration
    dt_us = config.sim.dt_us
    end_us = round(duration * 1e6)
    out.mkdir(parents=True, exist_ok=True)
    (out / "plant.toml").write_text(dump_config(config), encoding="utf-8")
    (out / "params.toml").write_text(tomli_w.dumps(dict(spec.params)), encoding="utf-8")
    truth_path, setpoint_path = out / "truth.npy", out / "setpoints.npy"
    plant_port, ground_port, ground_local, gcs_local, *relay_ports = free_udp_ports(6)
    netem = netem or NetemSpec()
    relays = netem.links()
    # Where the plant and the FC send: the relay's port on a faulty link, else the peer's.
    send_to = {"plant": plant_port, "ground": ground_port}

    # Compiled here, once, if the cache is cold: the FC and the plant then load the kernels
    # from numba's cache, and the clock below measures the flight only.
    fw_config = FirmwareConfig()
    fw_config = dataclasses.replace(
        fw_config, system=dataclasses.replace(fw_config.system, controller=spec.controller)
    )
    compile_s = warm_kernels(truth.with_mass_error(spec.mass_error), fw_config, config)
    children = _Children(out)
    try:
        for (name, fault), port in zip(relays.items(), relay_ports, strict=False):
            children.start(f"netem_{name}", "tools.netem", [
                "--listen", f"{_HOST}:{port}", "--to", f"{_HOST}:{send_to[name]}",
                *fault_args(fault), "--seed", str(netem.seed),
                "--stats", str(out / f"netem_{name}.json"), *(["--realtime"] if realtime else []),
                "--ready-file", str(children.ready_file(f"netem_{name}")),
            ])  # fmt: skip
            children.wait_until_ready(f"netem_{name}", _START_TIMEOUT_S)
            send_to[name] = port
        children.start("fc", "ams_fc.mavlink_fc", [
            "--bind", "127.0.0.1", "--plant-port", str(plant_port),
            "--gcs", f"127.0.0.1:{send_to['ground']}@{ground_local}",
            "--gcs", f"127.0.0.1:14550@{gcs_local}",  # a QGroundControl may watch
            "--mass-error", repr(spec.mass_error), "--controller", spec.controller,
            "--param-file", str(out / "params.toml"),
            "--in-flight", "--setpoint-log", str(setpoint_path),
            "--tlog", str(out / "ams_fc.tlog"), "--ulog", str(out / "ams_fc.ulg"),
            "--stats", str(out / "fc_stats.json"), "--ready-file", str(children.ready_file("fc")),
            *(["--realtime"] if realtime else []),
        ])  # fmt: skip
        children.wait_until_ready("fc", _START_TIMEOUT_S)
        children.start("ground", "tools.ground", [
            "--connect", f"udpin:127.0.0.1:{ground_port}", "--scenario", spec.scenario,
            "--in-flight", "--no-land", "--duration", repr(duration),
            "--timeout", repr(_START_TIMEOUT_S), "--ready-file", str(children.ready_file("ground")),
        ])  # fmt: skip
        plant_args = [
            "--fc", f"127.0.0.1:{send_to['plant']}", "--config", str(out / "plant.toml"),
            "--start", "hover", "--position", _csv(scenario.initial_position()),
            "--zeta-rad", _csv(scenario.initial_joints(truth)),
            # one step more than the scored duration: the state *at* the end is scored too
            "--duration", repr((end_us + dt_us) * 1e-6),
            "--wait-for-fc", "--truth-log", str(truth_path),
            "--stats", str(out / "plant_stats.json"), *(["--realtime"] if realtime else []),
            *(["--timeout", repr(plant_timeout_s)] if plant_timeout_s is not None else []),
            *(["--resends", str(plant_resends)] if plant_resends is not None else []),
        ]  # fmt: skip
        if scenario.payload_mass:
            plant_args += ["--payload-mass", repr(scenario.payload_mass),
                           "--payload-time", repr(scenario.payload_time)]  # fmt: skip
        children.wait_until_ready("ground", _START_TIMEOUT_S)
        wall = time.perf_counter()  # the FC is up (warm), the ground waits: the flight starts
        children.start("plant", "sim_plant.process", plant_args)
        _wait_for_plant(children, truth_path, end_us // dt_us + 1, spec.label, progress)
        wall = time.perf_counter() - wall
        # The plant has exited (its CPU is gone with it); the FC and the ground still run.
        cpu = {name: children.cpu_seconds(name) for name in ("fc", "ground")}
        children.stop("ground")
        children.stop("fc")  # SIGTERM: the FC closes its logs
        for name in relays:
            children.stop(f"netem_{name}")  # SIGTERM: the relay writes its counters
    finally:
        children.close()

    rows = np.load(truth_path)
    # A vehicle lost before the scoring window is scored over what it flew (marked "lost").
    lost_early = bool(children.lost) and rows["t_us"][-1] * 1e-6 < scenario.score_start
    score_start = 0.0 if lost_early else scenario.score_start
    log = _score(scenario, truth, rows, np.load(setpoint_path), end_us, score_start)
    stats = json.loads((out / "fc_stats.json").read_text(encoding="utf-8"))
    plant_stats = json.loads((out / "plant_stats.json").read_text(encoding="utf-8"))
    outcome = Outcome(
        children.failsafe.removeprefix("ams-ground: failsafe: ") or None,
        children.lost.removeprefix("ams-plant: ") or None,
    )
    extra = {
        "mode": "mavlink",
        "compile_s": compile_s,
        "scored_from_s": score_start,
        "task_cpu_us": {name: t["cpu_mean_us"] for name, t in stats["tasks"].items()},
        "task_runs": {name: t["runs"] for name, t in stats["tasks"].items()},
        "task_errors": {
            name: {"errors": t["errors"], "last_error": t["last_error"]}
            for name, t in stats["tasks"].items()
        },
        "links": {"plant": stats["plant"], "ground": stats["ground"]},
    }
    # Where the wall time goes: CPU seconds per simulated second of each process, start-up
    # and warm-up included (the plant reports its own: it has exited by now).
    cpu["plant"] = plant_stats["cpu_s"]
    # The exchange's own pace: from the FC's first answer to the end, without the start of
    # three Python processes and the FC's warm-up (which the wall time above includes).
    sim_s, wall_s = (plant_stats["process"][k] for k in ("answered_sim_s", "answered_wall_s"))
    extra["lockstep_real_time_factor"] = sim_s / wall_s if wall_s > 0 else None
    extra["cpu_s_per_sim_s"] = {
        name: None if seconds is None else seconds / duration for name, seconds in cpu.items()
    }
    if relays:
        extra["netem"] = {
            name: json.loads((out / f"netem_{name}.json").read_text(encoding="utf-8"))
            for name in relays
        }
    if realtime:
        extra["realtime"] = {
            "tasks": stats["tasks"],
            "plant_step_lateness_us": plant_stats["process"]["lateness"],
            "plant_answers": plant_stats["process"]["answers"],
            "plant_steps": plant_stats["process"]["steps"],
        }
    if scenario.payload_mass:  # the FC's telemetry log holds its M_EST stream
        log.mass_trace = trace_from_tlog(out / "ams_fc.tlog")
        extra["adaptation"] = pickup_adaptation(log.mass_trace, scenario, config)
    return run_metrics(spec, scenario, config, log, outcome, (duration, wall), extra), log


def _wait_for_plant(
    children: _Children, truth_path: Path, steps: int, label: str, progress: bool
) -> None:
    """Until the plant has stepped the whole run; RuntimeError on a failure or a stall."""
    bar = tqdm(total=steps, disable=not progress, desc=label, unit="ms", mininterval=0.5)
    done, last_change = 0, time.monotonic()
    limit = _START_TIMEOUT_S
    with bar:
        while True:
            why = children.failed()
            if why is not None:
                raise RuntimeError(why)
            rows = _rows(truth_path)
            if rows != done:
                bar.update(rows - done)
                done, last_change, limit = rows, time.monotonic(), _STALL_TIMEOUT_S
            if children.procs["plant"].poll() in (0, LOST_EXIT):
                break
            if time.monotonic() - last_change > limit:
                raise RuntimeError(
                    f"no simulated progress for {limit:g} s (plant: {children.last_line('plant')}"
                    f"; fc: {children.last_line('fc')}; ground: {children.last_line('ground')})"
                )
            time.sleep(_POLL_S)
    # The plant may have exited after the loop's last look at the children: read its outcome
    # (a lost vehicle), or a step count short of the run would be taken for a failure.
    why = children.failed()
    if why is not None:
        raise RuntimeError(why)
    rows = _rows(truth_path)
    if rows < steps and not children.lost:
        raise RuntimeError(f"plant stopped after {rows} of {steps} steps")


def _score(
    scenario: Scenario,
    vehicle: VehicleParams,
    truth: np.ndarray,
    setpoint_rows: np.ndarray,
    end_us: int,
    score_start: float,
) -> ErrorLog:
    """The in-process runner's errors from the logs: the state after each step, against
    the reference then and the attitude command the firmware held over that step."""
    log = ErrorLog(vehicle)
    commands = attitude_setpoints(setpoint_rows)
    t_steps = truth["t_us"]
    # The command the firmware held over the step [t_{k-1}, t_k): published by t_{k-1}.
    held = np.searchsorted(setpoint_rows["t_us"], t_steps[:-1], side="right") - 1
    for k in range(1, len(truth)):
        t_us = int(t_steps[k])
        if t_us > end_us:
            break
        j = int(held[k - 1])
        euler_cmd = commands[j].euler_at(t_us)[0] if j >= 0 else np.zeros(3)
        t = t_us * 1e-6
        log.add(t, truth["q"][k], scenario.reference(t, vehicle), euler_cmd, t >= score_start)
    return log
