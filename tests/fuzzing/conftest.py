"""The fuzz tests' example counts, printed in the terminal summary of every run that includes them."""

import pytest

from .harness import COUNTS, summary


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/fuzzing/" in item.nodeid.replace("\\", "/"):
            item.add_marker(pytest.mark.fuzz)


_DURATIONS: list[float] = []


def pytest_runtest_logreport(report):
    if report.when == "call" and "fuzz" in report.keywords:
        _DURATIONS.append(report.duration)


def pytest_terminal_summary(terminalreporter):
    if COUNTS:
        terminalreporter.write_line(f"{summary()} in {sum(_DURATIONS):.1f} s")
