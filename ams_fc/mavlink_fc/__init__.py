"""`ams-fc`: the flight firmware as a process, speaking MAVLink like PX4 SITL.

    ams-fc [--plant-port 14560] [--gcs HOST:PORT[@LOCAL] ...] [--bind ADDR]
           [--mass-error D] [--vehicle-config FILE] [--param-file FILE]
           [--controller adaptive|baseline] [--home LAT,LON,ALT|first]
           [--tlog FILE] [--tlog-plant] [--ulog FILE] [--stats FILE]
           [--signing-key FILE [--allow-unsigned]] [--rx-rate N] [--realtime]
           [--in-flight] [--setpoint-log FILE] [--ready-file FILE]
           [--task-fault NAME@START ...]

Links (docs/fc_process.md has the details):

* **Plant** — binds UDP ``--plant-port`` (PX4's ``simulator_mavlink -u 14560``) and
  answers the first sender. Lockstep: every HIL_SENSOR of IMU id 0 carries the simulated
  time; the FC pushes its measurements and every plant message received before it,
  advances the firmware to that time and answers with HIL_ACTUATOR_CONTROLS stamped with
  the same time. The plant waits for that answer before its next step.
* **Ground** — per ``--gcs HOST:PORT@LOCAL``, sends to HOST:PORT from local port LOCAL and
  answers whoever writes to LOCAL (PX4: 14540 from 14580 for the offboard API, 14550 from
  18570 for the GCS). The protocol lives in :mod:`ams_fc.gcs`. Each ground link parses at
  most ``--rx-rate`` datagrams per wall second (a flood beyond it is shed and counted), and
  with ``--signing-key`` it signs what it sends and refuses unsigned, forged and replayed
  input (docs/security.md).

In lockstep the firmware's clock is the plant's; with ``--realtime`` the plant runs on
the wall clock and the FC measures its tasks' lateness and the link's latency
(docs/network_faults.md). While no plant sends
(before the first HIL_SENSOR, or more than a second of wall time without one) the ground
links are still served and HEARTBEAT and SYS_STATUS go out once a wall-clock second, so a
ground station connects and sees a vehicle that cannot arm yet.

SIGINT and SIGTERM end the process cleanly (exit 0): the .tlog and the stats file are
flushed and closed. The .tlog (``--tlog``) holds both directions of every ground link,
and with ``--tlog-plant`` the plant link too; it is flushed at least every 0.5 s. The
ULog flight log (``--ulog``, docs/ulog.md) is flushed as often.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ams_fc.mavlink_fc.cli import main
    from ams_fc.mavlink_fc.options import DEFAULT_RX_RATE, GroundSpec, Options, parse_args
    from ams_fc.mavlink_fc.plant_input import PlantInput
    from ams_fc.mavlink_fc.process import FcProcess
    from ams_fc.mavlink_fc.setup import build_firmware, load_vehicle

#: name → submodule. Loaded on first use (PEP 562), so that importing the light
#: ``ams_fc.mavlink_fc.options`` (the boot parses with it) does not load the firmware.
_EXPORTS = {
    "DEFAULT_RX_RATE": "options",
    "FcProcess": "process",
    "GroundSpec": "options",
    "Options": "options",
    "PlantInput": "plant_input",
    "build_firmware": "setup",
    "load_vehicle": "setup",
    "main": "cli",
    "parse_args": "options",
}


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)


__all__ = [
    "DEFAULT_RX_RATE",
    "FcProcess",
    "GroundSpec",
    "Options",
    "PlantInput",
    "build_firmware",
    "load_vehicle",
    "main",
    "parse_args",
]
