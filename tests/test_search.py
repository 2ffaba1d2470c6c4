"""The multi-stage search (sydebo.search) against brute-force enumeration of every symbolic plan, with
a synthetic path-dependent edge cost; refinement fallback, cost terms, frontier order, budgets, dead
ends, subtask chaining; and one run on the clutter subtask with the real geometric query."""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import os
import random
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
import torch
import yaml
from pyperplan.task import Task

from sydebo.errors import ConfigError
from sydebo.search import (
    EdgeCost,
    Frontier,
    Node,
    RefineResult,
    Root,
    SearchConfig,
    SearchStatus,
    search_chain,
    search_subtask,
)
from sydebo.symbolic import decompose, load_task, problem_from_scene
from sydebo.scenes import load_scene

ROOT = Path(__file__).resolve().parents[1]
PDDL = ROOT / "data" / "pddl"

# Non-default discrete costs so that both terms matter in the comparisons.
CONFIG = SearchConfig(lookahead_depth=16, alpha=1.5, object_base_cost=3.0, object_costs={"b": 7.0, "box_2": 9.0},
                      action_costs={"move-to-object-side": 2.5, "grasp-side": 0.5})


# ------------------------------------------------------------------------------------------------
# the synthetic cost model and the brute-force oracle
# ------------------------------------------------------------------------------------------------
def synthetic_edge(prefix: tuple[str, ...], action: str) -> float | None:
    """A deterministic cost that depends on the whole path so far; None = infeasible (some moves)."""
    digest = zlib.crc32(("|".join(prefix) + "#" + action).encode())
    if action.startswith("(move-to-object") and digest % 13 == 0:
        return None
    return 1.0 + (digest % 997) / 100.0


def synthetic_edge_costs(parent: Node, operators) -> list[EdgeCost]:
    """The world payload is the action prefix, so the cost model also checks that it is carried."""
    prefix = parent.world
    answers = []
    for op in operators:
        cost = synthetic_edge(prefix, op.name)
        if cost is None:
            answers.append(EdgeCost.infeasible(f"synthetic IK failure for {op.name}"))
        else:
            answers.append(EdgeCost.feasible(cost, payload=("edge", op.name), world=prefix + (op.name,)))
    return answers


def hand_discrete(actions, config: SearchConfig, touched=()) -> list[float]:
    """J_discrete per node, written out independently of the module: preference by verb, plus
    alpha**p * base for the first action on each object (p = objects touched before)."""
    touched, costs = list(touched), []
    for action in actions:
        verb, _robot, obj, *_ = action[1:-1].split()
        cost = config.action_costs.get(verb, 0.0)
        if obj not in touched:
            cost += config.alpha ** len(touched) * config.object_costs.get(obj, config.object_base_cost)
            touched.append(obj)
        costs.append(cost)
    return costs


def symbolic_plans(task: Task, state=None):
    """Every operator sequence from ``state`` that ends at its first goal state."""
    def walk(state, prefix):
        if task.goal_reached(state):
            yield prefix
            return
        for op, child in task.get_successor_states(state):
            yield from walk(child, prefix + [op.name])
    yield from walk(frozenset(task.initial_state if state is None else state), [])


def plan_cost(actions, config, prefix=(), touched=(), g0=0.0) -> float | None:
    """Total cost of a plan under the synthetic model (None if an edge is infeasible)."""
    total, prefix = g0, tuple(prefix)
    for action, discrete in zip(actions, hand_discrete(actions, config, touched)):
        cost = synthetic_edge(prefix, action)
        if cost is None:
            return None
        total += cost + discrete
        prefix += (action,)
    return total


def ranked_plans(task, config=CONFIG):
    costed = [(plan_cost(plan, config), plan) for plan in symbolic_plans(task)]
    return sorted((c, p) for c, p in costed if c is not None)


@pytest.fixture(scope="module")
def fig4():
    return load_task(PDDL / "fig4" / "domain.pddl", PDDL / "fig4" / "problem.pddl")


