"""µs per ``SensorSuite.sample`` call in typical situations (docs/sensors.md, "Cost").

    python -m tools.bench_sensors

A measurement, not a behaviour: it lives with the other benchmarks, not in the sensor
models.
"""

from __future__ import annotations

import dataclasses
import timeit

import numpy as np

from sim_plant.sensors import PROFILES, EncoderConfig, SensorProfile, SensorSuite
from sim_plant.state import TruthSample

__all__ = ["benchmark", "main"]

_US_PER_S = 1_000_000


def benchmark(number: int = 20_000, repeat: int = 7) -> dict[str, float]:
    """µs per ``SensorSuite.sample`` call in typical situations (best of ``repeat``)."""
    arrays = {
        "q": np.array([1.0, 2.0, 1.0, 0.1, -0.05, 0.3, 0.35, 0.52]),
        "qd": np.array([0.5, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0]),
        "R": np.eye(3),
        "omega_body": np.array([0.01, -0.02, 0.03]),
        "specific_force_body": np.array([0.0, 0.0, 9.81]),
        "rotor_speeds": np.full(4, 800.0),
    }

    def cost(prof: SensorProfile, times: list[int]) -> float:
        """Mean µs per call over ``times`` (repeated 1 s apart so that the same are due)."""
        suite = SensorSuite(prof, seed=0, physics_dt_us=1_000)
        n = max(1, number // len(times))
        truths = [
            TruthSample(t_us=k * _US_PER_S + t, **arrays)  # shared arrays: cheap to hold many
            for k in range(n * repeat + 1)
            for t in times
        ]
        it = iter(truths)
        for _ in times:
            suite.sample(next(it))  # warm up

        def chunk() -> None:
            for _ in times:
                suite.sample(next(it))

        best = min(timeit.repeat(chunk, number=n, repeat=repeat))
        return 1e6 * best / (n * len(times))

    lab, outdoor = PROFILES["lab"], PROFILES["outdoor"]
    rare = EncoderConfig(rate_hz=1.0)  # due at whole seconds only: out of the way
    imu_only = SensorProfile(encoders=rare)
    out = {
        "nothing due (t = 1 ms)": cost(lab, [1_000]),
        "IMU only": cost(imu_only, [2_000]),
        "IMU + encoders (lab, 4 of 10 steps)": cost(lab, [2_000]),
        "IMU + encoders + mocap (lab, 1 of 10 steps)": cost(lab, [10_000]),
        "all five of outdoor (1 of 100 steps)": cost(outdoor, [100_000]),
    }
    for name in ("mocap", "gps", "baro", "mag"):
        cfg = getattr(outdoor, name) or getattr(lab, name)
        prof = SensorProfile(encoders=rare, **{name: dataclasses.replace(cfg, rate_hz=500.0)})
        out[f"IMU + {name}"] = cost(prof, [2_000])
    steps_1s = list(range(0, _US_PER_S, 1_000))
    out["lab, mean over the 1000 steps of 1 s"] = cost(lab, steps_1s)
    out["outdoor, mean over the 1000 steps of 1 s"] = cost(outdoor, steps_1s)
    return out


def main() -> None:
    for what, us in benchmark().items():
        print(f"{us:6.2f} µs  {what}")


if __name__ == "__main__":
    main()
