"""The jerk of a stamped setpoint stream, from its consecutive accelerations (beyond PX4).

A stamped offboard setpoint (:mod:`ams_fc.gcs.setpoints`) is flown at each loop's time,
carried from its stamp along its own derivatives
(:meth:`~ams_fc.topics.TrajectorySetpoint.at`).
SET_POSITION_TARGET_LOCAL_NED carries no jerk, so without one the carry holds the
acceleration over the setpoint's age. On scenario I's circle (r = 0.5 m, ω = 2π/10 s,
‖r⃛‖ = ω³ r = 0.12 m/s³) a ground link 100 ms late puts that feed-forward off by
12 mm/s², which the position loop turns into half a millimetre of X
(docs/network_faults.md, "Time-stamped setpoints"). PX4's ``trajectory_setpoint`` topic has
a jerk field; a MAVLink stream's is estimated here, by the backward difference

    r⃛_k = (r̈_k − r̈_{k−1}) / (t_k − t_{k−1})

of two setpoints' accelerations at their stamps. Where the trajectory's acceleration is
smooth this is its jerk (half a period late, which a jerk that turns at ω misses by ω Δt/2
≈ 0.6 % at 50 Hz); where the acceleration steps — a circle starting, a new segment — it is
Δr̈/Δt of the step (0.2 m/s² in one 20 ms period reads 10 m/s³; carried over 100 ms that
would put the feed-forward off by 1 m/s²). So an estimate is used only when the one before
it agrees,

    ‖r⃛_k − r⃛_{k−1}‖ ≤ AGREE_REL · max(‖r⃛_k‖, ‖r⃛_{k−1}‖) + AGREE_ABS,

and a step, which disagrees with the estimates on both its sides, costs two setpoints flown
with the acceleration held (as every setpoint is without this). Only setpoints of one
sender, stamped in the vehicle's clock, in MAV_FRAME_LOCAL_NED (a body-frame acceleration
turns with the heading) with all three accelerations used, each within ``MAX_GAP_US`` of the
previous, count; any other setpoint starts the history over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AGREE_ABS", "AGREE_REL", "JERK_LIMIT", "MAX_GAP_US", "JerkEstimator"]

#: Longest span of one difference (µs): a few setpoint periods, with losses. Beyond it the
#: acceleration may have curved between the two samples.
MAX_GAP_US = 100_000
#: Relative agreement of consecutive estimates: the ground's ms stamps of a 50 Hz stream
#: move each by up to ±5 %; a step moves it by 100 %.
AGREE_REL = 0.25
#: Absolute agreement (m/s³): near-constant accelerations (hover) agree on ≈ 0.
AGREE_ABS = 0.05
#: Beyond this (m/s³) an estimate is not a trajectory a multirotor flies: not used.
JERK_LIMIT = 50.0


@dataclass(frozen=True, slots=True)
class _Sample:
    sender: tuple[int, int]
    t_us: int
    acceleration: np.ndarray  # (3,) m/s², NWU
    jerk: np.ndarray | None  # (3,) m/s³: the difference ending here; None at a history's start


class JerkEstimator:
    """``update`` per accepted offboard setpoint → the jerk to fly it with (module docstring)."""

    def __init__(self) -> None:
        self._last: _Sample | None = None

    def update(
        self, sender: tuple[int, int], t_us: int, acceleration: np.ndarray, usable: bool
    ) -> np.ndarray:
        """The (3,) m/s³ NWU jerk of the setpoint at ``t_us`` (its stamp, FC clock) with
        ``acceleration`` (3,) m/s² NWU; zeros unless two agreeing differences end here.

        ``usable``: stamped in the vehicle's clock, LOCAL_NED, all three accelerations used.
        The array is the caller's (writable, as every setpoint array: one numba
        specialization of the carry serves them all).
        """
        last = self._last
        if not usable:
            self._last = None
            return np.zeros(3)
        jerk = None
        if last is not None and last.sender == sender and 0 < t_us - last.t_us <= MAX_GAP_US:
            jerk = (acceleration - last.acceleration) / ((t_us - last.t_us) * 1e-6)
        self._last = _Sample(sender, t_us, np.array(acceleration, dtype=float), jerk)
        if jerk is None or last is None or last.jerk is None:
            return np.zeros(3)
        size = float(np.linalg.norm(jerk))
        spread = float(np.linalg.norm(jerk - last.jerk))
        bound = AGREE_REL * max(size, float(np.linalg.norm(last.jerk))) + AGREE_ABS
        if spread > bound or size > JERK_LIMIT:
            return np.zeros(3)
        return jerk.copy()  # the stored difference stays ours
