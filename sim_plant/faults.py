"""Sensor failures injected by the plant (PX4's ``failure <sensor> off`` of its simulators).

``ams-plant --sensor-fault NAME@START[+DURATION]`` (seconds of simulated time, repeatable)
stops one sensor's output for a window — forever without a duration: its samples are not
sent. For the IMU, the HIL_SENSOR still goes out (it is the lockstep clock) without its
accelerometer and gyro groups, as a simulator whose IMU died still sends time. The physics
and the other sensors are untouched, so what the flight controller sees is exactly a
sensor that stopped.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass

from sim_plant.sensors import (
    BaroSample,
    EncoderSample,
    GpsSample,
    ImuSample,
    MagSample,
    MocapSample,
    Sample,
)

__all__ = ["SENSOR_KINDS", "SensorFault", "without_faulty"]

SENSOR_KINDS: dict[str, type] = {
    "imu": ImuSample,
    "mocap": MocapSample,
    "gps": GpsSample,
    "baro": BaroSample,
    "mag": MagSample,
    "encoders": EncoderSample,
}
_SYNTAX = re.compile(r"^(?P<name>[a-z]+)@(?P<start>[^+]+)(?:\+(?P<duration>.+))?$")


@dataclass(frozen=True)
class SensorFault:
    sensor: str  # a key of SENSOR_KINDS
    start_us: int
    duration_us: int | None = None  # None: for ever

    def __post_init__(self) -> None:
        if self.sensor not in SENSOR_KINDS:
            raise ValueError(
                f"sensor_fault.sensor: one of {', '.join(SENSOR_KINDS)}, got {self.sensor!r}"
            )
        if self.start_us < 0 or (self.duration_us is not None and self.duration_us <= 0):
            raise ValueError("sensor_fault: start ≥ 0 and duration > 0 required")

    @classmethod
    def parse(cls, text: str) -> SensorFault:
        """``NAME@START[+DURATION]``, seconds: ``mocap@12``, ``imu@5+0.5``."""
        m = _SYNTAX.match(text.strip())
        if m is None:
            raise ValueError(f"--sensor-fault: NAME@START[+DURATION] (s), got {text!r}")
        try:
            start = float(m["start"])
            duration = None if m["duration"] is None else float(m["duration"])
        except ValueError:
            raise ValueError(f"--sensor-fault: numbers of seconds, got {text!r}") from None
        if not math.isfinite(start) or (duration is not None and not math.isfinite(duration)):
            raise ValueError(f"--sensor-fault: finite seconds, got {text!r}")
        return cls(
            m["name"], round(start * 1e6), None if duration is None else round(duration * 1e6)
        )

    def active(self, t_us: int) -> bool:
        if t_us < self.start_us:
            return False
        return self.duration_us is None or t_us < self.start_us + self.duration_us


def without_faulty(
    samples: Iterable[Sample], faults: Iterable[SensorFault], t_us: int
) -> list[Sample]:
    """The samples of the sensors that are working at ``t_us``."""
    dead = tuple(SENSOR_KINDS[f.sensor] for f in faults if f.active(t_us))
    return [s for s in samples if not isinstance(s, dead)] if dead else list(samples)
