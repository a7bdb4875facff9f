"""Whole-stack flights in process: plant, firmware and ground setpoints in lockstep."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tools.inproc import run_inproc
from tools.run_spec import RunSpec
from tools.scenario import CELLS
from tools.sitl import main


def test_metrics_schema_and_a_short_paper_flight(tmp_path):
    assert (
        main(
            ["I", "--fidelity", "paper", "--duration", "7", "--out", str(tmp_path), "--no-figures"]
        )
        == 0
    )
    (path,) = tmp_path.glob("*/metrics.json")
    m = json.loads(path.read_text())
    for key in ("scenario", "fidelity", "mass_error", "seed", "rms", "max", "sim_time_s",
                "wall_time_s", "real_time_factor"):  # fmt: skip
        assert key in m
    assert set(m["rms"]) == set(m["max"]) == set(CELLS)
    assert (m["scenario"], m["fidelity"], m["mass_error"], m["seed"]) == ("I", "paper", -0.2, 0)
    assert m["rms"]["X"] < 0.005 and m["rms"]["Z"] < 0.01 and m["rms"]["phi"] < 0.1


def test_a_task_error_in_process_is_in_the_metrics_and_fails_safe():
    """The outer task made to raise from t = 5 s (the firmware's test hook): counted with
    its message in metrics.json, and the failsafe lands without it (docs/faults.md)."""
    injected = []

    def inject(firmware, plant) -> None:
        if not injected:  # after the first step
            firmware.inject_task_fault("outer", 5_000_000)
            injected.append(plant.t_us)

    m, _ = run_inproc(RunSpec("I", "firmware", 0.0, duration=6.0), observer=inject)
    outer = m["task_errors"]["outer"]
    # 100 Hz from 5 s to 6 s (the last run may fall after the last step)
    assert 99 <= outer["errors"] <= 101 and "InjectedTaskError" in outer["last_error"]
    assert all(e["errors"] == 0 for name, e in m["task_errors"].items() if name != "outer")
    assert m["failsafe"].startswith("Failsafe: outer task failing") and "landing" in m["failsafe"]
    assert m["lost"] is None


def test_the_same_seed_flies_the_same_flight():
    a, _ = run_inproc(RunSpec("I", "firmware", 0.2, seed=3, duration=5.5))
    b, _ = run_inproc(RunSpec("I", "firmware", 0.2, seed=3, duration=5.5))
    assert a["rms"] == b["rms"] and a["max"] == b["max"]


@pytest.mark.parametrize("scenario", ["II", "pickup"])
def test_adaptive_beats_the_baseline(scenario):
    """Scenario II's position and attitude cells; after the 0.2 kg payload step the body's
    and the joints' cells (the end effector's are set by the tilt both controllers need to
    reject the disturbance, see the closing note). Paper fidelity."""
    adaptive, _ = run_inproc(RunSpec(scenario, "paper", -0.2, duration=20.0))
    baseline, _ = run_inproc(RunSpec(scenario, "paper", -0.2, controller="baseline", duration=20.0))
    attitude = ("phi", "theta", "psi")
    cells = (
        ("X", "Y", "Z", *attitude)
        if scenario == "II"
        else ("X", "Y", "Z", *attitude, "zeta1", "zeta2")
    )
    worse = {c: (adaptive["rms"][c], baseline["rms"][c]) for c in cells
             if adaptive["rms"][c] >= baseline["rms"][c]}  # fmt: skip
    assert not worse


def test_adaptive_estimates_stay_bounded_over_60_s_with_disturbance_and_noise():
    """Scenario II's disturbance (the stronger one) and the lab noise, 60 s, `paper`
    fidelity (the firmware fidelity's long flight, 600 s with saturation, is the fault
    test tests/faults/test_adaptation.py). (On the rotors the scored yaw torques exceed the
    yaw authority of ≈ 0.47 N m — the vehicle can be spun by the disturbance, whatever the
    controller; see docs.)"""
    m, log = run_inproc(RunSpec("II", "paper", -0.2, duration=60.0))
    est = m["estimates"]
    values = np.concatenate([np.ravel(v) for v in est.values()])
    assert np.isfinite(values).all()
    ratio = np.array(est["inner_theta_hat_over_nominal"])
    assert np.all(
        (ratio[[0, 1, 2, 3, 4, 6, 7]] >= 0.25 - 1e-9) & (ratio[[0, 1, 2, 3, 4, 6, 7]] <= 4.0 + 1e-9)
    )
    # D̂ within its projection box around m_n g e₃ (MRAC_DST_MAX = 20 N per axis)
    assert np.all(np.abs(np.array(est["mrac_D_hat"]) - [0.0, 0.0, 2.4 * 9.81]) <= 20.0 + 1e-9)
    series = log.time_series()
    assert np.abs(series[:, 1:4] - series[:, 9:12]).max() < 1.0  # never flew away


def _fly_from_the_ground(setpoint, duration_s: float, land_at_s: float | None = None):
    """Firmware fidelity from a landed start, no disturbance: armed in OFFBOARD at 1 s,
    flying ``setpoint(t_s)`` (position only, streamed at 50 Hz), AUTO_LAND at ``land_at_s``.
    Returns the plant's q (N, 8) at 1 kHz and the firmware."""
    from ams_common.typed_config import with_overrides
    from ams_fc.commander import FlightMode
    from ams_fc.estimation.alignment import ground_alignment
    from ams_fc.firmware import Firmware
    from ams_fc.topics import EncoderMeasurement, PoseMeasurement, TrajectorySetpoint
    from sim_plant.commands import RotorCommand
    from sim_plant.config import PlantConfig
    from sim_plant.plant import Plant, PlantState
    from tools.drivers import measurement

    config = with_overrides(PlantConfig(), {"disturbance.enabled": False})
    plant, fw = Plant(config), Firmware(config.vehicle)
    samples = plant.reset(PlantState.landed(config))
    first = {type(m): m for m in (measurement(s, config.sensors) for s in samples)}
    fw.reset(0, ground_alignment(first[PoseMeasurement], first[EncoderMeasurement].angles))
    zero2, zero3 = np.zeros(2), np.zeros(3)
    land_us = None if land_at_s is None else round(land_at_s * 1e6)
    q = []
    for _ in range(round(duration_s * 1000)):
        t = plant.t_us
        if t % 20_000 == 0 and (land_us is None or t < land_us):
            position = np.asarray(setpoint(t * 1e-6), float)
            sp = TrajectorySetpoint(t, position, zero3, zero3, 0.0, zero2, zero2, zero2, True)
            fw.push(sp, t)
        for s in samples:
            fw.push(measurement(s, config.sensors))
        fw.advance_to(t)
        if t == 1_000_000:
            assert fw.commander.arm(t).accepted
            assert fw.commander.set_mode(FlightMode.OFFBOARD, t).accepted
        if t == land_us:
            assert fw.commander.set_mode(FlightMode.AUTO_LAND, t).accepted
        out = fw.topics.actuator_outputs.latest
        samples = plant.step(RotorCommand(out.rotor_speeds, out.joint_torques))
        q.append(plant.state[0:8].copy())
    return np.array(q), fw


