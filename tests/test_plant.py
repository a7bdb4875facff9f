"""The Plant object: reset, step, sensors, truth, determinism, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ams_common.typed_config import with_overrides
from sim_plant.commands import RotorCommand, WrenchCommand
from sim_plant.config import PlantConfig
from sim_plant.plant import Plant, PlantState
from sim_plant.sensors import EncoderSample, ImuSample, MocapSample


def _fly(seed: int, steps: int = 1500) -> tuple[np.ndarray, list]:
    plant = Plant(with_overrides(PlantConfig(), {"sim.seed": seed}))
    vehicle = plant.config.vehicle
    plant.reset(PlantState.hover(vehicle, position=(0, 0, 2.0), zeta=(0.3, 0.5)))
    hover = vehicle.hover_rotor_speed()
    samples = []
    states = []
    for k in range(steps):
        wobble = 5.0 * np.sin(2 * np.pi * k / 400)
        cmd = RotorCommand(hover + np.array([wobble, wobble, -wobble, -wobble]), [0.05, -0.02])
        samples.extend(plant.step(cmd))
        states.append(plant.state)
    return np.array(states), samples


def test_same_seed_gives_a_bit_identical_run_and_other_seeds_differ():
    states_a, samples_a = _fly(seed=3)
    states_b, samples_b = _fly(seed=3)
    states_c, _ = _fly(seed=4)
    assert np.array_equal(states_a, states_b)
    assert len(samples_a) == len(samples_b)
    for a, b in zip(samples_a, samples_b, strict=True):
        assert type(a) is type(b) and a.t_us == b.t_us
        for name in a.__slots__:
            assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(states_a, states_c)  # the disturbance is seeded too


def test_samples_fall_due_at_their_rates():
    _, samples = _fly(seed=0, steps=1000)
    counts = {
        t: sum(isinstance(s, t) for s in samples) for t in (ImuSample, MocapSample, EncoderSample)
    }
    assert counts == {ImuSample: 500, MocapSample: 100, EncoderSample: 500}


def test_accelerometer_reads_plus_g_up_at_rest_on_the_ground():
    plant = Plant(with_overrides(PlantConfig(), {"disturbance.enabled": False}))
    plant.reset()
    command = RotorCommand(np.zeros(4), np.zeros(2))
    accel = [s.accel for _ in range(2000) for s in plant.step(command) if isinstance(s, ImuSample)]
    np.testing.assert_allclose(np.mean(accel, axis=0), [0, 0, 9.81], atol=0.02)
    np.testing.assert_allclose(plant.truth().specific_force_body, [0, 0, 9.81], atol=1e-9)


def test_accelerometer_reads_zero_in_free_fall():
    config = with_overrides(PlantConfig(), {"disturbance.enabled": False})
    plant = Plant(config)
    plant.reset(PlantState(q=np.array([0, 0, 100.0, 0.2, 0.1, 0.3, 0, 0])))
    plant.step(RotorCommand(np.zeros(4), np.zeros(2)))
    np.testing.assert_allclose(plant.truth().specific_force_body, 0.0, atol=1e-9)


def test_paper_fidelity_wrench_path_holds_hover_exactly():
    config = with_overrides(PlantConfig(), {"disturbance.enabled": False})
    plant = Plant(config)
    v = config.vehicle
    plant.reset(PlantState(q=np.array([0, 0, 2.0, 0, 0, 0, 0, 0])))
    for _ in range(1000):
        plant.step(WrenchCommand(v.total_mass * v.g, np.zeros(3), np.zeros(2)))
    np.testing.assert_allclose(plant.state[0:16], [0, 0, 2.0] + [0] * 13, atol=1e-12)


def test_clock_is_integer_microseconds():
    plant = Plant(PlantConfig())
    plant.reset()
    for _ in range(1234):
        plant.step(RotorCommand(np.zeros(4), np.zeros(2)))
    assert plant.t_us == 1_234_000


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: RotorCommand(np.zeros(3), np.zeros(2)), "rotor_speeds"),
        (lambda: RotorCommand([0, 0, np.nan, 0], np.zeros(2)), "rotor_speeds"),
        (lambda: RotorCommand(np.zeros(4), [np.inf, 0]), "joint_torques"),
        (lambda: WrenchCommand(np.nan, np.zeros(3), np.zeros(2)), "thrust"),
        (lambda: WrenchCommand(1.0, np.zeros(4), np.zeros(2)), "moments"),
        (lambda: PlantState(q=np.zeros(7)), "q"),
        (lambda: PlantState(q=[0, 0, 0, 0, np.pi / 2, 0, 0, 0]), r"q\[4\] \(theta\)"),
    ],
)
def test_bad_commands_and_states_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=rf"^{field}"):
        make()


def test_wrong_command_type_is_refused_and_counted():
    plant = Plant(PlantConfig())
    plant.reset()
    with pytest.raises(ValueError, match=r"^command"):
        plant.step(np.zeros(4))
    assert plant.stats.rejected_commands == 1
    assert plant.t_us == 0  # nothing happened


def test_physical_wind_pushes_through_drag():
    """With drag on, the Dryden wind field (mean + gusts) blows a free vehicle downwind."""
    config = with_overrides(
        PlantConfig(),
        {"disturbance.enabled": False, "aero.quadratic": 0.05, "wind.w20_mps": 8.0},
    )
    plant = Plant(config)
    v = config.vehicle
    plant.reset(PlantState.hover(v, position=(0, 0, 10.0)))
    command = RotorCommand(np.full(4, v.hover_rotor_speed()), np.zeros(2))
    for _ in range(2000):
        plant.step(command)
    assert plant.state[8] > 0.1  # the mean wind is along +x (north)
    calm = Plant(with_overrides(config, {"aero.quadratic": 0.0}))
    calm.reset(PlantState.hover(v, position=(0, 0, 10.0)))
    for _ in range(2000):
        calm.step(command)
    assert abs(calm.state[8]) < 1e-9


def test_a_tumble_past_the_euler_singularity_is_a_clear_error():
    """Z-Y-X Euler angles end at θ = ±90° (docs/conventions.md): a vehicle pitching through it
    is lost — a FloatingPointError saying so, not a state of garbage."""
    config = with_overrides(PlantConfig(), {"disturbance.enabled": False})
    plant = Plant(config)
    q = np.zeros(8)
    q[2], q[4] = 2.0, np.radians(89.0)
    qd = np.zeros(8)
    qd[4] = 20.0  # rad/s of pitch rate: past 89.5° within a step
    plant.reset(PlantState(q, qd))
    with pytest.raises(FloatingPointError, match=r"tumbled .* pitch went past ±89.5° from 89.0°"):
        for _ in range(10):
            plant.step(RotorCommand(np.zeros(4), np.zeros(2)))
