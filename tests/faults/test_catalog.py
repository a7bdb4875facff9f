"""The fault records every fault test module carries (what a fault report lists)."""

from __future__ import annotations

from tests.faults import (
    catalog,
    test_adaptation,
    test_data,
    test_failsafes,
    test_hostile_input,
    test_network,
    test_signing,
)

MODULES = (test_adaptation, test_data, test_failsafes, test_hostile_input, test_network,
           test_signing)  # fmt: skip


def test_fault_tests_carry_complete_records() -> None:
    """Each fault module has records, each with an injected fault, an outcome and a check."""
    for module in MODULES:
        records = catalog.faults_in(module)
        assert len(records) >= 2, module.__name__
        for name, record in records.items():
            assert record.injected and record.asserted, name
            assert record.expected in ("rejected", "survived", "recovered", "failed_safe"), name