@pytest.fixture(scope="module")
def clutter_subtask():
    """The clutter scene's first subtask: box_0 behind box_1 and box_2, both behind box_3."""
    task = problem_from_scene(load_scene("clutter")).load()
    subtask = decompose(task)[0]
    assert subtask.objects == {"box_0", "box_1", "box_2", "box_3"}
    return subtask


@pytest.fixture(params=["fig4", "clutter_subtask"])
def small_task(request):
    return request.getfixturevalue(request.param)


def search(task, **overrides):
    config = dataclasses.replace(CONFIG, **overrides)
    return search_subtask(task, Root(world=()), synthetic_edge_costs, config=config)


# ------------------------------------------------------------------------------------------------
# optimality and K best
# ------------------------------------------------------------------------------------------------
def test_brute_force_has_meaningful_alternatives(small_task):
    all_plans = list(symbolic_plans(small_task))
    ranked = ranked_plans(small_task)
    assert len(all_plans) == {12: 24, 16: 32}[len(all_plans[0])]
    assert 5 <= len(ranked) < len(all_plans)  # some plans lose an edge to infeasibility
    costs = [c for c, _ in ranked[:7]]
    assert len(set(costs)) == len(costs)  # no ties among the best: the order below is well defined


def test_search_returns_the_cheapest_plan(small_task):
    (best_cost, best_plan), *_ = ranked_plans(small_task)
    result = search(small_task)
    assert result.status == SearchStatus.SOLVED and result.solved
    assert result.best.actions == best_plan
    assert result.best.cost == pytest.approx(best_cost, rel=1e-12)
    assert result.best.final_world == tuple(best_plan)  # world payloads were chained along the path


def test_k_solutions_are_the_k_cheapest_distinct_plans(small_task):
    ranked = ranked_plans(small_task)[:6]
    result = search(small_task, n_solutions=6)
    assert result.status == SearchStatus.SOLVED
    assert [s.actions for s in result.solutions] == [plan for _, plan in ranked]
    assert [s.cost for s in result.solutions] == pytest.approx([c for c, _ in ranked], rel=1e-12)


def test_asking_for_more_solutions_than_exist_returns_all_of_them(fig4):
    ranked = ranked_plans(fig4)
    result = search(fig4, n_solutions=len(ranked) + 5)
    assert result.status == SearchStatus.SOLVED
    assert [s.actions for s in result.solutions] == [plan for _, plan in ranked]


# ------------------------------------------------------------------------------------------------
# stage 2: refinement and the fallback
# ------------------------------------------------------------------------------------------------
class Refiner:
    """Rejects the paths in ``reject`` (all when None); accepts others with every edge at half cost."""

    def __init__(self, reject=None):
        self.reject, self.calls = reject, []

    def __call__(self, path):
        actions = [node.action.name for node in path[1:]]
        self.calls.append(actions)
        if self.reject is None or actions in self.reject:
            return RefineResult(False, reason="ADMM residuals above tolerance")
        return RefineResult(True, [node.action_cost / 2 for node in path[1:]],
                            [("refined", a) for a in actions], world=("refined",) + tuple(actions))


def test_rejected_refinement_falls_back_to_the_next_best_goal(clutter_subtask):
    ranked = ranked_plans(clutter_subtask)
    refiner = Refiner(reject=[ranked[0][1]])
    result = search_subtask(clutter_subtask, Root(()), synthetic_edge_costs, refiner, CONFIG)
    assert result.status == SearchStatus.SOLVED
    assert refiner.calls == [ranked[0][1], ranked[1][1]]
    assert result.stats.refinement_calls == 2 and result.stats.refinement_failures == 1
    assert [f.actions for f in result.failed_refinements] == [tuple(ranked[0][1])]
    solution = result.best
    assert solution.actions == ranked[1][1]
    assert solution.search_cost == pytest.approx(ranked[1][0])
    # refined cost = sum of refined edge costs + the discrete costs, once per node
    edges = [synthetic_edge(tuple(solution.actions[:i]), a) for i, a in enumerate(solution.actions)]
    discrete = hand_discrete(solution.actions, CONFIG)
    assert solution.refined_cost == pytest.approx(sum(edges) / 2 + sum(discrete))
    assert solution.payloads == [("refined", a) for a in solution.actions]
    assert solution.next_root().world == ("refined",) + tuple(solution.actions)


