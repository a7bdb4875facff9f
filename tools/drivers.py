"""In-process drivers: the plant's sensor samples as the firmware's measurement topics, and
the `paper` fidelity's state source (truth plus the noise profile).

In the two-process stack the MAVLink bridge does this conversion on the wire; in process
it is this module — the only place that sees both `sim_plant` and `ams_fc` types.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ams_common import rigid_body as rb
from ams_fc import topics
from sim_plant import sensors
from sim_plant.sensors import SensorProfile, pressure_to_altitude
from sim_plant.state import TruthSample
from tools.linalg import solve

__all__ = ["PaperStateSource", "measurement"]


def measurement(sample: sensors.Sample, profile: SensorProfile) -> topics.Measurement:
    """The firmware's measurement message for one plant sample."""
    t = sample.t_us
    match sample:
        case sensors.ImuSample():
            return topics.ImuMeasurement(t, np.array(sample.gyro), np.array(sample.accel))
        case sensors.MocapSample():
            return topics.PoseMeasurement(t, np.array(sample.position), np.array(sample.quaternion))
        case sensors.GpsSample():
            return topics.GpsMeasurement(
                t, np.array(sample.position_local), np.array(sample.velocity)
            )
        case sensors.BaroSample():
            home = profile.baro.home_alt_m if profile.baro is not None else 0.0
            return topics.BaroMeasurement(t, pressure_to_altitude(sample.pressure_pa) - home)
        case sensors.MagSample():
            return topics.MagMeasurement(t, np.array(sample.field_body))
        case sensors.EncoderSample():
            return topics.EncoderMeasurement(t, np.array(sample.angles))
    raise TypeError(f"sample: not a sensor sample: {sample!r}")


@dataclass
class PaperStateSource:
    """`paper` fidelity: the controller is fed the true state plus the profile's noise.

    Each call draws fresh noise with the σ of the quantity that the profile *measures*:
    position (motion capture), attitude (motion capture), body rates (gyro), joint angles
    (encoder noise, then its quantization). Translational velocity and joint rates are not
    measured by the `lab` profile, so they are passed through as truth — a documented
    choice of this fidelity level; the `firmware` fidelity estimates them with the EKF.
    """

    profile: SensorProfile
    rng: np.random.Generator

    def state(self, truth: TruthSample) -> topics.VehicleState:
        p = self.profile
        rng = self.rng
        pos_sigma = p.mocap.position_noise if p.mocap is not None else 0.0
        att_sigma = np.deg2rad(p.mocap.attitude_noise_deg) if p.mocap is not None else 0.0
        q = truth.q
        # One draw of the eleven normals, in the order four draws took them (attitude, gyro,
        # encoders, position), each scaled as Generator.normal(0, σ) scales: 0 + σ z. The
        # same stream and the same values, for a quarter of the calls (this runs at 500 Hz).
        z = rng.standard_normal(11)
        euler = q[3:6] + (0.0 + att_sigma * z[0:3])
        omega = truth.omega_body + (0.0 + p.imu.gyro_noise * z[3:6])
        step = p.encoders.step_rad
        joints = q[6:8] + (0.0 + np.deg2rad(p.encoders.noise_deg) * z[6:8])
        joints = np.round(joints / step) * step
        W = rb.body_rate_matrix(euler[0], euler[1])
        return topics.VehicleState(
            t_us=truth.t_us,
            position=q[0:3] + (0.0 + pos_sigma * z[8:11]),
            velocity=truth.qd[0:3].copy(),
            euler=euler,
            euler_rates=solve(W, omega),
            omega_body=omega,
            joint_angles=joints,
            joint_rates=truth.qd[6:8].copy(),
        )
