"""Whole-task plans: pyperplan on the paper's tasks, and Fast Downward on generated PDDL."""

from __future__ import annotations

import pytest
from pyperplan.heuristics.lm_cut import LmCutHeuristic
from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import astar_search, greedy_best_first_search

from symbolic_helpers import replay
from sydebo.scenes import generate_clutter_scene, generate_conveyor_scene, load_scene
from sydebo.symbolic import decompose, problem_from_scene


def verb(name: str) -> str:
    return name.strip("()").split()[0]


def obj(name: str) -> str:
    return name.strip("()").split()[2]


def first_grasp(names: list[str], box: str) -> int:
    return next(i for i, name in enumerate(names) if verb(name).startswith("grasp") and obj(name) == box)


def check_clutter_plan(names: list[str]) -> None:
    assert len(names) == 24
    grasps = [obj(n) for n in names if verb(n).startswith("grasp")]
    assert sorted(grasps) == [f"box_{i}" for i in range(6)]  # 6 grasps, each box once
    at = {box: first_grasp(names, box) for box in grasps}
    assert at["box_3"] < at["box_1"] < at["box_0"] and at["box_3"] < at["box_2"] < at["box_0"]
    assert at["box_4"] < at["box_5"]


@pytest.mark.parametrize("search", ["gbfs-hff", "astar-lmcut"])
def test_clutter_plan_has_24_actions_6_grasps_in_order(clutter_task, search):
    if search == "gbfs-hff":
        plan = greedy_best_first_search(clutter_task, hFFHeuristic(clutter_task))
    else:
        plan = astar_search(clutter_task, LmCutHeuristic(clutter_task))  # optimal: 24 is the minimum
    names = [op.name for op in plan]
    check_clutter_plan(names)
    assert clutter_task.goal_reached(replay(clutter_task, names))


def test_conveyor_plan_throws_twice_and_pushes_once(conveyor_task):
    plan = astar_search(conveyor_task, LmCutHeuristic(conveyor_task))
    names = [op.name for op in plan]
    assert len(names) == 32  # as the authors' executed plan (notes §7.2)
    throws = [n for n in names if verb(n) == "throw"]
    assert sorted(throws) == ["(throw iiwa box_0 bin_3)", "(throw iiwa box_7 bin_3)"]
    assert [n for n in names if verb(n) == "push"] == ["(push iiwa box_4 bin_0)"]
    assert names.index("(move-to-push iiwa box_4 bin_0 belt)") == names.index("(push iiwa box_4 bin_0)") - 1
    assert conveyor_task.goal_reached(replay(conveyor_task, names))


def test_move_to_push_takes_the_robot_out_of_ready(conveyor_task):
    # The authors' move-to-push left ready-to-move true; here no other move can start until the push.
    clear_box_3 = ["(move-to-object-top iiwa box_3 belt)", "(grasp-top iiwa box_3)",
                   "(move-to-bin iiwa box_3 bin_0)", "(release iiwa box_3 bin_0)"]
    names = clear_box_3 + ["(move-to-push iiwa box_4 bin_0 belt)"]
    state = replay(conveyor_task, names)
    assert "(ready-to-move iiwa)" not in state and "(free iiwa)" in state
    applicable = sorted(op.name for op, _ in conveyor_task.get_successor_states(state))
    assert applicable == ["(push iiwa box_4 bin_0)"]
    after = replay(conveyor_task, names + applicable)
    assert {"(ready-to-move iiwa)", "(in box_4 bin_0)"} <= after


def test_every_delete_effect_is_a_precondition(clutter_task, conveyor_task):
    for task in (clutter_task, conveyor_task):
        for op in task.operators:
            assert op.del_effects <= op.preconditions, op.name


def fast_downward_plan(problem, tmp_path, fast_downward, alias):
    domain, task_file = tmp_path / "domain.pddl", tmp_path / "problem.pddl"
    domain.write_text(problem.domain_text)
    task_file.write_text(problem.problem_text)
    return fast_downward(domain, task_file, tmp_path, alias)


@pytest.mark.parametrize("scene", ["clutter", "conveyor"])
def test_fast_downward_solves_the_generated_paper_problems(scene, tmp_path, fast_downward):
    problem = problem_from_scene(load_scene(scene))
    names = fast_downward_plan(problem, tmp_path, fast_downward, "seq-opt-lmcut")
    task = problem.load()
    assert task.goal_reached(replay(task, names))  # a valid plan for our grounding too
    if scene == "clutter":
        check_clutter_plan(names)  # the optimum agrees with pyperplan's
    else:
        assert len(names) == 32


@pytest.mark.parametrize(
    "scene",
    [generate_clutter_scene(20, seed=3, group_size=3), generate_conveyor_scene(12, seed=5, group_size=2)],
    ids=lambda scene: scene.name,
)
def test_fast_downward_solves_generated_scenes(scene, tmp_path, fast_downward):
    problem = problem_from_scene(scene)
    names = fast_downward_plan(problem, tmp_path, fast_downward, "lama-first")
    task = problem.load()
    assert task.goal_reached(replay(task, names))
    # Every goal box and every box in its way is grasped; nothing else is.
    grasped = {obj(n) for n in names if verb(n).startswith("grasp")}
    assert grasped == set().union(*(s.objects for s in decompose(task)))
