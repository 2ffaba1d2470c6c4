"""Shared fixtures: the paper scenes, their queries and their whole plans (built once for the package)."""

from __future__ import annotations

import pytest

from sydebo.query import GeometricQuery
from sydebo.scenes import load_scene

from .helpers import pyperplan_plan, run_plan, with_side_grasps


@pytest.fixture(scope="package")
def clutter():
    return load_scene("clutter")


@pytest.fixture(scope="package")
def conveyor():
    return load_scene("conveyor")


@pytest.fixture(scope="package")
def clutter_query(clutter, robot):
    return GeometricQuery(clutter, robot)


@pytest.fixture(scope="package")
def conveyor_query(conveyor, robot):
    return GeometricQuery(conveyor, robot)


@pytest.fixture(scope="package")
def clutter_run(clutter, clutter_query):
    task, plan = pyperplan_plan(clutter)
    plan = with_side_grasps(plan, {"box_0", "box_5"})
    state = task.initial_state
    operators = {op.name: op for op in task.operators}
    for name in plan:  # still a valid plan of the task
        assert operators[name].applicable(state), name
        state = operators[name].apply(state)
    assert task.goal_reached(state)
    return plan, run_plan(clutter_query, plan)


@pytest.fixture(scope="package")
def conveyor_run(conveyor, conveyor_query):
    _, plan = pyperplan_plan(conveyor)
    return plan, run_plan(conveyor_query, plan)
