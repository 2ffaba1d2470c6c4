"""What the fuzz tests share: the property every input must satisfy, a deadline per example, and the
example counts that the terminal summary prints (`conftest.py`).

The property: an input gives a result or a project error (`sydebo.errors.SydeboError`), never another
exception, a NaN in a result, or a hang. Examples are derandomised (the same ones on every run, so a
failure reproduces); ``SYDEBO_FUZZ_SCALE=10`` runs ten times as many, different ones.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import math
import os
import signal
import time
from typing import Any, Callable, Iterator, Mapping

from hypothesis import HealthCheck, settings

from sydebo.errors import SydeboError

SCALE = float(os.environ.get("SYDEBO_FUZZ_SCALE", "1"))
EXAMPLE_DEADLINE = 10.0  # s: an example still running after this is a hang
COUNTS: collections.Counter[str] = collections.Counter()  # examples run, by target


def examples(count: int) -> settings:
    """Hypothesis settings for ``count`` examples (times `SCALE`), the same ones on every run at scale 1."""
    return settings(max_examples=max(1, round(count * SCALE)), derandomize=SCALE == 1, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


class ExampleHang(AssertionError):
    """An example that ran past `EXAMPLE_DEADLINE`."""


@contextlib.contextmanager
def deadline(seconds: float = EXAMPLE_DEADLINE) -> Iterator[None]:
    """Raise `ExampleHang` in the block after ``seconds`` (SIGALRM; a timer already set, such as
    pytest-timeout's, is re-armed with what it had left)."""
    def hang(signum, frame):
        raise ExampleHang(f"the example ran past {seconds} s")

    started = time.monotonic()
    previous = signal.signal(signal.SIGALRM, hang)
    outer_delay, outer_interval = signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        if outer_delay:
            signal.setitimer(signal.ITIMER_REAL, max(outer_delay - (time.monotonic() - started), 1e-3), outer_interval)


def outcome(target: str | None, function: Callable[..., Any], *args, **kwargs) -> Any:
    """``function(*args, **kwargs)`` under the deadline, counted as an example of ``target`` (None: a
    further step of one already counted): its result, or the `SydeboError` it raised (returned, with a
    message). Any other exception propagates: the test fails."""
    if target is not None:
        COUNTS[target] += 1
    with deadline():
        try:
            return function(*args, **kwargs)
        except SydeboError as error:
            assert str(error).strip(), f"{type(error).__name__} without a message"
            return error


def assert_finite(value: Any, where: str = "result") -> None:
    """No NaN or infinity anywhere in ``value`` (mappings, sequences, dataclasses, numbers)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        for key, item in value.items():
            assert_finite(item, f"{where}.{key}")
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            assert_finite(item, f"{where}[{index}]")
    elif isinstance(value, float):
        assert math.isfinite(value), f"{where} is {value}"


def summary() -> str:
    """One line: the examples run per target and in all."""
    parts = ", ".join(f"{target} {count}" for target, count in sorted(COUNTS.items()))
    return f"fuzzing: {sum(COUNTS.values())} examples ({parts})"