def test_take_off_from_the_ground_and_hover_with_the_arm_hanging():
    """Climb to 2 m and hover 12 s with ζ_d = 0 — the arm's joint loops must stay quiet on
    the filtered 12-bit encoders (with the earlier joint gains this went into a limit cycle
    and lost the arm)."""
    q, fw = _fly_from_the_ground(lambda t: (0.0, 0.0, 2.0), duration_s=15.0)
    hovering = q[6000:]  # from t = 6 s: armed at 1 s, then 1 s of spool-up [MPC_SPOOLUP_TIME]
    assert np.abs(hovering[:, 2] - 2.0).max() < 0.02
    assert np.rad2deg(np.abs(hovering[:, 6:8])).max() < 2.0
    assert fw.estimator.arm.reinitializations == 0


def test_position_steps_are_flown_smoothly_and_the_landing_is_detected():
    """A 1 m climb and a 1 m sideways step sent as bare positions (PX4's usual offboard use)
    are shaped by the MPC limits: the hanging arm stays within a few degrees (unshaped, the
    steps tilted the vehicle hard and swung the elbow past 100°). AUTO_LAND then touches
    down, levels (ground contact), detects the landing and disarms; the arm stays quiet on
    the ground (before the ground-contact stage, the attitude command from the vanishing
    thrust vector rocked the vehicle and threw the arm, and landing was never detected)."""

    def setpoint(t: float) -> tuple[float, float, float]:
        return (1.0 if t >= 5.0 else 0.0, 0.0, 1.5)

    q, fw = _fly_from_the_ground(setpoint, duration_s=16.0, land_at_s=9.0)
    assert np.rad2deg(np.abs(q[:, 6:8])).max() < 4.0
    assert np.abs(q[8000:9000, 0] - 1.0).max() < 0.02  # settled on the new point
    assert fw.commander.landed and not fw.commander.armed
    assert "Landing detected" in fw.commander.events and "Disarmed" in fw.commander.events
    assert q[-1, 2] < 0.41  # on its feet (0.40 m)
