"""The FC's ground side: PX4's MAVLink protocol towards MAVSDK, QGroundControl and MAVProxy.

One :class:`GroundProtocol` serves every ground link of the ``ams-fc`` process (PX4 SITL's
offboard-API link, which sends to 127.0.0.1:14540 from port 14580, and its GCS link, to
:14550 from :18570). It owns no socket and no clock: the process
(:mod:`ams_fc.mavlink_fc`) hands it every received message, and it registers its telemetry
and heartbeat as firmware tasks, so in lockstep everything it sends is stamped with
simulated time, like PX4's ``mavlink`` module under lockstep.

What the ground sees, and why it looks like PX4 (docs/fc_process.md has the tables):

* **Identity** (:mod:`.telemetry`). HEARTBEAT from system 1, component 1,
  ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_PX4``, PX4's custom-mode encoding
  (``main << 16 | sub << 24``). Tools decide everything else from this: MAVSDK and QGC
  choose PX4's mode names and PX4's *bytewise* parameter encoding because ``autopilot``
  says PX4.
* **Commands** (:mod:`.commands`). Every COMMAND_LONG / COMMAND_INT addressed to us gets
  exactly one COMMAND_ACK, with the commander's own classification of its refusals.
* **Offboard setpoints** (:mod:`.setpoints`). SET_POSITION_TARGET_LOCAL_NED with PX4's
  type_mask rules, turned into the firmware's NWU setpoint; the arm's ``ARM_SP`` joint
  reference is merged into it.
* **Parameters** (:mod:`.parameters`). PX4's parameter protocol over the firmware's store.
* **Wiring** (:mod:`.protocol`) over the shared state (:mod:`.context`).
"""

from ams_fc.gcs.context import (
    COMPONENT_ID,
    PX4_SITL_HOME,
    SYSTEM_ID,
    GroundLink,
    Home,
    Rejections,
)
from ams_fc.gcs.parameters import int32_from_param_float, param_float_from_int32
from ams_fc.gcs.protocol import GroundProtocol
from ams_fc.gcs.setpoints import boot_ms_to_us, offboard_setpoint, stamped_time
from ams_fc.gcs.telemetry import CAPABILITIES

__all__ = [
    "CAPABILITIES",
    "COMPONENT_ID",
    "PX4_SITL_HOME",
    "SYSTEM_ID",
    "GroundLink",
    "GroundProtocol",
    "Home",
    "Rejections",
    "boot_ms_to_us",
    "int32_from_param_float",
    "offboard_setpoint",
    "param_float_from_int32",
    "stamped_time",
]
