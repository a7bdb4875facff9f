"""The suite's lanes: every test is in exactly one of ``unit``, ``sitl`` and ``realtime``.

- ``unit``: logic against independent references, in one process (loopback sockets, and
  short subprocesses that check a command line's one-line errors, included); no flight.
  The fast lane: ``python -m pytest -m unit``.
- ``sitl``: flights — the stack in process, or the real processes over UDP on 127.0.0.1
  in lockstep, and tests that fly or replay many seconds of flight in a unit module (the
  baseline's step responses, the estimator's consistency over 40 recorded flights: marked
  ``@pytest.mark.sitl`` there). Simulated time: the machine's load changes how long they
  take, not what they assert.
- ``realtime``: processes paced on the wall clock. They assert what the mode guarantees
  (it ran, counted, failed safe, stopped); the flight quality under wall-clock pacing is
  ``tools/bench_realtime.py``'s (the network fault tests' 2× bar is the one exception,
  docs/testing.md).

A module's lane is in :data:`LANES`; a test that carries a lane mark itself
(``@pytest.mark.realtime`` in a ``sitl`` module) keeps its own. A test module missing from
the table is a usage error naming it: a new module chooses its lane here. docs/testing.md
has the lanes' commands and times.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

LANE_NAMES = ("unit", "sitl", "realtime")
_TESTS = Path(__file__).resolve().parent
#: Bound of the kernels' compilation before the session (45–55 s on the 2-core VM, an
#: empty cache): past it something hangs, and the tests go on compiling where they need to.
PRECOMPILE_TIMEOUT_S = 1800.0

#: test module (path under tests/) → its lane
LANES = {
    "faults/test_adaptation.py": "sitl",
    "faults/test_catalog.py": "unit",
    "faults/test_data.py": "sitl",
    "faults/test_failsafes.py": "sitl",
    "faults/test_hostile_input.py": "sitl",
    "faults/test_network.py": "sitl",
    "faults/test_signing.py": "sitl",
    "test_actuators_contact.py": "unit",
    "test_adaptive_estimates.py": "unit",
    "test_baseline.py": "unit",
    "test_bench.py": "sitl",
    "test_boot.py": "sitl",
    "test_campaign.py": "sitl",
    "test_closed_loop.py": "sitl",
    "test_config.py": "unit",
    "test_controllers.py": "unit",
    "test_delay_tolerance.py": "sitl",
    "test_docs.py": "unit",
    "test_dynamics.py": "unit",
    "test_estimator.py": "unit",
    "test_exchange.py": "unit",
    "test_failsafe.py": "unit",
    "test_fc_process.py": "sitl",
    "test_firmware.py": "unit",
    "test_firmware_fidelity.py": "sitl",
    "test_generated_dynamics.py": "unit",
    "test_ground.py": "sitl",
    "test_jerk.py": "unit",
    "test_kernel_cache.py": "sitl",
    "test_layering.py": "unit",
    "test_link_latency.py": "unit",
    "test_mavlink_bridge.py": "unit",
    "test_mavproxy.py": "sitl",
    "test_mavsdk.py": "sitl",
    "test_mavsdk4.py": "sitl",
    "test_mixer.py": "unit",
    "test_motor_lag.py": "unit",
    "test_netem.py": "unit",
    "test_params_meta.py": "unit",
    "test_plant.py": "unit",
    "test_plant_process.py": "sitl",
    "test_pymavlink_offboard.py": "sitl",
    "test_rotations.py": "unit",
    "test_sensors.py": "unit",
    "test_setpoint_shaping.py": "unit",
    "test_sitl_mavlink.py": "sitl",
    "test_task_health.py": "unit",
    "test_ulog.py": "sitl",
    "test_wind.py": "unit",
}


def lane_of(item: pytest.Item) -> str:
    """The test's own lane mark, else its module's lane (UsageError if it has none)."""
    own = {m.name for m in item.iter_markers() if m.name in LANE_NAMES}
    if len(own) > 1:
        raise pytest.UsageError(f"{item.nodeid}: in more than one lane ({sorted(own)})")
    if own:
        return own.pop()
    module = Path(item.path).resolve().relative_to(_TESTS).as_posix()
    if module not in LANES:
        raise pytest.UsageError(
            f"{module}: no lane; add it to LANES in tests/conftest.py ({', '.join(LANE_NAMES)})"
        )
    return LANES[module]


#: Modules started before every other (the rest: the flights, then the unit lane).
#: xdist hands a worker whole modules (``--dist loadscope``) in the order collected (with
#: ``--no-loadscope-reorder``: by default it puts the modules with most tests first); the
#: longest started last would run alone at the end while the other core idles. The MAVSDK 4
#: flow compiles the FC's kernels on an empty cache (≈ 90 s): it goes first.
LONGEST_FIRST = ("test_mavsdk4.py",)


def _schedule_rank(item: pytest.Item) -> tuple[int, int]:
    """Sort key: the longest modules, the flights, then the many short unit tests, which
    fill the workers' tails evenly."""
    module = Path(item.path).resolve().relative_to(_TESTS).as_posix()
    first = LONGEST_FIRST.index(module) if module in LONGEST_FIRST else len(LONGEST_FIRST)
    return first, item.get_closest_marker("unit") is not None


@pytest.hookimpl(tryfirst=True)  # before ``-m`` selects on the marks
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        lane = lane_of(item)
        if not item.get_closest_marker(lane):
            item.add_marker(lane)
    items.sort(key=_schedule_rank)  # stable: each module's own order is kept


def pytest_sessionstart(session: pytest.Session) -> None:
    """Fill numba's cache once before the workers start (``python -m tools.precompile``).

    On a fresh clone every worker and every ``ams-fc``/``ams-plant`` a test starts would
    otherwise compile the same kernels side by side (the suite took 12 min 39 s so, cold).
    Runs in the controller of a distributed session only (xdist calls this hook before it
    starts the workers). A failure is reported, not fatal: the tests then compile what
    they call, and show what is broken.
    """
    option = session.config.option
    workers = getattr(option, "numprocesses", None) or 0  # xdist has resolved "auto" by now
    if os.environ.get("PYTEST_XDIST_WORKER") or option.collectonly or not workers:
        return  # a worker, or a serial run (``-n 0``: one process compiles what it calls)
    start = time.monotonic()
    try:
        run = subprocess.run(
            [sys.executable, "-m", "tools.precompile"],
            cwd=_TESTS.parent,
            capture_output=True,
            text=True,
            timeout=PRECOMPILE_TIMEOUT_S,
        )
        outcome = "ok" if run.returncode == 0 else run.stdout.strip() or run.stderr.strip()
    except subprocess.TimeoutExpired:
        outcome = f"timed out after {PRECOMPILE_TIMEOUT_S:.0f} s"
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(
            f"numba kernels precompiled in {time.monotonic() - start:.1f} s ({outcome})"
        )
