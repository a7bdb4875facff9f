"""The plant link's messages → the firmware's measurements (PX4's ``simulator_mavlink``)."""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from ams_common import geodesy
from ams_fc.gcs import (
    Home,
    Rejections,
)
from ams_fc.topics import (
    BaroMeasurement,
    EncoderMeasurement,
    GpsMeasurement,
    ImuMeasurement,
    MagMeasurement,
    Measurement,
    PoseMeasurement,
)
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError

__all__ = ["PlantInput", "is_time_beacon"]

_MAX_PENDING = 1000  # aiding measurements waiting for a HIL_SENSOR (≈ 1 s of a busy plant)


class PlantInput:
    """Turns plant messages into the firmware's measurement topics.

    Aiding messages (ATT_POS_MOCAP, HIL_GPS, ARM_ENC) are queued by :meth:`take` until the
    next HIL_SENSOR, whose measurements :meth:`sensor` returns; :meth:`drain` then hands the
    queue over *restamped* with that HIL_SENSOR's time, as PX4 stamps simulator messages on
    its lockstep clock at receipt (the estimator fuses aiding data at the latest IMU time
    anyway). Decode errors are counted in :attr:`rejections` by field and reason.

    ``home`` None means "the first fix": it is set by the first HIL_GPS, and the barometer's
    zero is its first reading; otherwise altitude = ``pressure_alt`` − ``home.alt_m``.
    """

    def __init__(self, home: Home | None) -> None:
        self.home = home
        self._baro_zero = home.alt_m if home is not None else None
        self.rejections = Rejections()
        self.ignored: Counter[str] = Counter()
        self.sensors_seen: set[str] = set()
        self.pending: list[Measurement] = []
        self.joint_angles: np.ndarray | None = None  # latest encoder reading (seeding)

    def take(self, msg: mavlink.MAVLink_message) -> None:
        """Queue the measurement of one aiding message (HIL_SENSOR goes to :meth:`sensor`)."""
        kind = msg.get_type()
        try:
            if kind == "ATT_POS_MOCAP":
                pose = mm.decode_att_pos_mocap(msg)
                self._queue("pose", PoseMeasurement(pose.t_us, pose.position, pose.quaternion))
            elif kind == "HIL_GPS":
                self._queue("gps", self._gps(mm.decode_hil_gps(msg)))
            elif kind == "DEBUG_FLOAT_ARRAY" and mm.arm_message_kind(msg) is mm.ARM_ENCODERS:
                enc = mm.decode_arm_encoders(msg)
                self.joint_angles = np.array(enc.angles)
                self._queue("encoders", EncoderMeasurement(enc.t_us, enc.angles))
            else:  # ground truth (HIL_STATE_QUATERNION), heartbeats, anything else
                self.ignored[kind] += 1
        except FieldError as err:
            self.rejections.add(err.field, err.reason)

    def _queue(self, sensor: str, m: Measurement) -> None:
        self.sensors_seen.add(sensor)
        if len(self.pending) >= _MAX_PENDING:  # a plant that sends no HIL_SENSOR: stay bounded
            self.pending.pop(0)
            self.ignored["queue_overflow"] += 1
        self.pending.append(m)

    def _gps(self, fix: mm.GpsFix) -> GpsMeasurement:
        if self.home is None:
            self.home = Home(fix.lat_deg, fix.lon_deg, fix.alt_m)
        h = self.home
        p = geodesy.geodetic_to_local(
            fix.lat_deg, fix.lon_deg, fix.alt_m, h.lat_deg, h.lon_deg, h.alt_m
        )
        return GpsMeasurement(fix.t_us, p, np.array(fix.velocity))

    def sensor(self, msg: mavlink.MAVLink_message) -> list[Measurement]:
        """IMU (first: the estimator predicts before it fuses), mag and baro of a HIL_SENSOR."""
        try:
            s = mm.decode_hil_sensor(msg)
        except FieldError as err:
            self.rejections.add(err.field, err.reason)
            return []
        out: list[Measurement] = []
        if s.accel is not None and s.gyro is not None:
            self.sensors_seen.add("imu")
            out.append(ImuMeasurement(s.t_us, s.gyro, s.accel))
        elif s.accel is not None or s.gyro is not None:  # the filter needs both together
            self.rejections.add("HIL_SENSOR.fields_updated", "inconsistent")
        if s.mag is not None:
            self.sensors_seen.add("mag")
            out.append(MagMeasurement(s.t_us, s.mag))
        if s.pressure_alt_m is not None:
            if self._baro_zero is None:
                self._baro_zero = s.pressure_alt_m
            self.sensors_seen.add("baro")
            out.append(BaroMeasurement(s.t_us, s.pressure_alt_m - self._baro_zero))
        return out

    def drain(self, t_us: int) -> list[Measurement]:
        queued, self.pending = self.pending, []
        return [dataclasses.replace(m, t_us=t_us) for m in queued]


def is_time_beacon(msg: mavlink.MAVLink_message) -> bool:
    """A HIL_SENSOR of IMU id 0: its ``time_usec`` drives the clock (PX4's rule)."""
    return msg.get_type() == "HIL_SENSOR" and int(msg.id) == 0
