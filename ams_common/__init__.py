"""What every package of the project shares: rigid-body math, rotations, configuration,
logs, the command-line base — and the optimization level of its numba kernels.

Two numba settings are made here, through numba's environment variables and before any
of the project's kernels is defined (every package imports this one first): the
optimization level, below, and the cache locator of :mod:`ams_common.kernel_cache` (a
kernel's cache entry goes stale when any kernel file of the project changes, not only its
own file). numba itself is not imported here.

numba compiles with LLVM at ``-O3`` by default, plus a second optimization pipeline at that
level. This project's kernels are small loops over 3- to 8-vectors whose cost is the
allocation of small arrays, not arithmetic LLVM could speed up: at ``-O1`` they run as fast
(scenario I in process, CPU per simulated second, best of three: 0.24 s at ``-O1``, 0.26 s
at ``-O3``), give the same results to the bit (IEEE semantics hold at every level: no
fast-math, no FMA contraction; scenario I's cells compared), and compile in 25–40 % less
time — about a minute less CPU on a fresh clone (docs/performance.md). A build chooses its
flags, as PX4's chooses ``-O2`` for SITL; ``NUMBA_OPT`` in the environment overrides it
(numba's own variable), and the choice reaches the processes a runner starts through the
environment they inherit.
"""

from __future__ import annotations

import os
import sys

#: numba's LLVM optimization level for the project's kernels, unless NUMBA_OPT is set.
NUMBA_OPT = "1"
#: numba's cache locator for the project's kernels (ams_common.kernel_cache), unless set.
NUMBA_CACHE_LOCATOR_CLASSES = "ams_common.kernel_cache.ProjectKernelLocator"


def _numba_defaults() -> None:
    """Each of the two settings above into the environment, unless the user set it."""
    defaults = {"NUMBA_OPT": NUMBA_OPT, "NUMBA_CACHE_LOCATOR_CLASSES": NUMBA_CACHE_LOCATOR_CLASSES}
    unset = [name for name in defaults if name not in os.environ]
    for name in unset:
        os.environ[name] = defaults[name]
    if unset and "numba" in sys.modules:  # imported before this package: re-read them
        from numba.core import config

        config.reload_config()


_numba_defaults()