def test_every_refinement_failing_is_reported(fig4):
    refiner = Refiner(reject=None)
    result = search_subtask(fig4, Root(()), synthetic_edge_costs, refiner, CONFIG)
    assert result.status == SearchStatus.ALL_REFINEMENTS_FAILED and not result.solutions
    assert refiner.calls == [plan for _, plan in ranked_plans(fig4)]  # every goal, best first
    assert "ADMM residuals above tolerance" in result.explain()


def test_refine_only_the_best_of_k(fig4):
    ranked = ranked_plans(fig4)
    refiner = Refiner(reject=[ranked[0][1]])
    config = dataclasses.replace(CONFIG, n_solutions=3, refine_all=False)
    result = search_subtask(fig4, Root(()), synthetic_edge_costs, refiner, config)
    assert [s.actions for s in result.solutions] == [plan for _, plan in ranked[1:4]]
    assert [s.refinement is not None for s in result.solutions] == [True, False, False]
    assert result.stats.refinement_calls == 2


# ------------------------------------------------------------------------------------------------
# cost terms, by hand
# ------------------------------------------------------------------------------------------------
def test_discrete_and_object_priority_costs_counted_once_per_node(fig4):
    config = SearchConfig(alpha=2.0, object_base_cost=10.0, object_costs={"c": 100.0},
                          action_costs={"move-to-object-side": 7.0}, n_solutions=100)
    unit = lambda parent, ops: [EdgeCost.feasible(1.0) for _ in ops]  # noqa: E731
    result = search_subtask(fig4, Root(g=5.0), unit, config=config)
    plan = ["(move-to-object-top x b start)", "(grasp-top x b)", "(move-to-free-table x b aside)",
            "(release x b aside)", "(move-to-object-side x a start)", "(grasp-side x a)",
            "(move-to-goal-table x a goal)", "(release x a goal)", "(move-to-object-top x c start)",
            "(grasp-top x c)", "(move-to-goal-table x c goal)", "(release x c goal)"]
    (solution,) = [s for s in result.solutions if s.actions == plan]
    nodes = solution.path[1:]
    # b first: 2^0 * 10; a second, side: 7 + 2^1 * 10; c third: 2^2 * 100; nothing else
    assert [n.discrete_cost for n in nodes] == [10, 0, 0, 0, 27, 0, 0, 0, 400, 0, 0, 0]
    assert [n.g for n in nodes][:5] == [16, 17, 18, 19, 47]
    assert solution.cost == 5 + 12 + 10 + 27 + 400
    assert nodes[-1].touched == ("b", "a", "c")
    assert len(result.solutions) == 24  # every plan, all feasible
    # a root that has already touched an object shifts every exponent by one
    shifted = search_subtask(fig4, Root(touched=("z",)), unit, config=config)
    (solution,) = [s for s in shifted.solutions if s.actions == plan]
    assert solution.cost == 12 + 20 + (7 + 40) + 800


# ------------------------------------------------------------------------------------------------
# frontier order
# ------------------------------------------------------------------------------------------------
class AuthorsNode:
    """Replica of the authors' comparator (notes §3.2): goal-subtree nodes first; within a class,
    a < b when cost(a) >= cost(b)."""

    def __init__(self, g, goal_count):
        self.g, self.goal_count = g, goal_count

    def __lt__(self, other):
        if (self.goal_count > 0) != (other.goal_count > 0):
            return self.goal_count > 0
        return self.g >= other.g


def pop_all(frontier):
    return [frontier.pop() for _ in range(len(frontier))]


@pytest.mark.parametrize("order, expected", [("original", [9, 7, 5, 3, 1]), ("paper", [1, 3, 5, 7, 9])])
def test_frontier_order_within_a_class(order, expected):
    frontier = Frontier(order)
    for g in (5, 1, 9, 3, 7):
        frontier.push(Node(frozenset(), g=g))
    frontier.push(Node(frozenset(), g=100, goal_in_subtree=True))
    assert [n.g for n in pop_all(frontier)] == [100] + expected


