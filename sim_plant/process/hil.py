"""The plant's wire: what one lockstep exchange sends and how the FC's answer is read, in
the MAVLink messages PX4's simulators use (docs/plant_process.md, docs/mavlink.md).

At simulated time t the plant sends, each stamped t: ATT_POS_MOCAP (with the motion-capture
noise as its covariance), HIL_GPS (with its noise as eph/epv), the joint encoders
(``ARM_ENC`` DEBUG_FLOAT_ARRAY), the ground truth HIL_STATE_QUATERNION when it is due, and
*always* a HIL_SENSOR last — the IMU, magnetometer and barometer groups that are due, maybe
none: it is the time beacon the FC advances its clock to. The FC answers with
HIL_ACTUATOR_CONTROLS: the rotor speeds and joint torques, normalised.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from ams_common.geodesy import local_to_geodetic
from ams_common.rotations import quaternion_from_rotation
from mavlink_bridge import messages as mm
from mavlink_bridge.errors import FieldError
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.sensors import (
    BaroSample,
    EncoderSample,
    GpsConfig,
    GpsSample,
    ImuSample,
    MagSample,
    MocapSample,
    Sample,
)
from sim_plant.state import TruthSample

__all__ = ["HilEncoder", "decode_answer"]


class HilEncoder:
    """A plant configuration's samples → the messages of one exchange (module docstring)."""

    def __init__(self, config: PlantConfig) -> None:
        gps = config.sensors.gps or GpsConfig()  # the truth's lat/lon use the GPS's home
        self._home = (gps.home_lat_deg, gps.home_lon_deg, gps.home_alt_m)
        self._mocap = config.sensors.mocap
        self._gps = config.sensors.gps
        self._g = config.vehicle.g

    def exchange(
        self,
        t_us: int,
        samples: list[Sample],
        truth: TruthSample | None,
        refused: Callable[[FieldError], None],
    ) -> list[Any]:
        """The messages for ``t_us``, HIL_SENSOR last; ``truth`` when its message is due.
        A message whose value a codec refuses is left out and ``refused(err)`` told; the
        HIL_SENSOR goes out regardless (the time beacon), empty if need be."""

        def encode(encoder: Callable[..., Any], *args: Any) -> Any:
            try:
                return encoder(*args)
            except FieldError as err:
                refused(err)
                return None

        hil: dict[str, Any] = {}
        sent: list[Any] = []
        for s in samples:
            if isinstance(s, ImuSample):
                hil["accel"], hil["gyro"] = s.accel, s.gyro
            elif isinstance(s, MagSample):
                hil["mag"] = s.field_body
            elif isinstance(s, BaroSample):
                hil["pressure_pa"] = s.pressure_pa
                hil["pressure_alt_m"] = s.altitude_m
                hil["temperature_c"] = s.temperature_c
            elif isinstance(s, MocapSample):
                sent.append(encode(self._mocap_message, s))
            elif isinstance(s, GpsSample):
                sent.append(encode(self._gps_message, s))
            elif isinstance(s, EncoderSample):
                sent.append(encode(mm.encode_arm_encoders, s.t_us, s.angles))
        if truth is not None:
            sent.append(encode(self._truth_message, t_us, truth))
        sensor = encode(partial(mm.encode_hil_sensor, t_us, **hil))
        if sensor is None:
            sensor = mm.encode_hil_sensor(t_us)
        return [*(m for m in sent if m is not None), sensor]

    def _mocap_message(self, s: MocapSample) -> Any:
        c = self._mocap  # present whenever mocap samples are
        pos_var = (c.position_noise**2,) * 3
        att_var = (math.radians(c.attitude_noise_deg) ** 2,) * 3
        return mm.encode_att_pos_mocap(
            s.t_us, s.position, s.quaternion, position_variance=pos_var, attitude_variance=att_var
        )

    def _gps_message(self, s: GpsSample) -> Any:
        c = self._gps  # present whenever GPS samples are
        return mm.encode_hil_gps(
            s.t_us, s.lat_deg, s.lon_deg, s.alt_m, s.velocity,
            eph_m=c.horizontal_noise, epv_m=c.vertical_noise,
        )  # fmt: skip

    def _truth_message(self, t_us: int, truth: TruthSample) -> Any:
        R = truth.R
        lat, lon, alt = local_to_geodetic(truth.position, *self._home)
        # p̈ = R f_b − g e₃: the kinematic acceleration HIL_STATE_QUATERNION carries.
        accel = R @ truth.specific_force_body - np.array([0.0, 0.0, self._g])
        return mm.encode_hil_state_quaternion(
            t_us, quaternion_from_rotation(R), truth.omega_body, lat, lon, alt,
            truth.velocity, accel,
        )  # fmt: skip


def decode_answer(msg: Any, omega_max: float, joint_torque_limit: float) -> RotorCommand:
    """The FC's HIL_ACTUATOR_CONTROLS as a command (rad/s, N m); FieldError if malformed."""
    c = mm.decode_hil_actuator_controls(
        msg, omega_max=omega_max, joint_torque_limit=joint_torque_limit
    )
    return RotorCommand(c.rotor_speeds, c.joint_torques)
