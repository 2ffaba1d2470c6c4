"""Causal graph and decomposition: the paper's subtasks, pruning, ordering, re-decomposition."""

from __future__ import annotations

import itertools

import networkx as nx
import pytest
from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import breadth_first_search, greedy_best_first_search
from pyperplan.task import Task

from symbolic_helpers import PDDL_DIR
from sydebo.scenes import Box, Robot, Scene, Table, generate_clutter_scene
from sydebo.symbolic import (
    Pruning,
    Subtask,
    causal_graph,
    decompose,
    load_task,
    plan_by_decomposition,
    problem_from_scene,
)


def box_sets(subtasks):
    return [set(s.objects) for s in subtasks]


def indices(subtasks):
    return [{int(name.split("_")[1]) for name in s.objects} for s in subtasks]


def hand_written(name):
    return load_task(PDDL_DIR / name / "domain.pddl", PDDL_DIR / name / "problem.pddl")


@pytest.mark.parametrize("source", ["scene", "hand-written"])
def test_clutter_gives_the_papers_two_subtasks(source, clutter_task):
    task = clutter_task if source == "scene" else hand_written("clutter")
    subtasks = decompose(task)
    assert indices(subtasks) == [{0, 1, 2, 3}, {4, 5}]
    assert [s.goals for s in subtasks] == [{"(on box_0 table_1)"}, {"(on box_5 table_1)"}]
    left_out = {f"box_{i}" for i in range(6, 11)}
    assert all(not (s.objects & left_out) for s in subtasks)
    # Subtasks only carry the operators of their own boxes.
    for subtask in subtasks:
        moved = {op.name.strip("()").split()[2] for op in subtask.operators}
        assert moved == subtask.objects


@pytest.mark.parametrize("source", ["scene", "hand-written"])
def test_conveyor_gives_the_papers_seven_subtasks(source, conveyor_task):
    task = conveyor_task if source == "scene" else hand_written("conveyor")
    assert indices(decompose(task)) == [{0}, {1, 2}, {3, 4}, {5}, {6}, {7}, {8}]


def test_fig4_gives_two_components(fig4_task):
    subtasks = decompose(fig4_task)
    assert box_sets(subtasks) == [{"a", "b"}, {"c"}]
    assert [s.goals for s in subtasks] == [{"(on a goal)"}, {"(on c goal)"}]


def test_pruning_is_by_predicate_not_by_name(fig4_task):
    # The robot is called x here: the hub facts are found by predicate.
    graph = causal_graph(fig4_task)
    state = fig4_task.initial_state
    facts_left = set().union(*graph.components(state))
    assert "(free x)" not in facts_left and "(ready-to-move x)" not in facts_left
    assert "(unobstructed a b)" in facts_left  # false, so it stays and links a and b
    assert "(unobstructed a c)" not in facts_left  # true, pruned
    # Without hub pruning the robot's facts tie everything into one component.
    assert box_sets(decompose(fig4_task, prune=Pruning(always=frozenset()))) == [{"a", "b", "c"}]
    # Without pruning the true obstruction facts, the grasps tie all boxes together as well.
    assert box_sets(decompose(fig4_task, prune=Pruning(when_true=frozenset()))) == [{"a", "b", "c"}]


def naive_edges(task: Task) -> set[tuple[str, str]]:
    """The causal graph by its definition, looping over fact pairs (the authors' way; test oracle)."""
    edges = set()
    for u, v in itertools.permutations(task.facts, 2):
        for op in task.operators:
            effects = op.add_effects | op.del_effects
            if v in effects and (u in op.preconditions or u in effects):
                edges.add((u, v))
                break
    return edges


def test_indexed_graph_matches_the_definition(fig4_task):
    graph = causal_graph(fig4_task)
    expected = naive_edges(fig4_task)
    assert {(u, v) for u, v, _ in graph.edges()} == expected
    as_networkx = graph.to_networkx()
    assert set(as_networkx.edges) == expected
    for fact in fig4_task.facts:
        assert graph.successors(fact) == {v for u, v in expected if u == fact}
    edge = as_networkx["(unobstructed a b)"]["(moved-to-object-top x a)"]
    assert edge["operators"] == {"(move-to-object-top x a start)"}


