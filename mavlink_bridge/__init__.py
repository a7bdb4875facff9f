"""The MAVLink layer between the flight controller, the plant and the ground (docs/mavlink.md).

The lowest layer of the project: ``ams_fc`` and ``sim_plant`` both use it, it uses neither.

* :mod:`mavlink_bridge.frames` — THE one NWU/FLU ↔ NED/FRD conversion.
* :mod:`mavlink_bridge.messages` — encoders/decoders of every message the project uses,
  values in the project's frames and SI units on one side, pymavlink messages on the other
  (the arm's DEBUG_FLOAT_ARRAY layouts live in :mod:`mavlink_bridge.arm`).
* :mod:`mavlink_bridge.transport` — a UDP endpoint with PX4's peer rules and error counts.
* :mod:`mavlink_bridge.tlog` — .tlog files that MAVProxy, QGC and pymavlink read.

Submodules are imported explicitly (``from mavlink_bridge import frames``); importing the
package itself loads nothing, so a process pays only for what it uses.
"""
