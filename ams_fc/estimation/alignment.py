"""Where the estimator starts: aligned on the first aiding measurement, as PX4's EKF2.

Two situations, one rule each:

* **On the ground** (:func:`ground_alignment`): the vehicle is somewhere near the pose or
  fix it reports; the uncertainty is generous (10 cm, 3°) because nothing has been fused yet
  and a wrong tight prior would gate the first real measurements away.
* **In flight** (:func:`in_flight_alignment`): a run that starts in the air (a scenario's
  initial hover; a restarted controller) starts from the motion-capture pose with the σ of
  that pose — millimetres and tenths of a degree — and at rest, as the scenario states.
  The in-process runner and the ``ams-fc`` process both start this way, which is what
  makes their flights comparable.

A motion-capture pose gives position and attitude (a yaw far from the default 0 would
otherwise be gated away as an outlier); a GPS fix gives the position only.
"""

from __future__ import annotations

import numpy as np

from ams_common.rotations import euler_from_rotation, quat_to_rotation
from ams_fc.estimation.config import InitialGuess
from ams_fc.topics import GpsMeasurement, PoseMeasurement

__all__ = ["ground_alignment", "in_flight_alignment"]

# In flight the prior is the pose's own noise, with a margin: 1 cm, 0.3°, 1 cm/s.
_FLIGHT_POSITION_SIGMA = 0.01
_FLIGHT_VELOCITY_SIGMA = 0.01
_FLIGHT_ATTITUDE_SIGMA = 0.005
_FLIGHT_JOINT_ANGLE_SIGMA = 0.005
_FLIGHT_JOINT_RATE_SIGMA = 0.01


def _joints(joints: np.ndarray | None) -> tuple[float, float]:
    return (0.0, 0.0) if joints is None else (float(joints[0]), float(joints[1]))


def _euler(pose: PoseMeasurement) -> tuple[float, float, float]:
    e = euler_from_rotation(quat_to_rotation(pose.quaternion))
    return (float(e[0]), float(e[1]), float(e[2]))


def ground_alignment(
    m: PoseMeasurement | GpsMeasurement, joints: np.ndarray | None
) -> InitialGuess:
    """The prior of a vehicle on the ground from its first pose or GPS fix and encoders."""
    position = tuple(float(v) for v in m.position)
    if isinstance(m, PoseMeasurement):
        return InitialGuess(
            position=position,
            euler=_euler(m),
            joint_angles=_joints(joints),
            position_sigma=0.1,
            attitude_sigma=(0.05, 0.05, 0.05),
            joint_angle_sigma=0.05,
        )
    return InitialGuess(
        position=position, joint_angles=_joints(joints), position_sigma=1.0, joint_angle_sigma=0.05
    )


def in_flight_alignment(pose: PoseMeasurement, joints: np.ndarray) -> InitialGuess:
    """The prior of a vehicle hovering at rest, from its pose and joint encoders."""
    return InitialGuess(
        position=tuple(float(v) for v in pose.position),
        euler=_euler(pose),
        joint_angles=_joints(joints),
        position_sigma=_FLIGHT_POSITION_SIGMA,
        velocity_sigma=_FLIGHT_VELOCITY_SIGMA,
        attitude_sigma=(_FLIGHT_ATTITUDE_SIGMA,) * 3,
        joint_angle_sigma=_FLIGHT_JOINT_ANGLE_SIGMA,
        joint_rate_sigma=_FLIGHT_JOINT_RATE_SIGMA,
    )
