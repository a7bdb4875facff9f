"""Cost of the estimator per call: ``python -m ams_fc.estimation.benchmark``.

A measurement tool, not part of the flight code (nothing imports it). It builds a synthetic
hover with every sensor at its simulator rate and the simulator's noise, replays it through
an :class:`~.estimator.Estimator` as the firmware task would, and times every call with
``timeit.default_timer``. The cost of a call does not depend on the motion, but it does
depend on the covariance being realistic (repeating one update on a shrinking P ends in
subnormal numbers, which are slow), hence a flight-like message stream rather than one call
in a loop. Reported per call type: the median over all calls of all rounds (robust to the
other processes of a shared machine) and the mean; and the cost of one simulated second of
each sensor profile.
"""

from __future__ import annotations

import math
import statistics
import timeit
from collections import defaultdict

import numpy as np

from ams_common.rotations import quat_exp
from ams_fc.estimation.config import InitialGuess
from ams_fc.estimation.estimator import Estimator, Measurement
from ams_fc.estimation.replay import ticks
from ams_fc.topics import (
    BaroMeasurement,
    EncoderMeasurement,
    GpsMeasurement,
    ImuMeasurement,
    MagMeasurement,
    PoseMeasurement,
)

_G = 9.81
_FIELD = np.array([0.21, 0.0, -0.42])
_PERIODS_US = {"imu": 2000, "pose": 10_000, "gps": 100_000, "baro": 20_000, "mag": 10_000,
               "encoders": 2000}  # fmt: skip
LAB = ("imu", "pose", "encoders")
OUTDOOR = ("imu", "gps", "baro", "mag", "encoders")


def hover_messages(sensors: tuple[str, ...], seconds: float, seed: int = 0) -> list[Measurement]:
    """Noisy messages of a vehicle hovering level at (0, 0, 2) m, in arrival order."""
    rng = np.random.default_rng(seed)
    out: list[Measurement] = []
    for t in range(0, round(seconds * 1e6) + 1, _PERIODS_US["imu"]):
        due = [s for s in sensors if t % _PERIODS_US[s] == 0]
        for s in due:
            n = rng.standard_normal(6)
            if s == "imu":
                out.append(ImuMeasurement(t, 0.005 * n[0:3], np.array([0, 0, _G]) + 0.05 * n[3:6]))
            elif s == "pose":
                q = np.array(quat_exp(*(math.radians(0.1) * n[3:6])))
                out.append(PoseMeasurement(t, np.array([0, 0, 2.0]) + 0.001 * n[0:3], q))
            elif s == "gps":
                p = np.array([0, 0, 2.0]) + n[0:3] * [0.3, 0.3, 0.5]
                out.append(GpsMeasurement(t, p, 0.1 * n[3:6]))
            elif s == "baro":
                out.append(BaroMeasurement(t, 2.0 + 0.1 * float(n[0])))
            elif s == "mag":
                out.append(MagMeasurement(t, _FIELD + 0.005 * n[0:3]))
            else:
                out.append(EncoderMeasurement(t, np.zeros(2) + 3.2e-4 * n[0:2]))
    return out


def run(rounds: int = 5, seconds: float = 4.0) -> dict[str, dict[str, float]]:
    """µs per call, per profile and call type: {"median": …, "mean": …}; and "per_second"."""
    timer = timeit.default_timer
    results: dict[str, dict[str, float]] = {}
    for profile, sensors in (("lab", LAB), ("outdoor", OUTDOOR)):
        messages = hover_messages(sensors, seconds)
        costs: dict[str, list[float]] = defaultdict(list)
        for _ in range(rounds):
            est = Estimator(initial=InitialGuess(position=(0.0, 0.0, 2.0)))
            for t_us, group in ticks(messages):
                for m in group:
                    start = timer()
                    est.update(m)
                    costs[type(m).__name__].append(timer() - start)
                start = timer()
                est.state(t_us)
                costs["state"].append(timer() - start)
        per_second = sum(sum(c) for c in costs.values()) / (rounds * seconds)
        for name, c in costs.items():
            results[f"{profile}: {name}"] = {
                "median": 1e6 * statistics.median(c),
                "mean": 1e6 * statistics.fmean(c),
            }
        results[f"{profile}: one simulated second"] = {"median": math.nan, "mean": 1e6 * per_second}
    return results


def main() -> None:  # pragma: no cover - a measurement, not a behaviour
    print(f"{'call':44s} {'median µs':>10s} {'mean µs':>10s}")
    for name, r in run().items():
        print(f"{name:44s} {r['median']:10.1f} {r['mean']:10.1f}")


if __name__ == "__main__":  # pragma: no cover
    main()