def test_components_match_networkx_on_the_pruned_graph(clutter_task):
    graph = causal_graph(clutter_task)
    state = clutter_task.initial_state
    pruning = Pruning()
    full = graph.to_networkx()
    pruned = full.subgraph(f for f in full if not pruning.prunes(f, state))
    expected = {frozenset(c) for c in nx.weakly_connected_components(pruned)}
    assert set(graph.components(state, pruning)) == expected


def test_subtask_is_a_searchable_pyperplan_task(clutter_task):
    first = decompose(clutter_task)[0]
    assert isinstance(first, Task) and isinstance(first, Subtask)
    assert first.full_state == clutter_task.initial_state
    assert first.initial_state == clutter_task.initial_state & first.facts
    assert set(first.operators) <= set(clutter_task.operators)
    for search in (breadth_first_search, lambda task: greedy_best_first_search(task, hFFHeuristic(task))):
        plan = search(first)
        assert plan is not None and len(plan) == 16  # box_3, box_1, box_2, box_0: four actions each
        state = first.full_state  # the subtask's plan runs on the whole task's state
        for op in plan:
            state = op.apply(state)
        assert first.goal_reached(state)
        assert state - first.facts == first.full_state - first.facts  # nothing outside it changed


def test_only_unmet_goals_make_subtasks(clutter_task):
    state = (clutter_task.initial_state - {"(on box_5 table_0)"}) | {"(on box_5 table_1)"}
    assert indices(decompose(clutter_task, state)) == [{0, 1, 2, 3}]


def shared_blocker_scene() -> Scene:
    """Two red boxes side by side with one black box in front of both."""
    z = 0.7 + 0.085
    boxes = (
        Box("box_0", "red", (0.06, 0.06, 0.17), (0.6, 0.0, z)),
        Box("box_1", "red", (0.06, 0.06, 0.17), (0.6, 0.1, z)),
        Box("box_2", "black", (0.065, 0.055, 0.17), (0.5, 0.05, z)),
    )
    tables = (
        Table(name="table_0", role="init", centre=(0.6, 0.0), size=(0.6, 0.6), top_z=0.7),
        Table(name="table_1", role="goal", centre=(0.0, 0.6), size=(0.6, 0.6), top_z=0.7),
        Table(name="table_2", role="free", centre=(0.0, -0.6), size=(0.6, 0.6), top_z=0.7),
    )
    return Scene("shared", Robot(position=(-0.2, 0.0, 0.7)), boxes, {"red": ("table_1",), "black": ()}, tables=tables)


def test_re_decomposition_splits_cleared_components():
    problem = problem_from_scene(shared_blocker_scene())
    assert problem.obstructions == {("box_0", "box_2"), ("box_1", "box_2")}
    task = problem.load()
    (together,) = decompose(task)
    assert together.objects == {"box_0", "box_1", "box_2"}
    # Take the blocker away (the first four actions of a plan), then decompose again.
    names = ["(move-to-object-top iiwa box_2 table_0)", "(grasp-top iiwa box_2)",
             "(move-to-free-table iiwa box_2 table_2)", "(release iiwa box_2 table_2)"]
    ops = {op.name: op for op in task.operators}
    state = task.initial_state
    for name in names:
        state = ops[name].apply(state)
    assert box_sets(decompose(task, state)) == [{"box_0"}, {"box_1"}]


def test_plan_by_decomposition_solves_one_subtask_at_a_time(clutter_task):
    plan = plan_by_decomposition(clutter_task, breadth_first_search)
    assert len(plan) == 24
    state = clutter_task.initial_state
    for op in plan:
        assert op.applicable(state)
        state = op.apply(state)
    assert clutter_task.goal_reached(state)


def test_subtasks_are_ranked_by_box_number_not_by_text():
    # Twelve decoupled red boxes: text order would put box_10 and box_11 right after box_1.
    task = problem_from_scene(generate_clutter_scene(12, seed=0, group_size=1)).load()
    subtasks = decompose(task)
    assert [sorted(s.objects) for s in subtasks] == [[f"box_{i}"] for i in range(12)]
    assert [s.rank()[0] for s in subtasks] == sorted(s.rank()[0] for s in subtasks)
    assert subtasks[0].name.endswith("subtask-0")
