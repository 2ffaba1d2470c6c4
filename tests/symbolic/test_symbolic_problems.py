"""Scene -> PDDL problem: domains, goals from the sorting rules, obstruction facts from geometry."""

from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from symbolic_helpers import PDDL_DIR
from sydebo.scenes import LARGE_BOX_SIZE, generate_conveyor_scene, load_scene
from sydebo.symbolic import (
    ProblemGenerationError,
    arrival_order,
    destinations,
    load_task,
    obstructions,
    problem_from_scene,
    sorting_domain,
)

# The authors' conveyor goals (notes §1.3).
AUTHORS_CONVEYOR_GOALS = {
    "box_0": "bin_3", "box_1": "bin_1", "box_2": "bin_1", "box_3": "bin_0", "box_4": "bin_0",
    "box_5": "bin_2", "box_6": "bin_2", "box_7": "bin_3", "box_8": "bin_1",
}


@pytest.mark.parametrize("name", ["clutter", "conveyor"])
def test_checked_in_domains_are_the_current_renderings(name):
    problem = problem_from_scene(load_scene(name))
    assert (PDDL_DIR / name / "domain.pddl").read_text() == problem.domain_text
    assert problem.domain_file.read_text() == problem.domain_text
    assert problem.problem_file.read_text() == problem.problem_text
    assert problem.domain_file == problem_from_scene(load_scene(name)).domain_file  # one file per content


def test_fig4_domain_is_the_sorting_domain_for_three_boxes():
    rendered = sorting_domain([("a", "red_box"), ("b", "black_box"), ("c", "red_box")])
    assert (PDDL_DIR / "fig4" / "domain.pddl").read_text() == rendered


def test_clutter_goals_come_from_the_colour_rule():
    problem = problem_from_scene(load_scene("clutter"))
    assert problem.goals == ("(on box_0 table_1)", "(on box_5 table_1)")


def test_conveyor_goals_reproduce_the_authors():
    scene = load_scene("conveyor")
    assert destinations(scene) == AUTHORS_CONVEYOR_GOALS
    # Red boxes have no explicit target: the round robin over (bin_3, bin_0) in arrival order gives
    # the authors' bins, and the large red box is pushed into the only reachable red bin.
    assert all(scene.box(b).target is None for b in ("box_0", "box_3", "box_4", "box_7"))
    assert [box.name for box in arrival_order(scene)] == [f"box_{i}" for i in range(9)]


def test_round_robin_alternates_and_pushed_boxes_skip_far_bins():
    scene = generate_conveyor_scene(8, seed=0, group_size=1)  # red, black, red, black, ...
    goals = destinations(scene)
    assert [goals[f"box_{i}"] for i in range(0, 8, 2)] == ["bin_3", "bin_0", "bin_3", "bin_0"]
    assert [goals[f"box_{i}"] for i in range(1, 8, 2)] == ["bin_1", "bin_2", "bin_1", "bin_2"]
    big = replace(scene, boxes=tuple(
        replace(b, size=LARGE_BOX_SIZE, position=(*b.position[:2], scene.belt.top_z + 0.1)) if b.name == "box_0" else b
        for b in scene.boxes))
    assert destinations(big)["box_0"] == "bin_0"


def test_init_holds_every_unobstructed_pair_but_the_computed_obstructions(clutter_task):
    scene = load_scene("clutter")
    blocked = obstructions(scene)
    names = [box.name for box in scene.boxes]
    expected = {f"(unobstructed {a} {b})" for a, b in itertools.product(names, names) if (a, b) not in blocked}
    in_init = {fact for fact in clutter_task.initial_state if fact.startswith("(unobstructed")}
    assert in_init == expected
    assert {"(free iiwa)", "(ready-to-move iiwa)"} <= clutter_task.initial_state
    assert all(f"(on {n} table_0)" in clutter_task.initial_state for n in names)


def test_problem_text_names_its_obstructions():
    problem = problem_from_scene(load_scene("conveyor"))
    assert "; Obstructed (from geometry): box_1 by box_2, box_4 by box_3." in problem.problem_text
    task = load_task(problem.domain_file, problem.problem_text)
    assert task.goals == {f"(in {box} {bin_})" for box, bin_ in AUTHORS_CONVEYOR_GOALS.items()}


def test_large_box_in_clutter_cannot_be_sorted():
    scene = load_scene("clutter")
    box_6 = scene.box("box_6")
    big = replace(box_6, size=(0.12, 0.12, 0.17))
    scene = replace(scene, boxes=tuple(big if b.name == "box_6" else b for b in scene.boxes))
    with pytest.raises(ProblemGenerationError, match="box_6 .* does not fit the open gripper"):
        problem_from_scene(scene)


def test_pushed_box_needs_a_reachable_bin():
    scene = load_scene("conveyor")
    scene = replace(scene, sorting={**scene.sorting, "red": ("bin_3",)})
    with pytest.raises(ProblemGenerationError, match="box_4 must be pushed, but no red destination is reachable"):
        problem_from_scene(scene)
