"""The library's torch thread policy (sydebo.threads): its entry points run on its count and give the
caller's back; the override by environment or call; bad values are clear errors."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

from sydebo import threads
from sydebo.errors import ConfigError
from sydebo.to import OCProblem, solve_ddp
from sydebo.to.models import ArmModel


@pytest.fixture
def restored():
    """The policy, its environment variable and torch's count as they were, after the test."""
    policy, count = threads.library_threads(), torch.get_num_threads()
    variable = os.environ.get(threads.ENVIRONMENT)
    yield
    threads.set_library_threads(policy)
    torch.set_num_threads(count)
    if variable is None:
        os.environ.pop(threads.ENVIRONMENT, None)
    else:
        os.environ[threads.ENVIRONMENT] = variable


def _seen_inside(function):
    """The intra-op thread count ``function`` runs at when decorated as an entry point."""
    return threads.on_library_threads(function)()


def test_entry_points_run_on_the_library_count_and_restore_the_callers(restored, robot):
    torch.set_num_threads(2)
    threads.set_library_threads(1)
    assert _seen_inside(torch.get_num_threads) == 1
    assert torch.get_num_threads() == 2
    seen = []

    class Watched(ArmModel):  # the arm's dynamics, noting the thread count each step runs at
        def step(self, x, u, dt):
            seen.append(torch.get_num_threads())
            return super().step(x, u, dt)

    x0 = torch.zeros(14, dtype=robot.dtype)
    eye = torch.eye(14, dtype=robot.dtype)
    solve_ddp(OCProblem(None, x0, x0, 5, 0.05, Q=eye, R=torch.eye(7, dtype=robot.dtype), Qf=eye, model=Watched(robot)))
    assert torch.get_num_threads() == 2  # the solver gave the caller's count back
    assert seen and set(seen) == {1}
    threads.set_library_threads(None)  # torch's own setting
    assert _seen_inside(torch.get_num_threads) == 2


def test_the_public_entry_points_carry_the_policy():
    from sydebo.planner import plan
    from sydebo.sim import execute, track
    from sydebo.to import solve_admm

    for entry in (solve_ddp, solve_admm, plan, execute, track):
        assert getattr(entry, "__wrapped__", None) is not None, entry.__name__


@pytest.mark.parametrize("value, expected", [("", 1), ("3", 3), (" torch ", None), ("TORCH", None)])
def test_the_environment_sets_the_count(value, expected):
    code = "from sydebo import threads; print(threads.library_threads())"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, threads.ENVIRONMENT: value},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == str(expected)


@pytest.mark.parametrize("value", ["0", "-2", "two", "1.5"])
def test_a_bad_environment_value_is_a_clear_error(value):
    code = "from sydebo import threads; threads.library_threads()"
    run = subprocess.run([sys.executable, "-c", code], env={**os.environ, threads.ENVIRONMENT: value},
                         capture_output=True, text=True)
    assert run.returncode != 0
    assert f"environment variable {threads.ENVIRONMENT}" in run.stderr and repr(value) in run.stderr


def test_the_command_line_reports_a_bad_environment_value_in_one_line(tmp_path):
    run = subprocess.run([sys.executable, "-m", "sydebo", "runs", str(tmp_path)],
                         env={**os.environ, threads.ENVIRONMENT: "0"}, capture_output=True, text=True)
    assert run.returncode == 2
    assert threads.ENVIRONMENT in run.stderr and "Traceback" not in run.stderr


def test_a_count_set_in_a_program_reaches_the_workers_it_starts(restored):
    threads.set_library_threads(3)
    code = "from sydebo import threads; print(threads.library_threads())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "3"


@pytest.mark.parametrize("count", [0, -1, 1.5, True, "2"])
def test_set_library_threads_refuses_what_is_not_a_count(restored, count):
    with pytest.raises(ConfigError, match="a whole number >= 1 or None"):
        threads.set_library_threads(count)
