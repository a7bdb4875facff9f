"""The fault report: run every fault test and print, per fault, what was injected, whether
the system survived, whether it recovered or failed safe, and what data was lost.

    python -m tools.fault_report [--stress-s 600] [--json FILE] [-k EXPR]

It runs ``tests/faults`` with pytest (the long stress flight at ``--stress-s`` simulated
seconds, 600 by default, instead of the suite's 60) and joins each test's result with the
``@fault`` record it carries (``tests/faults/catalog.py``): the record says what the test
injects and which outcome it asserts; pytest says whether the assertion held. A fault
whose test fails is reported FAILED with the first line of the failure.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import pytest

from ams_common.cli import CliParser

ROOT = Path(__file__).resolve().parents[1]
XFAIL = "NOT MET (expected): "
FAULTS_DIR = ROOT / "tests" / "faults"

__all__ = ["FaultResult", "run_faults"]


@dataclass
class FaultResult:
    test: str  # pytest node id below tests/faults
    injected: str
    survived: bool  # the test passed: every process ran on, or stopped as it should
    outcome: str  # the asserted outcome (rejected, survived, recovered, failed_safe) or FAILED
    data_lost: str
    asserted: str
    seconds: float
    failure: str = ""


class _Collector:
    """pytest plugin: the call-phase result of every test (setup errors count as failures)."""

    def __init__(self) -> None:
        self.reports: dict[str, tuple[bool, float, str]] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        if report.when == "call" or (report.when == "setup" and report.failed):
            if hasattr(report, "wasxfail"):  # a target known not to be met (strict xfail)
                self.reports[report.nodeid] = (False, report.duration, XFAIL + report.wasxfail)
                return
            first = str(report.longrepr).strip().splitlines()[-1] if report.failed else ""
            self.reports[report.nodeid] = (report.passed, report.duration, first)


def _records() -> dict[str, object]:
    """Every fault record by test function name, from every module of tests/faults."""
    sys.path.insert(0, str(ROOT))
    catalog = importlib.import_module("tests.faults.catalog")
    records: dict[str, object] = {}
    for path in sorted(FAULTS_DIR.glob("test_*.py")):
        module = importlib.import_module(f"tests.faults.{path.stem}")
        records.update(catalog.faults_in(module))
    return records


def run_faults(stress_s: float, select: str | None = None) -> list[FaultResult]:
    os.environ["AMS_STRESS_S"] = repr(stress_s)
    os.environ["AMS_NETWORK_BAR"] = "1"  # the real-time flights held to their 2× bar
    collector = _Collector()
    # serial (-n 0): the real-time flights are held to their bar, not shared with a neighbour
    args = [str(FAULTS_DIR), "-q", "-p", "no:cacheprovider", "-n", "0"]
    if select:
        args += ["-k", select]
    pytest.main(args, plugins=[collector])
    records = _records()
    results = []
    for nodeid, (passed, seconds, failure) in collector.reports.items():
        name, _, param = nodeid.split("::")[-1].partition("[")
        record = records.get(name)
        if record is None:  # a helper test (the catalog's own check): not a fault
            continue
        results.append(
            FaultResult(
                test=nodeid.split("tests/faults/")[-1],
                injected=record.injected + (f" [{param}" if param else ""),
                survived=passed,
                outcome=record.expected if passed else _not_handled(failure),
                data_lost=record.data_lost,
                asserted=record.asserted,
                seconds=round(seconds, 1),
                failure=failure,
            )
        )
    return results


def _not_handled(failure: str) -> str:
    return "NOT MET" if failure.startswith(XFAIL) else "FAILED"


def table(results: list[FaultResult]) -> str:
    head = ("fault injected", "survived", "outcome", "data lost", "s")
    rows = [
        (r.injected, "yes" if r.survived else "NO", r.outcome, r.data_lost, f"{r.seconds:g}")
        for r in results
    ]
    width = [min(60, max(len(row[i]) for row in [head, *rows])) for i in range(len(head))]

    def line(row: tuple[str, ...]) -> str:
        cells = [c if len(c) <= w else c[: w - 1] + "…" for c, w in zip(row, width, strict=True)]
        return "  ".join(c.ljust(w) for c, w in zip(cells, width, strict=True))

    out = [line(head), line(tuple("-" * w for w in width)), *map(line, rows)]
    failed = [r for r in results if not r.survived]
    not_met = [r for r in failed if r.outcome == "NOT MET"]
    out.append(
        f"{len(results)} faults, {len(results) - len(failed)} handled, "
        f"{len(not_met)} known not met, {len(failed) - len(not_met)} FAILED"
    )
    out += [f"{r.outcome} {r.test}: {r.failure}" for r in failed]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = CliParser(prog="fault_report", description=__doc__.splitlines()[0])
    p.add_argument("--stress-s", type=float, default=600.0, help="the stress flight's length")
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument("-k", dest="select", help="only the tests matching (pytest -k)")
    args = p.parse_args(argv)
    if not 1.0 <= args.stress_s <= 3600.0:
        p.error(f"--stress-s: must be in [1, 3600] s, got {args.stress_s}")
    results = run_faults(args.stress_s, args.select)
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=1), "utf-8")
    return 0 if results and all(r.survived or r.outcome == "NOT MET" for r in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
