"""How many torch intra-op threads sydebo's own work runs on.

**Policy.** The optimiser's tensors are small -- ``[B, N, n]`` with n at most 14 and B up to a few
thousand -- and torch's intra-op threads do not pay on them: on the project's 2-core machine, idle,
torch's default of two threads ran ``forward_dynamics`` 1.2-1.5x and ``rk4_jacobians`` 1.1-1.3x slower
than one thread at B = 64 to 8192, and batched DDP 1.12x slower at B = 1 and 8 % faster at B = 64
(docs/benchmarks.md, "Threads"), while two processes of one thread each use both cores. So the
solvers (`sydebo.to.solve_ddp`, `solve_admm`), the planner (`sydebo.planner.plan`), the executor and
the tracker (`sydebo.sim.execute`, `track`) and the command line run on **one thread** by default;
both cores are used by running independent work in processes (the sweep's and the episodes'
workers), not by splitting small kernels. A call made inside sydebo runs at the policy's count and
the caller's own count is restored when it returns, so a notebook user gets the default without
touching torch's settings, and code that uses torch for other work keeps its own.

**Override.** ``SYDEBO_NUM_THREADS`` in the environment (read once, at the first call: a whole
number >= 1, or ``torch`` to leave torch's setting alone), or `set_library_threads` (a number, or
None for torch's setting) in a program, which worker processes started after it follow too;
`library_threads()` says what is in force. Large batches on a many-core machine may gain from more:
``benchmarks/bench_threads.py`` measures it.
"""

from __future__ import annotations

import contextlib
import functools
import os
from typing import Callable, Iterator, TypeVar

import torch

from .errors import ConfigError

ENVIRONMENT = "SYDEBO_NUM_THREADS"
DEFAULT_THREADS = 1
_TORCH = "torch"  # the override's value for "leave torch's setting alone"
_UNREAD = object()
_threads: object = _UNREAD  # int, None (torch's setting), or _UNREAD before the environment is read

F = TypeVar("F", bound=Callable)


def _from_environment() -> int | None:
    value = os.environ.get(ENVIRONMENT)
    if value is None or value.strip() == "":
        return DEFAULT_THREADS
    if value.strip().lower() == _TORCH:
        return None
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        raise ConfigError(source=f"environment variable {ENVIRONMENT}",
                          expected=f"a whole number >= 1 or {_TORCH!r}", got=value)
    return count


def library_threads() -> int | None:
    """The intra-op thread count sydebo's work runs on (None: torch's own setting)."""
    global _threads
    if _threads is _UNREAD:
        _threads = _from_environment()
    return _threads  # type: ignore[return-value]


def set_library_threads(count: int | None) -> None:
    """Run sydebo's work on ``count`` intra-op threads from now on (None: torch's own setting), here and
    in the worker processes started after this (it sets ``SYDEBO_NUM_THREADS`` too)."""
    global _threads
    if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count < 1):
        raise ConfigError(source="set_library_threads", expected="a whole number >= 1 or None", got=count)
    _threads = count
    os.environ[ENVIRONMENT] = _TORCH if count is None else str(count)


@contextlib.contextmanager
def library_thread_scope() -> Iterator[None]:
    """Torch on `library_threads()` intra-op threads inside the block, the caller's count after it."""
    wanted, previous = library_threads(), torch.get_num_threads()
    if wanted is None or wanted == previous:
        yield
        return
    torch.set_num_threads(wanted)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def on_library_threads(function: F) -> F:
    """Decorate a sydebo entry point: it runs inside `library_thread_scope`."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with library_thread_scope():
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
