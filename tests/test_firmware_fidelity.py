"""The `firmware` fidelity's contract (docs/conventions.md): disturbances the rotors can answer, a
heading that survives a torque beyond them, an arm loop quiet at every pose, and outcomes
told as outcomes."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from ams_common.vehicle import RotorParams, VehicleParams, moment_authority
from ams_fc.estimation.config import ArmConfig
from sim_plant.config import PlantConfig
from tests.flight_harness import hover_flight
from tools.goals import FIRMWARE_FLOORS, Outcome, goals
from tools.inproc import run_inproc
from tools.metrics import ErrorLog, format_table
from tools.run_spec import AUTHORITY_FRACTION, RunSpec, plant_config, run_metrics
from tools.scenario import CELLS, load_scenario
from tools.sitl import summary_table
from tools.tilt_floor import tilt_floor
from tools.trajectory import Reference


# --- 1. the disturbance the rotors can answer ------------------------------------------------
def _hand_authority(v: VehicleParams) -> np.ndarray:
    """Quad-X at hover: each rotor can move ΔT = min(T_max − T_h, T_h − T_min) either way;
    roll and pitch act on a lever arm/√2 from each hub, yaw on k_m/k_f per newton."""
    r = v.rotors
    t_hover = v.total_mass * v.g / 4.0
    dt = min(r.k_f * r.omega_max**2 - t_hover, t_hover - r.k_f * r.omega_min**2)
    lever = r.arm_length / math.sqrt(2.0)
    return np.array([4 * dt * lever, 4 * dt * lever, 4 * dt * r.km_over_kf])


@pytest.mark.unit
@pytest.mark.parametrize(
    "vehicle",
    [
        VehicleParams(),
        # rotors near their top speed at hover: the upper limit is the one that binds
        VehicleParams(rotors=RotorParams(omega_max=1000.0, arm_length=0.3)),
        VehicleParams(m_b=1.5, rotors=RotorParams(km_over_kf=0.05, omega_min=300.0)),
    ],
)
def test_the_moment_authority_is_the_hand_computed_quad_x(vehicle):
    np.testing.assert_allclose(moment_authority(vehicle), _hand_authority(vehicle), rtol=1e-6)


@pytest.mark.unit
def test_default_vehicle_authority_and_the_scored_ranges():
    """The figures docs/conventions.md quotes: 5.20 / 5.20 / 0.471 N m at hover, so ±1.73 N m roll
    and pitch in II, ±0.8 N m in I (the paper's, already inside), ±0.157 N m yaw in both."""
    np.testing.assert_allclose(moment_authority(VehicleParams()), [5.2025, 5.2025, 0.47088],
                               rtol=1e-4)  # fmt: skip
    for name, roll in (("I", 0.8), ("II", 1.73418)):
        d = plant_config(load_scenario(name), RunSpec(name, "firmware")).disturbance
        np.testing.assert_allclose(d.torque_max, [roll, roll, 0.15696], rtol=1e-4)
        np.testing.assert_allclose(d.torque_min, [-roll, -roll, -0.15696], rtol=1e-4)
        paper = load_scenario(name).disturbance
        assert d.force_min == paper.force_min and d.force_max == paper.force_max
        # `paper` fidelity: the paper's ranges unchanged
        assert plant_config(load_scenario(name), RunSpec(name, "paper")).disturbance == paper


@pytest.mark.unit
def test_a_larger_drag_torque_ratio_moves_only_the_yaw_range():
    v = VehicleParams()
    stronger = dataclasses.replace(v, rotors=dataclasses.replace(v.rotors, km_over_kf=0.032))
    a, b = moment_authority(v), moment_authority(stronger)
    assert b[2] == pytest.approx(2 * a[2], rel=1e-6)
    np.testing.assert_allclose(b[0:2], a[0:2], rtol=1e-9)


@pytest.mark.unit
def test_metrics_record_the_ranges_flown_and_their_authority():
    scenario = load_scenario("II")
    config = plant_config(scenario, RunSpec("II", "firmware"))
    m = run_metrics(RunSpec("II"), scenario, config, _short_log(), Outcome(), (1.0, 1.0), {})
    d = m["disturbance"]
    assert d["authority_fraction"] == AUTHORITY_FRACTION
    np.testing.assert_allclose(d["moment_authority_Nm"], moment_authority(config.vehicle))
    assert d["torque_max_Nm"] == list(config.disturbance.torque_max)
    assert d["force_min_N"] == [-1.0, -1.0, -1.0] and d["force_max_N"] == [2.0, 2.0, 2.0]


# --- 2. a heading that holds -----------------------------------------------------------------
def test_a_yaw_torque_beyond_the_rotors_turns_the_vehicle_and_it_comes_back_the_short_way():
    """Twice the yaw authority for 0.5 s, then nothing. The vehicle turns with it (nothing
    can stop that); after the torque ends it brakes, returns to ψ* = 0 (mod 360°) from where
    the turn stopped — the short way, no further turn — within 3 s, with roll and pitch
    within 6°, the arm within 12° of its setpoint and the body within 3 cm."""
    torque = 2.0 * moment_authority(VehicleParams())[2]
    start, end = 1_000_000, 1_500_000

    def push(t_us: int, plant) -> None:
        if t_us == start:
            plant.set_external_wrench(torque=(0.0, 0.0, torque))
        elif t_us == end:
            plant.set_external_wrench()

    zeta_d = np.deg2rad([20.0, 30.0])
    flight = hover_flight(4.5, zeta_d=zeta_d, on_step=push)
    psi = np.rad2deg(np.unwrap(flight.q[:, 5]))
    after = flight.t >= end * 1e-6
    at_release = psi[after][0]
    assert at_release > 90.0  # it was turned: the torque was real
    stop = psi[after].max()  # where the turn stopped
    home = 360.0 * round(stop / 360.0)  # ψ* = 0, the nearest way round from there
    assert stop - at_release < 360.0  # braked at once: no further turn
    settled = flight.t >= end * 1e-6 + 3.0
    assert np.abs(psi[settled] - home).max() < 1.0
    assert np.abs(np.rad2deg(flight.qd[settled, 5])).max() < 5.0
    moving = flight.t >= start * 1e-6
    assert np.rad2deg(np.abs(flight.q[moving, 3:5])).max() < 6.0
    assert np.rad2deg(np.abs(flight.q[moving, 6:8] - zeta_d)).max() < 12.0
    assert np.abs(flight.q[moving, 0:3] - [0.0, 0.0, 2.0]).max() < 0.03
    assert flight.firmware.commander.failsafe is None


# --- 3. the arm loop at every pose -----------------------------------------------------------
def _encoder_rate_noise(config: ArmConfig, dt: float) -> float:
    """RMS of the arm filter's rate estimate with the joint still, from the encoders' noise
    and quantization alone (rad/s): the steady-state Kalman gain of the filter's own model
    (DARE), and the noise it passes (discrete Lyapunov) — independent of the firmware's code."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    q, R = config.accel_density, config.encoder_variance
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    H = np.array([[1.0, 0.0]])
    P = solve_discrete_are(F.T, H.T, Q, np.array([[R]]))
    K = P @ H.T / (H @ P @ H.T + R)
    A = (np.eye(2) - K @ H) @ F
    return math.sqrt(solve_discrete_lyapunov(A, K @ K.T * R)[1, 1])


@pytest.mark.parametrize("zeta1", [-40.0, 0.0, 40.0])
@pytest.mark.parametrize("zeta2", [-80.0, 0.0, 80.0])
def test_the_arm_holds_every_pose_without_a_limit_cycle(zeta1, zeta2):
    """Hover holding ζ_d on a grid over the joints' range, ζ = 0 included, with the default
    parameters. A limit cycle swings a joint at hundreds of °/s; without one the joints move
    less than the rate noise the arm filter passes from the encoders alone (≈ 16 °/s RMS):
    the loop does not turn that noise into motion."""
    zeta_d = np.deg2rad([zeta1, zeta2])
    flight = hover_flight(3.0, zeta_d=zeta_d)
    held = flight.t >= 1.0
    bound = _encoder_rate_noise(ArmConfig(), 0.002)
    rate_rms = np.sqrt(np.mean(flight.qd[held, 6:8] ** 2, axis=0))
    assert np.all(rate_rms < bound), (np.rad2deg(rate_rms), math.degrees(bound))
    error_rms = np.sqrt(np.mean((flight.q[held, 6:8] - zeta_d) ** 2, axis=0))
    assert np.rad2deg(error_rms).max() < FIRMWARE_FLOORS["zeta1"]


# --- 4. outcomes told as outcomes -------------------------------------------------------------
def _short_log(roll_rate: float = 0.0, pitch: float = 0.0) -> ErrorLog:
    """10 steps of 1 ms near (0, 0, 2) m at ``pitch`` (rad), rolling at ``roll_rate`` rad/s
    from level."""
    log = ErrorLog(VehicleParams())
    ref = Reference(np.array([0.0, 0.0, 2.0]), np.zeros(3), np.zeros(3), np.zeros(2),
                    np.zeros(2), np.zeros(2), 0.0)  # fmt: skip
    for k in range(10):
        q = np.array([0.001 * k, 0.0, 2.0, roll_rate * 0.001 * k, pitch, 0.0, 0.0, 0.0])
        log.add(0.001 * k, q, ref, np.zeros(3), True)
    return log


@pytest.mark.unit
@pytest.mark.parametrize(("roll_rate", "pitch", "lost_at"), [
    (300.0, 0.0, 0.006),  # φ passes 90° (π/2 at 5.24 ms) between the samples at 5 and 6 ms
    (0.0, 0.0, None),  # level: flown
    (0.0, 1.2, None),  # pitched 69°, upright: flown
])  # fmt: skip
def test_a_vehicle_that_turned_upside_down_was_lost_whatever_the_firmware_said(
    roll_rate: float, pitch: float, lost_at: float | None
) -> None:
    """The truth's tilt past 90° (cos φ cos θ < 0) is a lost vehicle even without a failsafe
    or a plant error (an estimate that diverged with the vehicle announces nothing): no
    cells, outcome ``lost`` at the first such sample."""
    scenario = load_scenario("II")
    config = plant_config(scenario, RunSpec("II", "firmware"))
    log = _short_log(roll_rate, pitch)
    m = run_metrics(RunSpec("II"), scenario, config, log, Outcome(), (0.01, 1.0), {})
    if lost_at is None:
        assert m["outcome"] == "flown" and m["lost"] is None
        return
    assert m["outcome"] == "lost" and m["lost_t_s"] == pytest.approx(lost_at)
    assert "upside down at t = 0.006 s" in m["lost"] and m["rms"]["X"] is None


@pytest.mark.unit
def test_a_lost_run_has_no_cells_and_says_how_it_ended():
    scenario = load_scenario("II")
    config = plant_config(scenario, RunSpec("II", "firmware"))
    outcome = Outcome(
        failsafe="Failsafe: control diverged: landing", failsafe_at_s=3.9,
        lost="vehicle lost at t = 4.200 s: the vehicle tumbled at t = 4.200 s",
    )  # fmt: skip
    m = run_metrics(RunSpec("II"), scenario, config, _short_log(), outcome, (4.2, 1.0), {})
    assert m["rms"] == dict.fromkeys(CELLS) and m["max"] == dict.fromkeys(CELLS)
    assert (m["outcome"], m["lost_t_s"], m["failsafe_t_s"]) == ("lost", 4.2, 3.9)
    assert m["as_flown"]["rms"]["X"] > 0.0  # kept for diagnosis, never in a table
    assert not any(m["meets_goal"]["rms"].values())
    json.loads(json.dumps(m))  # null, not NaN
    table = format_table("II", m)
    assert "LOST at t = 4.20 s" in table and "(failsafe: Failsafe: control diverged" in table
    rows = [line for line in table.splitlines() if line.startswith(("X ", "phi "))]
    assert rows and all("—" in row and "✓" not in row for row in rows)

    flown = run_metrics(RunSpec("II"), scenario, config, _short_log(), Outcome(), (4.2, 1.0), {})
    failsafe = run_metrics(RunSpec("II", mass_error=0.2), scenario, config, _short_log(),
                           Outcome(failsafe="Failsafe: geofence", failsafe_at_s=2.0),
                           (4.2, 1.0), {})  # fmt: skip
    assert failsafe["outcome"] == "failsafe" and failsafe["rms"]["X"] is None
    summary = summary_table([flown, failsafe, m])
    assert "3 runs: 1 flown to the end, 1 ended in a failsafe, 1 lost the vehicle" in summary
    assert "FAILSAFE at t = 2.00 s: Failsafe: geofence" in summary


@pytest.mark.unit
def test_goals_are_the_paper_cells_or_the_floors_at_firmware_fidelity():
    paper = load_scenario("I").paper
    firmware = goals(paper, "firmware")["rms"]
    assert firmware["X"] == max(paper.rms["X"], FIRMWARE_FLOORS["X"])
    assert firmware["Z"] == paper.rms["Z"]  # the paper's 24 mm is above the 4 mm floor
    assert goals(paper, "paper")["rms"] == paper.rms
    # a scenario the paper did not fly is held to the floors
    assert goals(load_scenario("pickup").paper, "firmware")["rms"] == FIRMWARE_FLOORS
    assert PlantConfig().vehicle == VehicleParams()  # the ranges come from the default vehicle


@pytest.mark.unit
def test_a_missed_end_effector_cell_is_printed_with_its_tilt_floor():
    """`ams-sitl` adds the run's tilt floor (tools/tilt_floor.py) to an end-effector cell that
    misses: the cell stays ✗, and the reader sees what physics leaves of it."""
    scenario = load_scenario("II")
    config = plant_config(scenario, RunSpec("II", "firmware"))
    m = run_metrics(RunSpec("II"), scenario, config, _short_log(), Outcome(), (4.2, 1.0), {})
    m["rms"]["Ye"], m["meets_goal"]["rms"]["Ye"] = 0.0091, False
    m["tilt_floor"] = {"Xe": 0.0063, "Ye": 0.0086, "Ze": 0.0035}
    rows = {line.split()[0]: line for line in format_table("II", m).splitlines()[2:]}
    assert "✗" in rows["Ye"] and "tilt floor 0.0086" in rows["Ye"]
    assert "tilt floor" not in rows["Xe"]  # met: nothing to explain


# --- 5. the flights -----------------------------------------------------------------------------
@pytest.mark.parametrize(("scenario", "duration"), [("I", 15.0), ("II", 13.0), ("pickup", 15.0)])
def test_a_short_firmware_flight_flies_and_meets_its_goals(scenario, duration):
    """10 s of each scenario's scored window at `firmware` fidelity (the full seed sweep is
    `ams-campaign`'s, docs/results.md): it flies to the end and every RMS cell meets
    max(paper, floor) — except an end-effector cell that physics sets (issue's rule: a floor
    is accepted only with the evidence, tools/cell_limits.py): the same run with the true
    state, the exact mass and no motor lag misses it too, and the tilt this run's
    disturbance force requires costs at least 90 % of the goal by itself."""
    spec = RunSpec(scenario, "firmware", -0.2, duration=duration)
    m, _ = run_inproc(spec)
    assert m["outcome"] == "flown", m["failsafe"] or m["lost"]
    missed = [c for c, ok in m["meets_goal"]["rms"].items() if not ok]
    if missed:
        ideal, _ = run_inproc(
            dataclasses.replace(spec, state="truth", mass_error=0.0, motor_lag=False)
        )
        floor = tilt_floor(spec)
        for c in missed:
            goal = m["goal"]["rms"][c]
            assert c in floor, (c, m["rms"][c], goal)
            assert ideal["rms"][c] > goal, (c, m["rms"][c], ideal["rms"][c], goal)
            assert floor[c] > 0.9 * goal, (c, m["rms"][c], floor[c], goal)


# --- 6. the margin rule behind the inner loop's gains ---------------------------------------
@pytest.mark.unit
def test_the_default_inner_gains_meet_the_margin_rule_only_with_the_lag_compensated():
    """Phase margin ≥ 30° and gain margin ≥ 8 dB with 3 ms of loop delay on every body axis
    (tools/loop_margins.py); on the bare 20 ms motor the same gains would not be stable
    enough (roll: about 17° of phase margin), which is what the lead is for."""
    from ams_fc.firmware import FirmwareConfig
    from tools.loop_margins import RULE_DELAY_S, default_margins

    compensated = default_margins(VehicleParams(), FirmwareConfig(), RULE_DELAY_S)
    assert all(m.meets_rule() for m in compensated.values()), compensated
    bare = default_margins(VehicleParams(), FirmwareConfig(), RULE_DELAY_S, compensated=False)
    assert bare["roll"].phase_deg < 20.0 and not bare["roll"].meets_rule()


@pytest.mark.unit
def test_the_comparison_table_marks_the_cells_the_adaptive_stack_wins():
    from tools.sitl import comparison_table

    scenario = load_scenario("II")
    config = plant_config(scenario, RunSpec("II", "firmware"))
    a = run_metrics(RunSpec("II"), scenario, config, _short_log(), Outcome(), (1.0, 1.0), {})
    a["rms"] = dict.fromkeys(CELLS, 1.0)
    b = json.loads(json.dumps(a))
    b["rms"] = dict.fromkeys(CELLS, 2.0)
    b["rms"]["psi"] = 0.5  # the baseline wins one cell
    table = comparison_table([(a, b)])
    assert "II δ-0.2: 10/11" in table
    psi = next(line for line in table.splitlines() if line.startswith("psi"))
    assert psi.rstrip().endswith("✗")