def test_original_order_matches_the_authors_comparator():
    rng = random.Random(7)
    items = [(rng.uniform(0, 50), rng.random() < 0.4) for _ in range(200)]
    heap = []
    for g, goal in items:
        heapq.heappush(heap, AuthorsNode(g, int(goal)))
    authors = [heapq.heappop(heap).g for _ in range(len(items))]
    frontier = Frontier("original")
    for g, goal in items:
        frontier.push(Node(frozenset(), g=g, goal_in_subtree=goal))
    assert [n.g for n in pop_all(frontier)] == authors


def test_original_order_searches_depth_first(fig4):
    result = search(fig4, order="original")
    best_cost = ranked_plans(fig4)[0][0]
    assert result.status == SearchStatus.SOLVED
    assert result.stats.nodes_expanded == len(result.best.actions)  # straight down one path
    assert result.best.cost > best_cost


# ------------------------------------------------------------------------------------------------
# batching, child order, look-ahead
# ------------------------------------------------------------------------------------------------
def test_each_expansion_costs_all_children_in_one_call_in_name_order(clutter_subtask):
    calls = []

    def recording(parent, operators):
        calls.append((parent, [op.name for op in operators]))
        return synthetic_edge_costs(parent, operators)

    result = search_subtask(clutter_subtask, Root(()), recording, config=dataclasses.replace(CONFIG, n_solutions=4))
    assert len(calls) == result.stats.nodes_expanded == result.stats.edge_cost_calls
    assert sum(len(names) for _, names in calls) == result.stats.children_costed
    for parent, names in calls:
        applicable = sorted(op.name for op, _ in clutter_subtask.get_successor_states(parent.state))
        assert names == applicable  # every child (none is a dead end here), sorted by name
    assert result.stats.nodes_generated + result.stats.edges_pruned == result.stats.children_costed


def test_runs_do_not_depend_on_hash_randomisation():
    script = (
        "from sydebo.search import *; from sydebo.symbolic import load_task; import tests.test_search as t;"
        "task = load_task(t.PDDL / 'fig4' / 'domain.pddl', t.PDDL / 'fig4' / 'problem.pddl');"
        "calls = [];"
        "f = lambda parent, ops: calls.append([o.name for o in ops]) or t.synthetic_edge_costs(parent, ops);"
        "r = search_subtask(task, Root(()), f, config=SearchConfig(lookahead_depth=4, n_solutions=3));"
        "print(calls, [s.actions for s in r.solutions])"
    )
    outputs = {subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True,
                              cwd=ROOT, env={**os.environ, "PYTHONHASHSEED": seed}).stdout
               for seed in ("1", "2")}
    assert len(outputs) == 1


def goal_distance(task, state, limit):
    frontier, seen = [frozenset(state)], set()
    for distance in range(limit + 1):
        if any(task.goal_reached(s) for s in frontier):
            return distance
        frontier = list({child for s in frontier for _, child in task.get_successor_states(s)} - seen)
        seen.update(frontier)
    return None


@pytest.mark.parametrize("depth", [0, 3, 6])
def test_lookahead_marks_nodes_with_a_goal_within_its_depth(fig4, depth):
    parents = []

    def recording(parent, operators):
        parents.append(parent)
        return synthetic_edge_costs(parent, operators)

    result = search_subtask(fig4, Root(()), recording, config=SearchConfig(lookahead_depth=depth, n_solutions=3))
    assert result.status == SearchStatus.SOLVED
    nodes = parents + [n for s in result.solutions for n in s.path]
    assert any(n.goal_in_subtree for n in nodes) and (depth == 0 or any(not n.goal_in_subtree for n in nodes))
    for node in nodes:
        assert node.goal_in_subtree == (goal_distance(fig4, node.state, depth) is not None)


# ------------------------------------------------------------------------------------------------
# budgets and dead ends
# ------------------------------------------------------------------------------------------------
def test_node_budget_stops_the_search(clutter_subtask):
    result = search(clutter_subtask, node_budget=5)
    assert result.status == SearchStatus.NODE_BUDGET and not result.solutions
    assert result.stats.nodes_expanded == 5
    assert "node budget" in result.explain()


