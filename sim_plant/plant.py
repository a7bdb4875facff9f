"""The physical world as one object: configure, reset, step, read sensors, read truth.

    plant = Plant(PlantConfig())
    samples = plant.reset(state=PlantState.hover(plant.config.vehicle, z=2.0))
    samples = plant.step(RotorCommand(speeds, torques))   # one physics step (1 ms)
    plant.truth()                                          # for scoring only

Each step holds the command, the scored disturbance and the wind constant over the step
(zero-order hold), integrates the ODE of :mod:`sim_plant.integrator` by RK4, advances the
clock by exactly ``dt_us`` microseconds (integer time: no drift) and returns the sensor
samples that fell due at the new time. Every random source is seeded from
``config.sim.seed`` through one ``SeedSequence``, so a seed gives a bit-identical run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ams_common import rigid_body as rb
from ams_common.rotations import rotation
from ams_common.typed_config import all_finite
from ams_common.vehicle import VehicleParams
from sim_plant.commands import RotorCommand, WrenchCommand, as_vector
from sim_plant.config import PlantConfig
from sim_plant.contact import lowest_foot_height, new_anchors
from sim_plant.integrator import (
    INPUT_ROTORS,
    INPUT_WRENCH,
    N_INPUT,
    PlantConstants,
    derivative,
    rk4_step,
)
from sim_plant.sensors import SensorSuite
from sim_plant.state import TruthSample
from sim_plant.wind import DisturbanceGenerator, DrydenTurbulence

__all__ = ["Plant", "PlantState", "PlantStats", "disturbance_of"]


@dataclass(frozen=True)
class PlantState:
    """Initial conditions: q (8,), q̇ (8,), rotor speeds (4,) in SI units."""

    q: np.ndarray
    qd: np.ndarray = field(default_factory=lambda: np.zeros(8))
    rotor_speeds: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def __post_init__(self) -> None:
        object.__setattr__(self, "q", as_vector("q", self.q, 8))
        object.__setattr__(self, "qd", as_vector("qd", self.qd, 8))
        object.__setattr__(self, "rotor_speeds", as_vector("rotor_speeds", self.rotor_speeds, 4))
        rb.check_state(self.q, self.qd)

    @classmethod
    def hover(cls, vehicle: VehicleParams, position=(0.0, 0.0, 1.0), zeta=(0.0, 0.0)) -> PlantState:
        """At rest in the air, level, rotors spinning at the hover speed m g = 4 k_f ω²."""
        q = np.array([*position, 0.0, 0.0, 0.0, *zeta], dtype=float)
        return cls(q=q, rotor_speeds=np.full(4, vehicle.hover_rotor_speed()))

    @classmethod
    def landed(cls, config: PlantConfig, xy=(0.0, 0.0)) -> PlantState:
        """Standing on the ground plane, level, arm hanging, rotors stopped.

        The COM height includes the static deflection of the gear, so nothing moves at t=0.
        """
        c = config.contact
        feet = np.array(c.feet)
        weight_per_foot = config.vehicle.total_mass * config.vehicle.g / len(feet)
        z = c.ground_z - feet[:, 2].min() - weight_per_foot / c.stiffness
        return cls(q=np.array([xy[0], xy[1], z, 0.0, 0.0, 0.0, 0.0, 0.0]))


@dataclass
class PlantStats:
    steps: int = 0
    rejected_commands: int = 0  # malformed commands refused (ValueError raised to the caller)


#: Pitch beyond which the Euler-angle state is too near its singularity to integrate.
_PITCH_LIMIT = np.radians(89.5)


def _random_streams(seed: int) -> list[np.random.SeedSequence]:
    """The disturbance's, the wind's and the sensors' seeds: one SeedSequence spawned in a
    fixed order, so adding a source later never reshuffles the streams of the others."""
    return np.random.SeedSequence(seed).spawn(3)


def disturbance_of(config: PlantConfig, seed: int | None = None) -> DisturbanceGenerator:
    """The scored disturbance that ``Plant(config).reset(seed=seed)`` applies, step for
    step, without flying (for tools that study the disturbance itself)."""
    seed = config.sim.seed if seed is None else seed
    rng = np.random.default_rng(_random_streams(seed)[0])
    return DisturbanceGenerator(config.disturbance, config.sim.dt, rng)


class Plant:
    def __init__(self, config: PlantConfig | None = None) -> None:
        self.config = config or PlantConfig()
        c = self.config
        self._build_constants()
        self._dt = c.sim.dt
        self._dt_us = c.sim.dt_us
        self._drag_on = c.aero.linear > 0.0 or c.aero.quadratic > 0.0
        self.stats = PlantStats()
        self.reset()

    # -- lifecycle -------------------------------------------------------------------
    def reset(self, state: PlantState | None = None, seed: int | None = None) -> list:
        """Start over at t = 0 from ``state`` (default: landed). Returns the t = 0 samples."""
        state = state or PlantState.landed(self.config)
        seed = self.config.sim.seed if seed is None else seed
        dist_seq, wind_seq, sensor_seq = _random_streams(seed)
        self._disturbance = DisturbanceGenerator(
            self.config.disturbance, self._dt, np.random.default_rng(dist_seq)
        )
        self._turbulence = DrydenTurbulence(
            self.config.wind, self._dt, np.random.default_rng(wind_seq)
        )
        self._sensors = SensorSuite(
            self.config.sensors, int(sensor_seq.generate_state(1)[0]), physics_dt_us=self._dt_us
        )
        self.set_state(state)
        self._u = np.zeros(N_INPUT)
        self._mode = INPUT_ROTORS
        self._t_us = 0
        self.stats = PlantStats()
        self._last_disturbance = (np.zeros(3), np.zeros(3))
        self._external: tuple[np.ndarray, np.ndarray] | None = None
        return self._sensors.sample(self.truth())

    def set_external_wrench(self, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> None:
        """Apply a force on the COM (W, N) and a torque (B, N m) from the next step on, on
        top of the disturbance, until changed (a push, a tether, a test's torque pulse)."""
        f, m = np.array(force, dtype=float), np.array(torque, dtype=float)
        if f.shape != (3,) or m.shape != (3,) or not (all_finite(f) and all_finite(m)):
            raise ValueError(f"external wrench: expected two finite 3-vectors, got {f}, {m}")
        self._external = (f, m) if f.any() or m.any() else None

    def set_vehicle(self, vehicle: VehicleParams) -> None:
        """Change the physical vehicle from the next step on (e.g. a payload is gripped).

        State, clock and random streams carry on; only the constants change.
        """
        self.config = dataclasses.replace(self.config, vehicle=vehicle)
        self._build_constants()

    def _build_constants(self) -> None:
        c = self.config
        k = self._k = PlantConstants.build(c.vehicle, c.contact, c.aero)
        self._kargs = (k.body, k.allocation, k.actuators, k.feet, k.contact)

    def set_state(self, state: PlantState) -> None:
        """Put the vehicle in ``state`` without touching clock, seeds or sensors (a teleport)."""
        self._x = np.concatenate([state.q, state.qd, state.rotor_speeds])
        self._anchors = new_anchors(len(self._k.feet))

    # -- stepping --------------------------------------------------------------------
    def step(self, command: RotorCommand | WrenchCommand) -> list:
        """Advance one physics step under ``command``; return the samples due at the new time."""
        u = self._u
        if isinstance(command, RotorCommand):
            self._mode = INPUT_ROTORS
            u[0:4] = command.rotor_speeds
        elif isinstance(command, WrenchCommand):
            self._mode = INPUT_WRENCH
            u[0] = command.thrust
            u[1:4] = command.moments
        else:
            self.stats.rejected_commands += 1
            raise ValueError(
                f"command: expected RotorCommand or WrenchCommand, got {type(command).__name__}"
            )
        u[4:6] = command.joint_torques
        force, torque = self._disturbance.step()
        self._last_disturbance = (force, torque)
        u[6:9] = force
        u[9:12] = torque
        if self._external is not None:
            u[6:9] += self._external[0]
            u[9:12] += self._external[1]
        u[12:15] = self._turbulence.mean_wind + self._turbulence.step() if self._drag_on else 0.0

        x = self._x
        c = self.config.contact
        near = c.enabled and lowest_foot_height(x, self._k.feet) < c.ground_z + c.near_ground
        n = c.substeps if near else 1
        for _ in range(n):
            x = rk4_step(x, u, self._mode, self._dt / n, self._anchors, *self._kargs)
        if not all_finite(x):
            raise FloatingPointError(f"plant state diverged at t = {self._t_us} us")
        if abs(x[4]) > _PITCH_LIMIT:
            raise FloatingPointError(
                f"the vehicle tumbled at t = {self._t_us * 1e-6:.3f} s: pitch went past "
                f"±{np.degrees(_PITCH_LIMIT):.1f}° from {np.degrees(self._x[4]):.1f}° (the "
                f"Z-Y-X Euler model is singular at ±90°)"
            )
        self._x = x
        self._t_us += self._dt_us
        self.stats.steps += 1
        if not self._sensors.any_due(self._t_us):
            return []
        return self._sensors.sample(self.truth())

    # -- truth (scoring only) ----------------------------------------------------------
    @property
    def t_us(self) -> int:
        return self._t_us

    @property
    def state(self) -> np.ndarray:
        """Copy of the full state x (20,) = [q, q̇, ω_rotor]."""
        return self._x.copy()

    @property
    def disturbance(self) -> tuple[np.ndarray, np.ndarray]:
        """The scored disturbance applied over the last step: (force W (3,), moment B (3,))."""
        return self._last_disturbance

    def truth(self) -> TruthSample:
        b = _truth(self._x, self._u, self._mode, self._anchors, self.config.vehicle.g, *self._kargs)
        # Views of the kernel's one fresh buffer: one array crosses from numba, not six.
        return TruthSample(
            t_us=self._t_us,
            q=b[0:8],
            qd=b[8:16],
            R=b[16:25].reshape(3, 3),
            omega_body=b[25:28],
            specific_force_body=b[28:31],
            rotor_speeds=b[31:35],
        )


@njit(cache=True)
def _truth(x, u, mode, anchors, g, body, allocation, actuators, feet, contact):
    """[q (8), q̇ (8), R (9, row-major), ω_b (3), f_b (3), ω_rotor (4)] of state x under the
    held input, in one fresh (35,) array.

    Compiled because the sensors need it every IMU sample and it is a handful of small
    products; ``@`` is numpy's BLAS here too, so the values are the numpy ones.
    """
    out = np.empty(35)
    q, qd = x[0:8], x[8:16]
    out[0:16] = x[0:16]
    R = rotation(q[3], q[4], q[5])
    W = rb.body_rate_matrix(q[3], q[4])
    # p̈ at this instant under the held input: what the accelerometer feels.
    xdot = derivative(x, u, mode, anchors, body, allocation, actuators, feet, contact)
    out[16:25] = R.ravel()
    out[25:28] = W @ qd[3:6]
    out[28:31] = R.T @ (xdot[8:11] + np.array([0.0, 0.0, g]))
    out[31:35] = x[16:20]
    return out
