"""Every numba kernel compiled (or loaded from numba's cache) before a runner's clock starts.

numba compiles a kernel on its first call and caches the machine code (``cache=True``
everywhere: in the package's ``__pycache__``, or ``NUMBA_CACHE_DIR``, or a per-user
cache directory when the package is installed read-only), so only the first run after an
install compiles — minutes of CPU on a slow machine. A runner calls :func:`warm_kernels`
before it starts timing, so its real-time factor measures the simulation, not the
compiler; the processes it then starts (``ams-fc``, ``ams-plant``) load the kernels from
the same cache.
"""

from __future__ import annotations

import contextlib

import numpy as np
from numba.core.event import install_timer

from ams_common.vehicle import VehicleParams
from ams_fc.firmware import FirmwareConfig
from ams_fc.topics import AttitudeSetpoint
from ams_fc.warmup import warm_up
from sim_plant.commands import RotorCommand
from sim_plant.config import PlantConfig
from sim_plant.plant import Plant, PlantState

__all__ = ["warm_kernels"]


#: Controllers whose kernels this process has already called (once per process is enough:
#: numba keeps them; a campaign of many short runs must not pay the warm-up each time).
_WARM: set[str] = set()


def warm_kernels(nominal: VehicleParams, firmware: FirmwareConfig, plant: PlantConfig) -> float:
    """Fly the firmware's warm-up and one plant step on throwaway copies (once per process
    and controller); returns the seconds numba spent compiling (0.0: every kernel came
    from the cache, or was already loaded)."""
    if firmware.system.controller in _WARM:
        return 0.0
    _WARM.add(firmware.system.controller)
    spent: list[float] = []
    with install_timer("numba:compile", spent.append):
        # Parameters the synthetic hover cannot arm with (COM_ARM_ENAB = 0, ...): the
        # firmware's kernels then load in the run, as they would without this.
        with contextlib.suppress(RuntimeError):
            warm_up(nominal, firmware)
        scratch = Plant(plant)
        scratch.reset(PlantState.landed(plant))
        scratch.step(RotorCommand(np.zeros(4), np.zeros(2)))
        # the runners' own per-step read of the attitude command, for the scoring
        zero = np.zeros(3)
        AttitudeSetpoint(0, zero, zero, 0.0).euler_at(1)
    return spent[0] if spent else 0.0
