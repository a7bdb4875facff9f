"""Rotors, joint actuators and ground contact, through the plant's own ODE."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ams_common.typed_config import with_overrides
from ams_common.vehicle import RotorParams, VehicleParams, allocation_matrix, rotor_positions
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.contact import ContactConfig, new_anchors
from sim_plant.dynamics import mass_matrix
from sim_plant.integrator import (
    INPUT_ROTORS,
    INPUT_WRENCH,
    AeroConfig,
    PlantConstants,
    derivative,
    rk4_step,
)
from sim_plant.plant import Plant, PlantState
from sim_plant.wind import DISTURBANCE_SCENARIO_II

VEHICLE = VehicleParams()
K = PlantConstants.build(VEHICLE, ContactConfig(enabled=False), AeroConfig())
ARGS = (new_anchors(4), K.body, K.allocation, K.actuators, K.feet, K.contact)
DT = 1e-3


def hover_state(z: float = 10.0) -> np.ndarray:
    x = np.zeros(20)
    x[2] = z
    x[16:20] = VEHICLE.hover_rotor_speed()
    return x


def rotor_input(speeds, joint_torques=(0.0, 0.0)) -> np.ndarray:
    u = np.zeros(15)
    u[0:4] = speeds
    u[4:6] = joint_torques
    return u


def test_hover_speed_balances_weight():
    w = VEHICLE.hover_rotor_speed()
    assert VEHICLE.total_mass * VEHICLE.g == pytest.approx(4 * VEHICLE.rotors.k_f * w**2)
    assert w == pytest.approx(817.8, abs=0.1)  # docs/conventions.md: ≈ 817 rad/s at 3.0 kg
    x = hover_state()
    u = rotor_input(np.full(4, w))
    dx = derivative(x, u, INPUT_ROTORS, *ARGS)
    np.testing.assert_allclose(dx[8:16], 0.0, atol=1e-12)  # arm hanging: exact equilibrium
    for _ in range(2000):
        x = rk4_step(x, u, INPUT_ROTORS, DT, *ARGS)
    np.testing.assert_allclose(x[0:3], [0.0, 0.0, 10.0], atol=1e-9)


def test_motor_lag_is_first_order_with_the_configured_time_constant():
    x = hover_state()
    x[16:20] = 400.0
    u = rotor_input(np.full(4, 900.0))
    tau = VEHICLE.rotors.tau_motor
    n = round(tau / DT)
    for _ in range(n):
        x = rk4_step(x, u, INPUT_ROTORS, DT, *ARGS)
    # after one time constant: 1 − e⁻¹ of the step
    assert x[16] == pytest.approx(400.0 + 500.0 * (1 - np.exp(-1.0)), rel=1e-6)
    for _ in range(10 * n):
        x = rk4_step(x, u, INPUT_ROTORS, DT, *ARGS)
    np.testing.assert_allclose(x[16:20], 900.0, rtol=1e-4)


def test_speed_commands_are_clamped_to_limits():
    x = hover_state()
    r = VEHICLE.rotors
    dx = derivative(x, rotor_input([5000.0, -50.0, r.omega_max, 0.0]), INPUT_ROTORS, *ARGS)
    w = x[16]
    expected = np.array([r.omega_max - w, r.omega_min - w, r.omega_max - w, r.omega_min - w])
    np.testing.assert_allclose(dx[16:20], expected / r.tau_motor)


def test_joint_torques_are_clamped_in_firmware_but_not_in_paper_mode():
    x = hover_state()
    lim = VEHICLE.joint_torque_limit
    u = rotor_input(np.full(4, VEHICLE.hover_rotor_speed()), (10.0, -10.0))
    clamped = derivative(x, u, INPUT_ROTORS, *ARGS)
    at_limit = derivative(
        x, rotor_input(np.full(4, VEHICLE.hover_rotor_speed()), (lim, -lim)), INPUT_ROTORS, *ARGS
    )
    np.testing.assert_allclose(clamped, at_limit)
    w = np.zeros(15)
    w[0] = VEHICLE.total_mass * VEHICLE.g
    w[4:6] = (10.0, -10.0)
    paper = derivative(x, w, INPUT_WRENCH, *ARGS)
    assert abs(paper[14]) > abs(clamped[14])


def test_allocation_follows_px4_quad_x():
    r = rotor_positions(RotorParams())
    # 1 front-right, 2 rear-left, 3 front-left, 4 rear-right (FLU: right is −y)
    assert (r[0, 0] > 0 > r[0, 1]) and (r[1, 0] < 0 < r[1, 1])
    assert (r[2, 0] > 0 and r[2, 1] > 0) and (r[3, 0] < 0 and r[3, 1] < 0)
    A = allocation_matrix(RotorParams())
    # more thrust on the right motors (1, 4) rolls left (negative roll about +x_B)
    assert A[1, 0] < 0 and A[1, 3] < 0
    # more thrust on the front motors (1, 3) pitches nose up (negative about +y_B, left)
    assert A[2, 0] < 0 and A[2, 2] < 0
    # CCW motors (1, 2) yaw the body clockwise seen from above (negative about +z_B)
    assert A[3, 0] < 0 and A[3, 1] < 0 and A[3, 2] > 0 and A[3, 3] > 0
    assert abs(np.linalg.det(A)) > 0


def test_rotor_wrench_equals_paper_inputs():
    """The rotor path and the direct U path give the same accelerations for the same wrench."""
    speeds = np.array([800.0, 830.0, 790.0, 845.0])
    x = hover_state()
    x[16:20] = speeds
    x[3:6] = [0.1, -0.2, 0.3]
    U = K.allocation @ (VEHICLE.rotors.k_f * speeds**2)
    w = np.zeros(15)
    w[0:4] = U
    np.testing.assert_allclose(
        derivative(x, rotor_input(speeds), INPUT_ROTORS, *ARGS)[0:16],
        derivative(x, w, INPUT_WRENCH, *ARGS)[0:16],
        atol=1e-12,
    )


def test_external_force_and_wind_drag():
    x = hover_state()
    u = rotor_input(np.full(4, VEHICLE.hover_rotor_speed()))
    u[6:9] = [1.5, 0.0, 0.0]
    # At rest the translational rows of M q̈ are the rate of change of total momentum.
    M = mass_matrix(x[0:8])
    qdd = derivative(x, u, INPUT_ROTORS, *ARGS)[8:16]
    np.testing.assert_allclose((M @ qdd)[0:3], [1.5, 0.0, 0.0], atol=1e-9)
    drag = PlantConstants.build(VEHICLE, ContactConfig(enabled=False), AeroConfig(quadratic=0.1))
    u = rotor_input(np.full(4, VEHICLE.hover_rotor_speed()))
    u[12:15] = [2.0, 0.0, 0.0]  # 2 m/s wind from the south, vehicle at rest
    qdd = derivative(
        x,
        u,
        INPUT_ROTORS,
        new_anchors(4),
        drag.body,
        drag.allocation,
        drag.actuators,
        drag.feet,
        drag.contact,
    )[8:16]
    np.testing.assert_allclose((M @ qdd)[0:3], [0.1 * 2.0**2, 0.0, 0.0], atol=1e-9)


# -- ground contact (through the Plant: it sub-steps near the ground) ------------------
def _plant(disturbance: bool = False) -> Plant:
    return Plant(with_overrides(PlantConfig(), {"disturbance.enabled": disturbance}))


def _run(plant: Plant, seconds: float, speed: float = 0.0) -> np.ndarray:
    command = RotorCommand(np.full(4, speed), np.zeros(2))
    zs = []
    for _ in range(round(seconds / DT)):
        plant.step(command)
        zs.append(plant.state[2])
    return np.array(zs)


def test_sits_on_the_ground_without_sinking():
    plant = _plant()
    plant.reset()
    zs = _run(plant, 10.0)
    assert np.ptp(zs) < 1e-5  # no sinking, no creeping
    np.testing.assert_allclose(plant.state[8:16], 0.0, atol=1e-6)


@pytest.mark.parametrize("scenario", ["I", "II"])
def test_stays_put_on_the_ground_under_the_scored_disturbance(scenario):
    config = PlantConfig()
    if scenario == "II":
        config = dataclasses.replace(config, disturbance=DISTURBANCE_SCENARIO_II)
    plant = Plant(config)
    plant.reset()
    start = plant.state
    forces = []
    command = RotorCommand(np.zeros(4), np.zeros(2))
    for _ in range(5000):
        plant.step(command)
        forces.append(plant.truth().specific_force_body)
    forces = np.array(forces)
    moved = plant.state - start
    assert np.abs(moved[0:3]).max() < 2e-3  # held by static friction, not creeping
    assert np.abs(np.rad2deg(moved[3:6])).max() < 0.5
    # Quiet contact: no numerical ringing, the accelerometer reads g
    np.testing.assert_allclose(forces.mean(axis=0), [0, 0, VEHICLE.g], atol=0.02)
    assert forces.std(axis=0).max() < 0.2


def test_lands_without_bouncing():
    plant = _plant()
    q = np.zeros(8)
    q[2] = 0.45  # feet 5 cm above the ground
    qd = np.zeros(8)
    qd[2] = -1.0  # descending at 1 m/s
    plant.reset(PlantState(q=q, qd=qd))
    zs = _run(plant, 3.0)
    touchdown = np.argmax(zs < 0.40)  # the feet are 0.40 m below the COM
    after = zs[touchdown:]
    assert after.max() <= 0.40  # never airborne again: no bounce
    assert after[np.argmin(after) :].max() - zs[-1] < 1e-5  # no overshoot above rest either
    assert abs(plant.state[10]) < 1e-6 and 0.399 < zs[-1] < 0.40


def test_takes_off_with_enough_thrust():
    plant = _plant()
    plant.reset()
    z0 = plant.state[2]
    _run(plant, 2.0, speed=1.1 * VEHICLE.hover_rotor_speed())
    assert plant.state[2] > z0 + 0.5 and plant.state[10] > 0
