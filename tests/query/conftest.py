"""Shared fixtures: the paper scenes, their queries and their whole plans (built once for the package)."""

from __future__ import annotations

import pytest
from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import greedy_best_first_search

from sydebo.query import GeometricQuery
from sydebo.scenes import load_scene
from sydebo.symbolic import plan_by_decomposition, problem_from_scene

from .helpers import run_plan


def pyperplan_plan(scene):
    task = problem_from_scene(scene).load()
    plan = plan_by_decomposition(task, lambda t: greedy_best_first_search(t, hFFHeuristic(t)))
    return task, [op.name for op in plan]


def with_side_grasps(plan, boxes):
    """The plan with the top grasps of ``boxes`` replaced by side grasps (the authors' recorded choice)."""
    result = []
    for name in plan:
        verb, *args = name[1:-1].split()
        if args[1] in boxes and verb in ("move-to-object-top", "grasp-top"):
            verb = verb.replace("top", "side")
        result.append(f"({' '.join([verb, *args])})")
    return result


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
