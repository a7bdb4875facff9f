"""numba compiles once: every kernel is cached, and a second start compiles nothing.

Issue 14's "no first-run penalty": only the first run after an install compiles (it is
then excluded from the runners' real-time factor, tools/kernels.py); every later process
loads the machine code from numba's cache. A kernel without ``cache=True`` — or one whose
cache numba cannot use — would compile in every process again.
"""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import subprocess
import sys

from numba.core.caching import NullCache
from numba.core.registry import CPUDispatcher

PACKAGES = ("ams_common", "ams_fc", "mavlink_bridge", "sim_plant", "tools")
_WARM = """
import json
from sim_plant.config import PlantConfig
from ams_fc.firmware import FirmwareConfig
from tools.kernels import warm_kernels
config = PlantConfig()
print(json.dumps({"compile_s": warm_kernels(config.vehicle, FirmwareConfig(), config)}))
"""


def _dispatchers() -> dict[str, CPUDispatcher]:
    found = {}
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            module = importlib.import_module(info.name)
            for name, value in vars(module).items():
                if isinstance(value, CPUDispatcher) and value.__module__ == info.name:
                    found[f"{info.name}.{name}"] = value
    return found


def test_every_numba_kernel_in_the_tree_is_cached() -> None:
    kernels = _dispatchers()
    assert len(kernels) > 20  # the walk found the tree's kernels
    uncached = [name for name, d in kernels.items() if isinstance(d._cache, NullCache)]
    assert not uncached, f"kernels without cache=True: {uncached}"


def test_a_second_process_loads_every_kernel_from_the_cache() -> None:
    runs = []
    for _ in range(2):  # the first may compile (a cold cache); the second must not
        run = subprocess.run(
            [sys.executable, "-c", _WARM], capture_output=True, text=True, timeout=1800
        )
        assert run.returncode == 0, run.stderr
        runs.append(json.loads(run.stdout.splitlines()[-1])["compile_s"])
    print(f"numba compilation: first process {runs[0]:.2f} s, second {runs[1]:.2f} s")
    assert runs[1] == 0.0


def test_the_kernels_compile_at_o1_unless_numba_opt_says_otherwise() -> None:
    """ams_common sets numba's level (its docstring: the same bits, less compile time),
    also when numba was imported first, and leaves a NUMBA_OPT the user set alone."""
    probe = "import numba, ams_common; from numba.core import config; print(int(config.OPT))"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_OPT"}
    levels = [
        subprocess.run(
            [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, env=e
        ).stdout.strip()
        for e in (env, {**env, "NUMBA_OPT": "3"})
    ]
    assert levels == ["1", "3"]


def test_precompile_refuses_an_unknown_part_in_one_line() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "tools.precompile", "--part", "everything"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2 and run.stderr.count("\n") == 1, run.stderr
    assert "invalid choice: 'everything'" in run.stderr