def test_time_budget_stops_the_search(clutter_subtask):
    ticks = itertools.count()
    config = dataclasses.replace(CONFIG, time_budget=30.0)
    result = search_subtask(clutter_subtask, Root(()), synthetic_edge_costs, config=config,
                            clock=lambda: float(next(ticks)))
    assert result.status == SearchStatus.TIME_BUDGET and not result.solutions
    assert 0 < result.stats.nodes_expanded < 30
    assert result.stats.time_total >= 30


def test_budget_keeps_the_solutions_found_so_far(fig4):
    full = search(fig4, n_solutions=50)
    budget = full.stats.nodes_expanded - 1
    result = search(fig4, n_solutions=50, node_budget=budget)
    assert result.status == SearchStatus.NODE_BUDGET
    assert 0 < len(result.solutions) < len(full.solutions)
    assert [s.actions for s in result.solutions] == [s.actions for s in full.solutions[: len(result.solutions)]]


def without_operators(task: Task, names) -> Task:
    operators = [op for op in task.operators if op.name not in names]
    return Task(task.name, task.facts, task.initial_state, task.goals, operators)


def test_symbolic_dead_end_names_the_unreachable_subgoal(fig4):
    """Without a way to grasp b, a (behind b) can never be reached; c can."""
    task = without_operators(fig4, {"(grasp-top x b)", "(grasp-side x b)"})
    result = search(task)
    assert result.status == SearchStatus.EXHAUSTED and not result.solutions
    assert result.unreachable_goals == {"(on a goal)"}
    assert result.stats.edge_cost_calls == 0  # every child is a proven dead end: nothing is costed
    assert result.stats.dead_ends == 4
    text = result.explain()
    assert "symbolic dead end" in text and "(on a goal)" in text and "(on c goal)" not in text


def test_infeasible_motions_name_the_failed_subgoal_and_the_reason(fig4):
    def no_b(parent, operators):
        answers = synthetic_edge_costs(parent, operators)
        return [EdgeCost.infeasible(f"no IK solution for {op.name}") if " b " in op.name else answer
                for op, answer in zip(operators, answers)]

    result = search_subtask(fig4, Root(()), no_b, config=CONFIG)
    assert result.status == SearchStatus.EXHAUSTED
    assert result.unmet_goals == {"(on a goal)"} and not result.unreachable_goals
    assert result.pruned and all(" b " in edge.action for edge in result.pruned if "synthetic" not in edge.reason)
    text = result.explain()
    assert "(on a goal)" in text and "no IK solution for (move-to-object" in text


