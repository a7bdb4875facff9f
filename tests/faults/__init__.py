"""Fault-injection tests (issue 5): each test injects one fault and checks the outcome.

Every test carries a :func:`~tests.faults.catalog.fault` record — what is injected, what
must follow, what data may be lost — so that a report can list the faults without parsing
docstrings (:func:`~tests.faults.catalog.faults_in`).
"""
