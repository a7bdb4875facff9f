"""Record seeded sensor logs of a gently moving vehicle for the estimator tests (tests/data).

    python -m tools.record_sensor_log [--seeds 0-19] [--duration 6] [--out tests/data]

The plant starts in hover at (0, 0, 2) m and flies under a simple PD controller that reads
the TRUE state (this script only — the firmware never sees the truth): attitude setpoints
rock the vehicle by a few degrees on sinusoids, a weak position loop keeps it near home,
and PD joint torques swing the arm along sinusoids. One :class:`SensorSuite` with every
sensor of both profiles samples the truth: a sensor's random stream does not depend on the
other sensors of its profile (docs/sensors.md), so the log holds exactly the `lab` samples
(IMU, mocap, encoders) and the `outdoor` samples (IMU, GPS, baro, magnetometer, encoders)
of the same flight. The truth is stored at every IMU sample time, which includes every other
sample time. Format: docs/estimator.md, "Recorded logs".
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ams_common.cli import CliParser
from ams_common.typed_config import to_mapping
from ams_common.vehicle import allocation_matrix
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.plant import Plant, PlantState
from sim_plant.sensors import (
    PROFILES,
    BaroSample,
    EncoderSample,
    GpsSample,
    ImuSample,
    MagSample,
    MocapSample,
    SensorProfile,
    SensorSuite,
)

#: Per sample type: the sensor's name in the log and the fields stored (``<name>_<field>``).
_SAMPLES = {
    ImuSample: ("imu", ("gyro", "accel")),
    MocapSample: ("mocap", ("position", "quaternion")),
    GpsSample: ("gps", ("lat_deg", "lon_deg", "alt_m", "velocity", "position_local")),
    BaroSample: ("baro", ("pressure_pa", "temperature_c", "altitude_m")),
    MagSample: ("mag", ("field_body",)),
    EncoderSample: ("encoders", ("angles",)),
}
_TRUTH_KEYS = ("truth_t_us", "truth_q", "truth_qd", "truth_gyro_bias", "truth_accel_bias")


def _both_profiles() -> SensorProfile:
    lab, outdoor = PROFILES["lab"], PROFILES["outdoor"]
    return replace(outdoor, mocap=lab.mocap)


class _TruthController:
    """PD flight on the true state: rocking attitude setpoints, weak position hold, arm swing.

    Gains: attitude ω_n ≈ 6 rad/s, ζ ≈ 0.7 (well inside the 50 rad/s motor lag); position
    ω_n ≈ 1 rad/s; joints ω_n ≈ 12 rad/s. The phases are drawn from the seed so that the
    runs differ in their motion as well as in their noise.
    """

    RAMP_S = 1.0  # s over which the sinusoids' amplitudes grow from zero

    def __init__(self, config: PlantConfig, rng: np.random.Generator) -> None:
        v = config.vehicle
        self.mass, self.g, self.inertia = v.total_mass, v.g, np.array(v.I_b)
        self.k_f, self.omega_max = v.rotors.k_f, v.rotors.omega_max
        self.allocation_inv = np.linalg.inv(allocation_matrix(v.rotors))
        self.phase = rng.uniform(0.0, 2.0 * math.pi, 6)
        self.home = np.array([0.0, 0.0, 2.0])

    def __call__(self, t: float, x: np.ndarray) -> RotorCommand:
        q, qd = x[0:8], x[8:16]
        ph = self.phase
        ramp = min(1.0, t / self.RAMP_S)  # the sinusoids fade in: no step at t = 0
        # Rocking: ±4° roll at 0.5 Hz, ±3° pitch at 0.35 Hz, ±15° yaw at 0.1 Hz.
        rock = ramp * np.radians(
            [
                4.0 * math.sin(math.pi * t + ph[0]),
                3.0 * math.sin(0.7 * math.pi * t + ph[1]),
                15.0 * math.sin(0.2 * math.pi * t + ph[2]),
            ]
        )
        acc = 1.0 * (self.home - q[0:3]) - 1.4 * qd[0:3]  # desired acceleration, W
        psi = q[5]
        c, s = math.cos(psi), math.sin(psi)
        # Thrust direction R e₃ ≈ (θ cψ + φ sψ, θ sψ − φ cψ, 1) for small tilt.
        theta_d = (c * acc[0] + s * acc[1]) / self.g + rock[1]
        phi_d = (s * acc[0] - c * acc[1]) / self.g + rock[0]
        euler_d = np.array([phi_d, theta_d, rock[2]])
        err = euler_d - q[3:6]
        err[2] = math.remainder(err[2], 2.0 * math.pi)
        moments = self.inertia * (144.0 * err - 19.2 * qd[3:6])
        thrust = self.mass * (self.g + acc[2]) / (math.cos(q[3]) * math.cos(q[4]))
        rotor_thrusts = np.clip(self.allocation_inv @ np.array([thrust, *moments]), 0.0, None)
        speeds = np.minimum(np.sqrt(rotor_thrusts / self.k_f), self.omega_max)
        zeta_d = ramp * np.array(
            [
                0.4 * math.sin(0.8 * math.pi * t + ph[3]),
                0.3 * math.sin(1.2 * math.pi * t + ph[4]),
            ]
        )
        torques = 0.3 * (zeta_d - q[6:8]) - 0.04 * qd[6:8]
        return RotorCommand(speeds, torques)


def _dtype(key: str) -> type:
    """Times are integer µs; samples float64 (bit-exact replay); the truth float32, whose
    rounding (≤ 6e-8 relative: 0.1 µm at 2 m) is far below any estimation error and halves
    the size of the log."""
    if key.endswith("_t_us"):
        return np.int64
    return np.float32 if key.startswith("truth_") else np.float64


def record(seed: int, duration_s: float) -> dict[str, np.ndarray]:
    """Fly one seeded run and return the log's arrays (keys as in docs/estimator.md)."""
    base = PlantConfig()
    config = replace(
        base,
        sim=replace(base.sim, seed=seed),
        disturbance=replace(base.disturbance, enabled=False),
    )
    plant = Plant(config)
    plant.reset(PlantState.hover(config.vehicle, position=(0.0, 0.0, 2.0)), seed=seed)
    profile = _both_profiles()
    suite = SensorSuite(profile, seed=seed, physics_dt_us=config.sim.dt_us)
    controller = _TruthController(config, np.random.default_rng(seed))

    columns: dict[str, list] = {k: [] for k in _TRUTH_KEYS}
    for name, fields in _SAMPLES.values():
        columns.update({f"{name}_{f}": [] for f in ("t_us", *fields)})
    steps = round(duration_s / config.sim.dt)
    for k in range(steps + 1):
        if k:
            plant.step(controller(plant.t_us * 1e-6, plant.state))
        if not suite.any_due(plant.t_us):
            continue
        truth = plant.truth()
        for sample in suite.sample(truth):
            name, fields = _SAMPLES[type(sample)]
            for f in ("t_us", *fields):
                columns[f"{name}_{f}"].append(getattr(sample, f))
            if name == "imu":  # every other sample time is an IMU time
                for key, value in zip(
                    _TRUTH_KEYS, (truth.t_us, truth.q, truth.qd, *suite.imu_bias), strict=True
                ):
                    columns[key].append(value)

    log = {k: np.asarray(v, dtype=_dtype(k)) for k, v in columns.items()}
    log["baro_home_alt_m"] = np.asarray(profile.baro.home_alt_m)
    log["seed"] = np.asarray(seed)
    log["profile_json"] = np.asarray(json.dumps(to_mapping(profile)))
    return log


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    p = CliParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-19", help="seeds, e.g. 0-19 or 0,3,5 (default 0-19)")
    p.add_argument("--duration", type=float, default=6.0, help="simulated seconds (default 6)")
    p.add_argument("--out", default="tests/data", help="output directory (default tests/data)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for seed in _seeds(args.seeds):
        path = out / f"sensor_log_seed{seed:02d}.npz"
        np.savez_compressed(path, **record(seed, args.duration))
        print(f"{path}: {path.stat().st_size / 1e6:.2f} MB", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
