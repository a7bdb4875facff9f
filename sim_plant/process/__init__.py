"""`ams-plant`: the physical world as a process, in lockstep with a flight controller over
MAVLink 2/UDP, the way PX4 SITL's simulators drive PX4 (docs/plant_process.md).

    ams-plant [--fc HOST:PORT] [--config FILE] [--profile lab|outdoor] [--seed N]
              [--start hover|landed] [--position X,Y[,Z]] [--zeta[-rad] Z1,Z2]
              [--payload-mass KG [--payload-time S]] [--duration S] [--realtime]
              [--wait-for-fc] [--truth-log FILE] [--truth-rate HZ] [--timeout S]
              [--resends N] [--connect-timeout S] [--exchange-rate HZ]

One exchange at simulated time t, every exchange period (in lockstep the IMU's, 2 ms by
default, ``--exchange-rate``, sim_plant/exchange.py; ``--realtime``: every step), then the
physics steps (1 kHz) up to the next:

1. send what fell due at t, each stamped t: ATT_POS_MOCAP, HIL_GPS, the ``ARM_ENC``
   DEBUG_FLOAT_ARRAY, the ground truth HIL_STATE_QUATERNION (50 Hz), and then *always*
   a HIL_SENSOR (``time_usec = t``; the IMU/mag/baro groups that are due, maybe none):
   it comes last because it is the time beacon the FC advances its clock to;
2. wait for the FC's HIL_ACTUATOR_CONTROLS for t (lockstep; resend the HIL_SENSOR after
   ``--timeout`` of silence, give up after ``--resends``);
3. for every physics step up to the next exchange: apply the payload events due, log
   truth and command, step the physics under the command (held, as the in-process run
   holds the mixer's output between inner-loop runs). Every sensor and the truth period
   are multiples of the exchange period (checked), so nothing falls due in between.

Before the first answer arrives the plant runs free on the wall clock, holding the
initial rotor speeds (PX4's simulators do not wait for an FC that is not there yet);
``--wait-for-fc`` instead holds t = 0 until an FC answers, so that no step is ever taken
without an answer (deterministic runs). ``--realtime`` runs on the wall clock throughout
with the latest command received.

The scenario-derived inputs are plain options (``--start``, ``--position``, ``--zeta*``,
``--payload-*``, and the disturbance inside ``--config``) because ``sim_plant`` may not
import ``tools``: the runner that knows the scenario (``ams-sitl --mode mavlink``) writes
the configuration file and passes the flags.
"""

from sim_plant.process.cli import main, summary_line, write_stats
from sim_plant.process.runtime import (
    LOST_EXIT,
    LinkLostError,
    NoControllerError,
    PayloadEvent,
    PlantProcess,
    ProcessOptions,
    ProcessStats,
    RunResult,
)
from sim_plant.process.truth_log import TRUTH_DTYPE, TruthLog

__all__ = [
    "LOST_EXIT",
    "TRUTH_DTYPE",
    "LinkLostError",
    "NoControllerError",
    "PayloadEvent",
    "PlantProcess",
    "ProcessOptions",
    "ProcessStats",
    "RunResult",
    "TruthLog",
    "main",
    "summary_line",
    "write_stats",
]
