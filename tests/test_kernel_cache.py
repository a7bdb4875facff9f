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

# An in-process flight in a fresh process: how many kernel specializations were loaded
# (or compiled) between the runner's warm-up and the loop's last step.
_LOADED_IN_LOOP = """
import json
import sys
from numba.core.registry import CPUDispatcher
import tools.inproc as inproc
from tools.run_spec import RunSpec

def specializations():
    seen = {}
    for module in [m for m in list(sys.modules.values()) if m is not None]:
        for value in list(vars(module).values()):
            if isinstance(value, CPUDispatcher):
                seen[value.py_func.__module__ + "." + value.__name__] = len(value.overloads)
    return seen

marks = {}
warm = inproc.warm_kernels
def warm_then_mark(*args):
    spent = warm(*args)
    marks["before"] = specializations()
    return spent
def observe(firmware, plant):
    if plant.t_us >= END_US and "after" not in marks:
        marks["after"] = specializations()
inproc.warm_kernels = warm_then_mark
END_US = 5_900_000
inproc.run_inproc(RunSpec("I", "firmware", -0.2, duration=6.0), observer=observe)
before, after = marks["before"], marks["after"]
print(json.dumps({k: n - before.get(k, 0) for k, n in after.items() if n != before.get(k, 0)}))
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


def test_an_in_process_flight_loads_no_kernel_after_the_runners_warm_up() -> None:
    """The warm-up reaches every kernel the flight's loop calls, with the loop's argument
    types: a kernel first called in the loop would be loaded from the cache (≈ 0.1 s
    each) inside the timed loop — in the real-time factor, and, on a real-time clock, a
    stall of the task that calls it (ams_fc/warmup.py)."""
    run = subprocess.run(
        [sys.executable, "-c", _LOADED_IN_LOOP], capture_output=True, text=True, timeout=1800
    )
    assert run.returncode == 0, run.stderr
    loaded = json.loads(run.stdout.splitlines()[-1])
    assert loaded == {}, f"kernels first loaded inside the loop: {loaded}"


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


# Two kernels of a throwaway package, the caller compiled with the callee linked into it,
# flown by a process whose project (ams_common.kernel_cache) is that package or nothing.
_CALLEE = "from numba import njit\n\n@njit(cache=True)\ndef value():\n    return {}\n"
_CALLER = (
    "from numba import njit\nfrom kpkg.callee import value\n\n"
    "@njit(cache=True)\ndef twice():\n    return 2.0 * value()\n"
)
_FLY_CALLER = """
import sys
from pathlib import Path
import ams_common.kernel_cache as kc
kc._ROOT, kc.PACKAGES = Path(sys.argv[1]), tuple(sys.argv[2:])
sys.path.insert(0, sys.argv[1])
from kpkg.caller import twice
print(twice())
"""


def _caller_after_editing_the_callee(root, project: tuple[str, ...]) -> tuple[float, float]:
    package = root / "kpkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "caller.py").write_text(_CALLER)
    results = []
    for value in ("1.0", "25.0"):  # the edit changes the file's size too
        (package / "callee.py").write_text(_CALLEE.format(value))
        run = subprocess.run(
            [sys.executable, "-c", _FLY_CALLER, str(root), *project],
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        results.append(float(run.stdout.split()[-1]))
    return results[0], results[1]


def test_editing_a_kernel_recompiles_the_kernels_that_call_it(tmp_path) -> None:
    """numba alone stamps a cached kernel with its own file: the caller of an edited callee
    loads its old machine code (the first case shows it, so the test knows the trap is
    real); with the project's stamp (ams_common.kernel_cache) it recompiles."""
    (tmp_path / "plain").mkdir()
    (tmp_path / "project").mkdir()
    assert _caller_after_editing_the_callee(tmp_path / "plain", ()) == (2.0, 2.0)  # stale
    assert _caller_after_editing_the_callee(tmp_path / "project", ("kpkg",)) == (2.0, 50.0)


def test_the_kernel_digest_follows_kernel_files_only(tmp_path) -> None:
    from ams_common.kernel_cache import kernel_sources_digest

    package = tmp_path / "pkg"
    package.mkdir()
    (package / "k.py").write_text(_CALLEE.format("1.0"))
    (package / "plain.py").write_text("X = 1\n")
    before = kernel_sources_digest(tmp_path, ("pkg",))
    (package / "plain.py").write_text("X = 2\n")
    assert kernel_sources_digest(tmp_path, ("pkg",)) == before  # no kernel in it
    (package / "k.py").write_text(_CALLEE.format("2.0"))
    assert kernel_sources_digest(tmp_path, ("pkg",)) != before


def test_every_kernel_of_the_tree_carries_the_project_stamp() -> None:
    from ams_common.kernel_cache import ProjectKernelLocator

    kernels = _dispatchers()
    other = [
        n
        for n, d in kernels.items()
        if not isinstance(d._cache._impl.locator, ProjectKernelLocator)
    ]
    assert not other, f"kernels cached without the project's stamp: {other}"
