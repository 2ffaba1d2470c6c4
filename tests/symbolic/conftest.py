"""Shared fixtures for the symbolic-layer tests."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from sydebo.scenes import load_scene
from sydebo.symbolic import load_task, problem_from_scene
from symbolic_helpers import PDDL_DIR



@pytest.fixture(scope="session")
def clutter_task():
    return problem_from_scene(load_scene("clutter")).load()


@pytest.fixture(scope="session")
def conveyor_task():
    return problem_from_scene(load_scene("conveyor")).load()


@pytest.fixture(scope="session")
def fig4_task():
    return load_task(PDDL_DIR / "fig4" / "domain.pddl", PDDL_DIR / "fig4" / "problem.pddl")


@pytest.fixture(scope="session")
def fast_downward():
    """Run Fast Downward (the up-fast-downward wheel's build) on PDDL files; returns the plan's
    operator names in pyperplan's spelling."""
    spec = importlib.util.find_spec("up_fast_downward")
    assert spec is not None, "up-fast-downward is a pinned test dependency (requirements-dev.txt)"
    driver = Path(spec.submodule_search_locations[0]) / "downward" / "fast-downward.py"

    def solve(domain: Path, problem: Path, workdir: Path, alias: str = "seq-opt-lmcut") -> list[str]:
        plan_file = workdir / "sas_plan"
        result = subprocess.run(
            [sys.executable, str(driver), "--plan-file", str(plan_file), "--alias", alias, str(domain), str(problem)],
            cwd=workdir,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
        lines = plan_file.read_text().splitlines()
        return [line.strip() for line in lines if line.startswith("(")]

    return solve
