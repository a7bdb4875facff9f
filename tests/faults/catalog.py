"""The record each fault test carries, and how a report collects them.

A report (``tools/fault_report.py``) runs ``tests/faults`` and prints, per test, the fault
injected, whether the process survived, whether it recovered or failed safe, and what data
was lost: the first and the last come from these records, the pass/fail from pytest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Literal, TypeVar

__all__ = ["Fault", "fault", "faults_in"]

Outcome = Literal["rejected", "survived", "recovered", "failed_safe"]
_F = TypeVar("_F", bound=Callable[..., object])


@dataclass(frozen=True)
class Fault:
    """One injected fault and the behaviour the test asserts."""

    injected: str  # what the test does to the system
    # rejected and counted, survived (flew on within bounds), recovered (back to normal),
    # or failed safe
    expected: Outcome
    asserted: str  # what the test checks, in a line
    data_lost: str = "none"  # what input or output may be lost meanwhile


def fault(
    injected: str, expected: Outcome, asserted: str, data_lost: str = "none"
) -> Callable[[_F], _F]:
    """Attach a :class:`Fault` to a test function (``test.__fault__``)."""

    def mark(test: _F) -> _F:
        test.__fault__ = Fault(injected, expected, asserted, data_lost)  # type: ignore[attr-defined]
        return test

    return mark


def faults_in(module: ModuleType) -> dict[str, Fault]:
    """The fault records of a test module's tests, by test name."""
    return {
        name: obj.__fault__
        for name, obj in vars(module).items()
        if name.startswith("test_") and isinstance(getattr(obj, "__fault__", None), Fault)
    }
