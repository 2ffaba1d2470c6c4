"""Causal-graph task decomposition (paper Sec. III-A).

The causal graph of a grounded task has one vertex per fact and, as in Helmert's definition (and the
authors' code, notes §2), an edge u -> v when some operator has u as a precondition and v as an effect,
or has both u and v as effects (u not a precondition). Pruning removes the robot's hub facts (``free``,
``ready-to-move``: every action touches them) and every ``unobstructed`` fact that is true in the
current state; the weakly connected components that still hold unmet goals are independent subtasks.
False ``unobstructed`` facts are what keep an obstructed box and its obstructers together: ``(unobstructed
a b)`` is a precondition of the move to a and an effect of the grasp of b.

The graph is stored as indexes fact -> operators (as precondition, as effect), built in one pass over
the operators; components come from a union-find over each operator's unpruned facts, so neither step
looks at pairs of facts. (An operator with at least one unpruned effect connects all its unpruned facts:
every precondition reaches each effect, and effects reach each other.)

Subtasks are ordered by the smallest box in their goals, by name with numbers read as numbers
(``box_2`` before ``box_10``), then by their goal facts. Re-decompose after solving one: the boxes it
cleared make more ``unobstructed`` facts true, which can split the remaining components further
(:func:`plan_by_decomposition` does this loop).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, Sequence

import networkx as nx
from pyperplan.task import Operator, Task

from sydebo.symbolic.errors import SymbolicError
from sydebo.symbolic.naming import natural_key


def fact_predicate(fact: str) -> str:
    """``"(on box_0 table_1)"`` -> ``"on"``."""
    return fact[1:-1].split(maxsplit=1)[0]


def fact_arguments(fact: str) -> list[str]:
    """``"(on box_0 table_1)"`` -> ``["box_0", "table_1"]``."""
    return fact[1:-1].split()[1:]


@dataclass(frozen=True)
class Pruning:
    """Which facts leave the causal graph before it is split, by predicate name (any arguments, so no
    robot or object name is built in). ``always``: hub facts; ``when_true``: pruned only where true in
    the state being decomposed."""

    always: frozenset[str] = frozenset({"free", "ready-to-move"})
    when_true: frozenset[str] = frozenset({"unobstructed"})

    def prunes(self, fact: str, state: frozenset[str]) -> bool:
        predicate = fact_predicate(fact)
        return predicate in self.always or (predicate in self.when_true and fact in state)


class CausalGraph:
    """The causal graph of ``task`` as indexes over its operators (see the module docstring).

    ``with_precondition[f]`` / ``with_effect[f]``: indices into ``task.operators`` of the operators that
    have fact f as a precondition / as an add or delete effect.
    """

    def __init__(self, task: Task) -> None:
        self.task = task
        self.operators: list[Operator] = list(task.operators)
        self.with_precondition: dict[str, list[int]] = defaultdict(list)
        self.with_effect: dict[str, list[int]] = defaultdict(list)
        for index, op in enumerate(self.operators):
            for fact in op.preconditions:
                self.with_precondition[fact].append(index)
            for fact in op.add_effects | op.del_effects:
                self.with_effect[fact].append(index)

    @staticmethod
    def effects(op: Operator) -> frozenset[str]:
        return op.add_effects | op.del_effects

    def successors(self, fact: str) -> set[str]:
        """Facts v with an edge fact -> v."""
        result: set[str] = set()
        for index in self.with_precondition.get(fact, ()):
            result |= self.effects(self.operators[index])
        for index in self.with_effect.get(fact, ()):
            op = self.operators[index]
            if fact not in op.preconditions:
                result |= self.effects(op)
        result.discard(fact)
        return result

    def edges(self) -> Iterator[tuple[str, str, str]]:
        """Every (u, v, operator name) that makes an edge u -> v; an edge may come from several operators."""
        for op in self.operators:
            effects = self.effects(op)
            for u in op.preconditions | effects:
                for v in effects:
                    if u != v:
                        yield u, v, op.name

    def to_networkx(self) -> nx.DiGraph:
        """The graph as a networkx DiGraph whose edges carry the set of operator names in ``operators``
        (for inspection and drawing; quadratic in an operator's effects, so for small tasks)."""
        graph = nx.DiGraph()
        graph.add_nodes_from(self.task.facts)
        for u, v, name in self.edges():
            if graph.has_edge(u, v):
                graph[u][v]["operators"].add(name)
            else:
                graph.add_edge(u, v, operators={name})
        return graph

    def components(self, state: Iterable[str], pruning: Pruning = Pruning()) -> list[frozenset[str]]:
        """Weakly connected components of the pruned graph, as fact sets (pruned facts are in none)."""
        state = frozenset(state)
        kept = {fact for fact in self.task.facts if not pruning.prunes(fact, state)}
        parent = {fact: fact for fact in kept}

        def root(fact: str) -> str:
            while parent[fact] != fact:
                parent[fact] = parent[parent[fact]]
                fact = parent[fact]
            return fact

        for op in self.operators:
            if not any(fact in kept for fact in self.effects(op)):
                continue
            facts = [fact for fact in op.preconditions | self.effects(op) if fact in kept]
            first = root(facts[0])
            for fact in facts[1:]:
                parent[root(fact)] = first
        groups: dict[str, set[str]] = defaultdict(set)
        for fact in kept:
            groups[root(fact)].add(fact)
        return [frozenset(group) for group in groups.values()]

    def operators_into(self, facts: Iterable[str]) -> list[Operator]:
        """Operators with an effect among ``facts`` (the in-edges of that vertex set), in task order."""
        indices = sorted({index for fact in facts for index in self.with_effect.get(fact, ())})
        return [self.operators[index] for index in indices]


def causal_graph(task: Task) -> CausalGraph:
    """Build the causal graph of a grounded task."""
    return CausalGraph(task)


class Subtask(Task):
    """An independent part of a task: a pyperplan :class:`~pyperplan.task.Task` (search it directly,
    heuristics included) with the component's unmet ``goals`` and the operators that act on the
    component. ``facts`` are those its operators and goals mention; ``initial_state`` is the current
    state restricted to them (no operator reads or writes any other fact, so a plan for the subtask
    applies unchanged to ``full_state``, the whole current state). ``objects``: the boxes involved;
    ``component``: the causal-graph component's facts."""

    def __init__(
        self,
        name: str,
        goals: frozenset[str],
        operators: Sequence[Operator],
        full_state: frozenset[str],
        objects: frozenset[str],
        component: frozenset[str],
    ) -> None:
        facts = set(goals).union(*(op.preconditions | op.add_effects | op.del_effects for op in operators))
        super().__init__(name, facts, full_state & facts, goals, list(operators))
        self.full_state = full_state
        self.objects = objects
        self.component = component

    def rank(self) -> tuple:
        """The ordering key: (smallest goal box by natural name order, the sorted goal facts)."""
        goal_boxes = [arg for fact in self.goals for arg in fact_arguments(fact) if arg in self.objects]
        first = min((natural_key(box) for box in goal_boxes), default=())
        return (first, tuple(sorted(self.goals)))

    def __repr__(self) -> str:
        return f"<Subtask {self.name}: objects {sorted(self.objects, key=natural_key)}, goals {sorted(self.goals)}>"


def _boxes_of(task: Task) -> frozenset[str] | None:
    return getattr(task, "boxes", None)


def decompose(
    task: Task,
    state: Iterable[str] | None = None,
    prune: Pruning = Pruning(),
    graph: CausalGraph | None = None,
) -> list[Subtask]:
    """Split ``task`` at ``state`` (default: its initial state) into independent subtasks, ordered by
    :meth:`Subtask.rank`. Components without unmet goals are dropped. ``objects`` are the boxes named
    in a component's facts (all objects if the task does not know which are boxes). Pass ``graph`` to
    reuse a graph across calls on the same task."""
    state = frozenset(task.initial_state if state is None else state)
    graph = graph or causal_graph(task)
    boxes = _boxes_of(task)
    subtasks = []
    for component in graph.components(state, prune):
        goals = frozenset(fact for fact in task.goals if fact in component and fact not in state)
        if not goals:
            continue
        named = {arg for fact in component for arg in fact_arguments(fact)}
        objects = frozenset(named if boxes is None else named & boxes)
        subtasks.append(Subtask("", goals, graph.operators_into(component), state, objects, component))
    subtasks.sort(key=Subtask.rank)
    for number, subtask in enumerate(subtasks):
        subtask.name = f"{task.name}-subtask-{number}"
    return subtasks


Search = Callable[[Task], "list[Operator] | None"]


def plan_by_decomposition(task: Task, search: Search, prune: Pruning = Pruning()) -> list[Operator]:
    """Solve ``task`` one subtask at a time: decompose, search the first subtask, apply its plan,
    re-decompose from the state reached (the authors' ``plan_iterative``). ``search`` maps a task to
    a plan (list of operators) or None, e.g. ``pyperplan.search.breadth_first_search``."""
    graph = causal_graph(task)
    state = frozenset(task.initial_state)
    plan: list[Operator] = []
    while subtasks := decompose(task, state, prune, graph):
        first = subtasks[0]
        found = search(first)
        if found is None:
            raise SymbolicError(f"no plan for {first!r}")
        unmet_before = task.goals - state
        for op in found:
            state = op.apply(state)
        if not (task.goals - state) < unmet_before:
            raise SymbolicError(f"solving {first!r} made no progress on the task's goals")
        plan.extend(found)
    if not task.goal_reached(state):
        raise SymbolicError(f"goals {sorted(task.goals - state)} are left but no component holds them")
    return plan