def test_a_broken_cost_function_is_reported(fig4):
    with pytest.raises(ValueError, match="answers"):
        search_subtask(fig4, Root(()), lambda parent, ops: [], config=CONFIG)


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
def test_config_round_trips_through_yaml():
    text = yaml.safe_dump(CONFIG.to_dict())
    assert SearchConfig.from_dict(yaml.safe_load(text)) == CONFIG
    with pytest.raises(ConfigError, match=r"depth: unknown key \['depth'\]"):
        SearchConfig.from_dict({"depth": 3})
    for bad in ({"order": "cheapest"}, {"n_solutions": 0}, {"node_budget": 0}, {"action_costs": {"grasp-top": -1}}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            SearchConfig(**bad)


# ------------------------------------------------------------------------------------------------
# chaining subtasks
# ------------------------------------------------------------------------------------------------
def decomposed_plans(task):
    """Every whole-task plan made of one plan per subtask (re-decomposing after each), with its cost
    under the synthetic model, cost and touched objects carried along."""
    def walk(state, prefix):
        subtasks = decompose(task, state)
        if not subtasks:
            yield prefix
            return
        for plan in symbolic_plans(subtasks[0], subtasks[0].initial_state):
            after = state
            for name in plan:
                (op,) = [o for o in subtasks[0].operators if o.name == name]
                after = op.apply(after)
            yield from walk(after, prefix + plan)
    costed = [(plan_cost(plan, CONFIG), plan) for plan in walk(frozenset(task.initial_state), [])]
    return sorted((c, p) for c, p in costed if c is not None)


def test_chain_carries_state_cost_and_objects_and_finds_the_k_best(fig4):
    expected = decomposed_plans(fig4)[:3]
    config = dataclasses.replace(CONFIG, n_solutions=3)
    result = search_chain(fig4, Root(()), synthetic_edge_costs, config=config)
    assert result.status == SearchStatus.SOLVED
    assert [p.actions for p in result.plans] == [plan for _, plan in expected]
    assert [p.cost for p in result.plans] == pytest.approx([c for c, _ in expected])
    best = result.best
    assert [sorted(s.goals) for s in best.subtasks] == [["(on a goal)"], ["(on c goal)"]]
    first, second = best.solutions
    assert second.path[0].world == first.final_world and second.path[0].g == first.cost
    assert best.root.world == tuple(best.actions) and fig4.goal_reached(best.state)


def test_chain_reports_the_failing_subtask(fig4):
    task = without_operators(fig4, {"(grasp-top x b)", "(grasp-side x b)"})
    result = search_chain(task, Root(()), synthetic_edge_costs, config=CONFIG)
    assert result.status == SearchStatus.EXHAUSTED and not result.plans
    subtask, failed = result.failure
    assert subtask.goals == {"(on a goal)"} and failed.unreachable_goals == {"(on a goal)"}


# ------------------------------------------------------------------------------------------------
# the real clutter subtask with the geometric query
# ------------------------------------------------------------------------------------------------
def joint_path_length(request) -> float:
    """Straight-line joint-space length of a request's segments (a stand-in for the DDP cost)."""
    return float(sum(torch.linalg.norm(s.goal_q - s.start_q) for s in request.segments))


def test_clutter_subtask_with_the_geometric_query(robot, clutter_subtask):
    from sydebo.query import GeometricQuery

    query = GeometricQuery(load_scene("clutter"), robot)

    def edge_costs(parent, operators):
        world, robot_state = parent.world
        requests = query.expand(world, robot_state, [op.name for op in operators])
        return [EdgeCost.feasible(joint_path_length(r), r, (r.world, r.robot)) if r.feasible
                else EdgeCost.infeasible(str(r.failure), r.failure) for r in requests]

    config = SearchConfig(n_solutions=2, action_costs={"move-to-object-side": 0.5})
    result = search_subtask(clutter_subtask, Root(query.initial_state()), edge_costs, config=config)
    assert result.status == SearchStatus.SOLVED, result.explain()
    first, second = result.solutions
    assert first.cost <= second.cost
    # they bifurcate (the paper's Fig. 6) where box_1 and box_2 are cleared: in their order or in a grasp
    # choice; which is cheaper depends on the IK solutions behind the stand-in cost
    differ = [i for i, (a, b) in enumerate(zip(first.actions, second.actions)) if a != b]
    assert differ and all(4 <= i < 12 for i in differ), (first.actions, second.actions)
    for solution in result.solutions:
        actions = solution.actions
        assert len(actions) == 16
        assert actions[:4] == ["(move-to-object-top iiwa box_3 table_0)", "(grasp-top iiwa box_3)",
                               "(move-to-free-table iiwa box_3 table_2)", "(release iiwa box_3 table_2)"]
        # box_0 last, from the side: its top grasp is out of reach (docs/query.md)
        assert actions[12:14] == ["(move-to-object-side iiwa box_0 table_0)", "(grasp-side iiwa box_0)"]
        assert actions[-1] == "(release iiwa box_0 table_1)"
        # each motion starts where the previous one ended, and g is the sum of the edge costs + J_discrete
        path = solution.path
        for parent, node in zip(path, path[1:]):
            assert torch.equal(node.payload.segments[0].start_q, parent.world[1].q)
        edges = [joint_path_length(n.payload) for n in path[1:]]
        assert solution.cost == pytest.approx(sum(edges) + sum(hand_discrete(actions, config)))
    (top_box_0, *_) = [e for e in result.pruned if e.action == "(move-to-object-top iiwa box_0 table_0)"]
    assert "no IK solution" in top_box_0.reason and top_box_0.payload.waypoint == "pre-grasp"
