"""Multi-stage search (paper §III-C, Algorithm 1): best-first tree search over symbolic actions whose
edges are costed by trajectory optimisation, with a refinement stage on the goal paths.

The search knows nothing about motion: the planner injects two callables.

* ``edge_costs(parent, operators) -> [EdgeCost]`` (stage 1) costs **all** children of one expanded node
  in one call (the planner: one geometric query + one batched DDP solve). Each answer is a path cost
  J_path with an opaque payload (e.g. the MotionRequest and TO result) and the world/robot state after
  the action, or an infeasibility with its reason (the child is pruned).
* ``refine(path) -> RefineResult`` (stage 2, e.g. DDP-ADMM of every segment) accepts or rejects a goal
  path; a rejected path sends the search on to the next-best goal (the paper's fallback, which the
  authors' code never implemented, notes §3.5).

Node cost: g = parent.g + J_path + J_discrete, J_discrete added once, at the node whose action incurs
it: the action preference (``SearchConfig.action_costs`` by verb) plus, when the action is the first on
the path to touch its object, α^p·J_object with p = the number of distinct objects touched before it
(paper §III-B: Σ_p α^p J_object,p; the authors re-added the running sum at every node, notes §3.4).

Frontier key: ``(not goal_in_subtree, g, insertion order)``; ``goal_in_subtree`` comes from a bounded,
purely symbolic look-ahead memoised on states. ``order="original"`` uses ``(not goal_in_subtree, -g, …)``,
the authors' comparator (highest cost first within a class, notes §3.2). Children are generated in
operator-name order, so runs do not depend on hash randomisation. See docs/search.md.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import time
import typing
from collections import Counter
from enum import StrEnum
from typing import Any, Callable, Literal, Mapping, Sequence

from pyperplan.task import Operator, Task

from sydebo.config import build, setting, to_mapping, validate
from sydebo.symbolic.causal_graph import Pruning, causal_graph, decompose

Order = Literal["paper", "original"]
ORDERS = typing.get_args(Order)


class SearchStatus(StrEnum):
    """Why a search stopped."""

    SOLVED = "solved"  # n_solutions found, or fewer and the tree holds no more
    EXHAUSTED = "exhausted"  # no goal reachable (symbolic dead end or every path pruned)
    NODE_BUDGET = "node_budget"
    TIME_BUDGET = "time_budget"
    ALL_REFINEMENTS_FAILED = "all_refinements_failed"  # goals found, refinement rejected every one


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Search parameters (plain values, so a YAML mapping round-trips through ``from_dict``/``to_dict``).

    ``lookahead_depth``: actions the symbolic look-ahead explores below a node (the authors' 15).
    ``order``: ``"paper"`` (lowest g first) or ``"original"`` (the authors' highest g first).
    ``node_budget`` (expansions) / ``time_budget`` (s, checked between expansions): None = unlimited.
    ``alpha``, ``object_base_cost``, ``object_costs`` (per-object J_object overrides): the object-priority
    cost. ``action_costs``: preference cost per action verb, e.g. ``{"move-to-object-side": 50}``.
    ``n_solutions``: K best distinct action sequences. ``refine_all``: refine every solution (else only
    the first accepted one; the others keep their stage-1 results).
    """

    lookahead_depth: int = setting("non_negative", default=15)
    order: Order = "paper"
    node_budget: int | None = setting("positive", default=20_000)
    time_budget: float | None = setting("positive", default=3600.0)
    alpha: float = setting("positive", default=1.5)
    object_base_cost: float = setting("non_negative", default=10.0)
    object_costs: Mapping[str, float] = setting("non_negative_values", default_factory=dict)
    action_costs: Mapping[str, float] = setting("non_negative_values", default_factory=dict)
    n_solutions: int = setting("at_least_one", default=1)
    refine_all: bool = True

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> "SearchConfig":
        return build(cls, data, source)

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)

    def object_cost(self, name: str) -> float:
        return self.object_costs.get(name, self.object_base_cost)


def action_verb(name: str) -> str:
    """``"(grasp-top iiwa box_3)"`` -> ``"grasp-top"``."""
    return name[1:-1].split()[0]


def action_object(name: str) -> str | None:
    """The object an action manipulates: its argument after the robot (``box_3`` above), as in both
    domains (the authors' token 2); None for actions without one."""
    tokens = name[1:-1].split()
    return tokens[2] if len(tokens) > 2 else None


# ------------------------------------------------------------------------------------------------
# what the injected callables exchange with the search
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Node:
    """A search-tree node. ``state``: symbolic state; ``action``: the operator that led here (None at
    the root); ``action_cost``: J_path of the edge from the parent; ``discrete_cost``: this node's
    J_discrete; ``g``: cost from the root (including the cost carried into the root); ``payload``: the
    edge's data from ``edge_costs`` (opaque); ``world``: the continuous state after the action (opaque);
    ``touched``: objects the path has touched, in order (p of α^p); ``goal_in_subtree``: the look-ahead
    found a goal within its depth."""

    state: frozenset[str]
    parent: "Node | None" = None
    action: Operator | None = None
    depth: int = 0
    g: float = 0.0
    action_cost: float = 0.0
    discrete_cost: float = 0.0
    payload: Any = None
    world: Any = None
    touched: tuple[str, ...] = ()
    goal_in_subtree: bool = False

    def path(self) -> list["Node"]:
        """Root first, this node last."""
        nodes, node = [], self
        while node is not None:
            nodes.append(node)
            node = node.parent
        return nodes[::-1]

    def actions(self) -> list[str]:
        return [node.action.name for node in self.path()[1:]]


@dataclasses.dataclass(frozen=True)
class Root:
    """Where a search starts: the continuous state (``world``, opaque), the cost already spent (``g``)
    and the objects already touched (``touched``), e.g. carried over from the previous subtask."""

    world: Any = None
    g: float = 0.0
    touched: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class EdgeCost:
    """The cost function's answer for one child: J_path (``cost`` >= 0), ``payload`` and ``world`` (the
    state after the action), or, when ``reason`` is set, an infeasible edge (pruned)."""

    cost: float = math.inf
    payload: Any = None
    world: Any = None
    reason: str | None = None

    @classmethod
    def feasible(cls, cost: float, payload: Any = None, world: Any = None) -> "EdgeCost":
        return cls(float(cost), payload, world)

    @classmethod
    def infeasible(cls, reason: str, payload: Any = None) -> "EdgeCost":
        return cls(math.inf, payload, None, reason)

    def failure(self) -> str | None:
        """Why the edge is pruned (a non-finite cost counts as infeasible, as in the authors' code)."""
        if self.reason is not None:
            return self.reason
        return None if math.isfinite(self.cost) else f"non-finite path cost {self.cost}"


@dataclasses.dataclass(frozen=True)
class RefineResult:
    """Stage 2's answer for a goal path of n edges: ``feasible``; per edge the refined J_path
    (``edge_costs``) and ``payloads``; ``world``: the state after the refined path (None: the goal
    node's); ``reason`` when rejected."""

    feasible: bool
    edge_costs: Sequence[float] = ()
    payloads: Sequence[Any] = ()
    world: Any = None
    reason: str | None = None


EdgeCostFn = Callable[[Node, list[Operator]], Sequence[EdgeCost]]
RefineFn = Callable[[list[Node]], RefineResult]


# ------------------------------------------------------------------------------------------------
# results
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Solution:
    """A goal path. ``refinement``: stage 2's result (None when not refined); ``refined_cost``: the
    carried-in cost + Σ (refined J_path + J_discrete) over its edges."""

    goal: Node
    refinement: RefineResult | None = None
    refined_cost: float | None = None

    @property
    def search_cost(self) -> float:
        return self.goal.g

    @property
    def cost(self) -> float:
        return self.search_cost if self.refined_cost is None else self.refined_cost

    @property
    def path(self) -> list[Node]:
        return self.goal.path()

    @property
    def actions(self) -> list[str]:
        return self.goal.actions()

    @property
    def payloads(self) -> list[Any]:
        """One per edge: refined where refined, else stage 1's."""
        if self.refinement is not None:
            return list(self.refinement.payloads)
        return [node.payload for node in self.path[1:]]

    @property
    def final_world(self) -> Any:
        if self.refinement is not None and self.refinement.world is not None:
            return self.refinement.world
        return self.goal.world

    def next_root(self) -> Root:
        """The root of the next subtask's search: this solution's final state, cost and touched objects."""
        return Root(self.final_world, self.cost, self.goal.touched)

    def apply(self, state: frozenset[str]) -> frozenset[str]:
        """``state`` (e.g. the whole task's) after this solution's actions."""
        for node in self.path[1:]:
            state = node.action.apply(state)
        return state


@dataclasses.dataclass(frozen=True)
class PrunedEdge:
    """An infeasible child: its action, depth, reason and the cost function's payload (e.g. the
    query's Infeasibility details)."""

    action: str
    depth: int
    reason: str
    payload: Any = None


@dataclasses.dataclass(frozen=True)
class RefinementFailure:
    actions: tuple[str, ...]
    search_cost: float
    reason: str | None


@dataclasses.dataclass
class SearchStats:
    """Counters and timings (s) of one search. ``dead_ends``: children skipped without costing because
    the look-ahead proved no goal below them; ``children_costed``: children passed to ``edge_costs``
    (``largest_batch``: the most in one call)."""

    nodes_expanded: int = 0
    nodes_generated: int = 0
    dead_ends: int = 0
    edges_pruned: int = 0
    edge_cost_calls: int = 0
    children_costed: int = 0
    largest_batch: int = 0
    goals_found: int = 0
    refinement_calls: int = 0
    refinement_failures: int = 0
    lookahead_states: int = 0
    largest_frontier: int = 0
    time_total: float = 0.0
    time_edge_costs: float = 0.0
    time_refine: float = 0.0
    time_lookahead: float = 0.0


@dataclasses.dataclass
class SearchResult:
    """``solutions``: best first by stage-1 cost (kept when a budget stops the search). ``unmet_goals``:
    goals that no generated node (every edge feasible) achieved; ``unreachable_goals``: those that no
    state the symbolic look-ahead visited holds either (when exhausted: a symbolic dead end).
    ``pruned``: every infeasible edge with its reason; ``failed_refinements``: rejected goal paths."""

    status: SearchStatus
    solutions: list[Solution]
    goals: frozenset[str]
    unmet_goals: frozenset[str]
    unreachable_goals: frozenset[str]
    pruned: list[PrunedEdge]
    failed_refinements: list[RefinementFailure]
    stats: SearchStats

    @property
    def solved(self) -> bool:
        return self.status == SearchStatus.SOLVED

    @property
    def best(self) -> Solution | None:
        return self.solutions[0] if self.solutions else None

    def explain(self) -> str:
        """One paragraph on the outcome: what was found, or which subgoals failed and why."""
        if self.status == SearchStatus.SOLVED:
            best = self.solutions[0]
            return (f"solved: {len(self.solutions)} solution(s), best cost {best.cost:.6g} "
                    f"({len(best.actions)} actions)")
        parts = [{
            SearchStatus.EXHAUSTED: "no goal reachable",
            SearchStatus.NODE_BUDGET: f"node budget spent ({self.stats.nodes_expanded} expansions)",
            SearchStatus.TIME_BUDGET: f"time budget spent ({self.stats.time_total:.3g} s)",
            SearchStatus.ALL_REFINEMENTS_FAILED: f"refinement rejected all {len(self.failed_refinements)} goal paths",
        }[self.status]]
        if self.solutions:
            parts.append(f"{len(self.solutions)} solution(s) found before stopping")
        if self.status != SearchStatus.EXHAUSTED:
            if self.unmet_goals:
                parts.append(f"not reached so far: {sorted(self.unmet_goals)}")
        else:
            if self.unreachable_goals:
                parts.append(f"symbolic dead end: no action sequence reaches {sorted(self.unreachable_goals)}")
            pruned_goals = self.unmet_goals - self.unreachable_goals
            if pruned_goals and self.pruned:
                parts.append(f"{sorted(pruned_goals)} reachable symbolically, but {len(self.pruned)} edges were "
                             f"infeasible: {_summary(edge.reason for edge in self.pruned)}")
        if self.failed_refinements:
            reasons = (failure.reason or "no reason given" for failure in self.failed_refinements)
            parts.append(f"refinement failures: {_summary(reasons)}")
        return "; ".join(parts)


def _summary(reasons, shown: int = 3) -> str:
    counts = Counter(reasons)
    text = ", ".join(f"{reason} (x{n})" for reason, n in counts.most_common(shown))
    return text + (f", and {len(counts) - shown} other reasons" if len(counts) > shown else "")


# ------------------------------------------------------------------------------------------------
# look-ahead and frontier
# ------------------------------------------------------------------------------------------------
class Lookahead:
    """Symbolic goal distance within ``depth`` actions (depth-limited search through
    ``task.get_successor_states``), memoised on states.

    Per state the memo holds its horizon h, the largest number of actions within which no goal is
    reachable, and whether h is exact (a goal at h + 1 actions; a goal state has h = -1). h = inf means
    no goal at any depth (the subtree was searched to its leaves). A state seen with a smaller budget is
    searched again when a larger one is asked for. ``goal_facts_seen``: goal facts true in any visited
    state.
    """

    def __init__(self, task: Task, depth: int) -> None:
        self.task, self.depth = task, depth
        self.goal_facts_seen: set[str] = set()
        self._memo: dict[frozenset[str], tuple[float, bool]] = {}

    def __len__(self) -> int:
        return len(self._memo)

    def distance(self, state: frozenset[str]) -> tuple[float, bool]:
        """(horizon, exact) for a search of ``self.depth`` actions from ``state``."""
        return self._horizon(state, self.depth)

    def goal_within(self, state: frozenset[str]) -> bool:
        horizon, exact = self.distance(state)
        return exact and horizon + 1 <= self.depth

    def _horizon(self, state: frozenset[str], budget: int) -> tuple[float, bool]:
        known = self._memo.get(state)
        if known is not None and (known[1] or known[0] >= budget):
            return known
        self.goal_facts_seen |= state & self.task.goals
        if self.task.goal_reached(state):
            result = (-1, True)
        elif budget == 0:
            result = (0, False)
        else:
            children = [self._horizon(child, budget - 1) for _, child in self.task.get_successor_states(state)]
            found = [h for h, exact in children if exact and h + 1 <= budget - 1]
            if found:
                result = (1 + min(found), True)
            else:
                result = (1 + min((h for h, _ in children), default=math.inf), False)
        self._memo[state] = result
        return result


class Frontier:
    """Priority queue of nodes with the explicit key ``(not goal_in_subtree, ±g, insertion order)``:
    ``order="paper"`` pops the lowest g first, ``"original"`` the highest (the authors' comparator)."""

    def __init__(self, order: str = "paper") -> None:
        if order not in ORDERS:
            raise ValueError(f"order: {order!r}, expected one of {ORDERS}")
        self._sign = 1.0 if order == "paper" else -1.0
        self._heap: list[tuple[bool, float, int, Node]] = []
        self._insertions = itertools.count()

    def key(self, node: Node, insertion: int) -> tuple[bool, float, int]:
        return (not node.goal_in_subtree, self._sign * node.g, insertion)

    def push(self, node: Node) -> None:
        heapq.heappush(self._heap, (*self.key(node, next(self._insertions)), node))

    def pop(self) -> Node:
        return heapq.heappop(self._heap)[-1]

    def __len__(self) -> int:
        return len(self._heap)


# ------------------------------------------------------------------------------------------------
# the search
# ------------------------------------------------------------------------------------------------
def search_subtask(
    task: Task,
    root: Root,
    edge_costs: EdgeCostFn,
    refine: RefineFn | None = None,
    config: SearchConfig | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SearchResult:
    """Run the multi-stage search on ``task`` (a causal-graph subtask, or the whole task for the
    monolithic baseline) from ``root``. ``refine=None`` skips stage 2. ``clock`` (seconds) drives the
    time budget and the timings. Never raises for search outcomes; ValueError only when a callable
    breaks its contract (wrong number of answers, a negative cost)."""
    return _Search(task, edge_costs, refine, config or SearchConfig(), clock).run(root)


class _Search:
    def __init__(self, task, edge_costs, refine, config: SearchConfig, clock) -> None:
        self.task, self.edge_costs, self.refine, self.config, self.clock = task, edge_costs, refine, config, clock
        self.frontier = Frontier(config.order)
        self.lookahead = Lookahead(task, config.lookahead_depth)
        self.stats = SearchStats()
        self.solutions: list[Solution] = []
        self.pruned: list[PrunedEdge] = []
        self.failed_refinements: list[RefinementFailure] = []
        self.goal_facts_reached: set[str] = set()
        self.started = 0.0

    def run(self, root: Root) -> SearchResult:
        self.started = self.clock()
        state = frozenset(self.task.initial_state)
        self._push(Node(state, world=root.world, g=root.g, touched=tuple(root.touched),
                        goal_in_subtree=self._goal_within(state)))
        status = None
        while status is None:
            status = self._step()
        self.stats.time_total = self.clock() - self.started
        self.stats.lookahead_states = len(self.lookahead)
        goals = frozenset(self.task.goals)
        unmet = goals - self.goal_facts_reached
        return SearchResult(status, self.solutions, goals, frozenset(unmet),
                            frozenset(unmet - self.lookahead.goal_facts_seen),
                            self.pruned, self.failed_refinements, self.stats)

    def _step(self) -> SearchStatus | None:
        """Pop one node and handle it; a status once the search is over."""
        if not self.frontier:
            if self.solutions:
                return SearchStatus.SOLVED
            return SearchStatus.ALL_REFINEMENTS_FAILED if self.failed_refinements else SearchStatus.EXHAUSTED
        budget = self.config.time_budget
        if budget is not None and self.clock() - self.started >= budget:
            return SearchStatus.TIME_BUDGET
        node = self.frontier.pop()
        if self.task.goal_reached(node.state):
            self._accept_goal(node)
            return SearchStatus.SOLVED if len(self.solutions) == self.config.n_solutions else None
        if self.config.node_budget is not None and self.stats.nodes_expanded >= self.config.node_budget:
            return SearchStatus.NODE_BUDGET
        self._expand(node)
        return None

    def _push(self, node: Node) -> None:
        self.goal_facts_reached |= node.state & self.task.goals
        self.frontier.push(node)
        self.stats.largest_frontier = max(self.stats.largest_frontier, len(self.frontier))

    def _goal_within(self, state: frozenset[str]) -> bool:
        started = self.clock()
        within = self.lookahead.goal_within(state)
        self.stats.time_lookahead += self.clock() - started
        return within

    def _expand(self, node: Node) -> None:
        """Cost every child that can still reach a goal in one ``edge_costs`` call; push the feasible ones."""
        self.stats.nodes_expanded += 1
        started = self.clock()
        children = []
        for op, state in sorted(self.task.get_successor_states(node.state), key=lambda pair: pair[0].name):
            horizon, _ = self.lookahead.distance(state)
            if horizon == math.inf:
                self.stats.dead_ends += 1
            else:
                children.append((op, state))
        self.stats.time_lookahead += self.clock() - started
        if not children:
            return
        started = self.clock()
        answers = list(self.edge_costs(node, [op for op, _ in children]))
        self.stats.time_edge_costs += self.clock() - started
        if len(answers) != len(children):
            raise ValueError(f"edge_costs returned {len(answers)} answers for {len(children)} children")
        self.stats.edge_cost_calls += 1
        self.stats.children_costed += len(children)
        self.stats.largest_batch = max(self.stats.largest_batch, len(children))
        for (op, state), answer in zip(children, answers):
            reason = answer.failure()
            if reason is not None:
                self.pruned.append(PrunedEdge(op.name, node.depth + 1, reason, answer.payload))
                self.stats.edges_pruned += 1
                continue
            if answer.cost < 0:
                raise ValueError(f"edge_costs gave {op.name} a negative cost {answer.cost}")
            self._push(self._child(node, op, state, answer))
            self.stats.nodes_generated += 1

    def _child(self, parent: Node, op: Operator, state: frozenset[str], answer: EdgeCost) -> Node:
        discrete, touched = self._discrete_cost(op.name, parent.touched)
        return Node(state, parent, op, parent.depth + 1, parent.g + answer.cost + discrete, answer.cost,
                    discrete, answer.payload, answer.world, touched, self._goal_within(state))

    def _discrete_cost(self, action: str, touched: tuple[str, ...]) -> tuple[float, tuple[str, ...]]:
        """J_discrete of the node reached by ``action`` and the touched objects after it."""
        cost = self.config.action_costs.get(action_verb(action), 0.0)
        obj = action_object(action)
        if obj is not None and obj not in touched:
            cost += self.config.alpha ** len(touched) * self.config.object_cost(obj)
            touched = touched + (obj,)
        return cost, touched

    def _accept_goal(self, goal: Node) -> None:
        """Refine the goal path (stage 2) if asked to; keep it unless refinement rejects it."""
        self.stats.goals_found += 1
        path = goal.path()
        wants_refinement = self.refine is not None and (self.config.refine_all or not self.solutions)
        if not wants_refinement or len(path) == 1:
            self.solutions.append(Solution(goal))
            return
        started = self.clock()
        result = self.refine(path)
        self.stats.time_refine += self.clock() - started
        self.stats.refinement_calls += 1
        if not result.feasible:
            self.stats.refinement_failures += 1
            self.failed_refinements.append(RefinementFailure(tuple(goal.actions()), goal.g, result.reason))
            return
        edges = path[1:]
        if len(result.edge_costs) != len(edges) or len(result.payloads) != len(edges):
            raise ValueError(f"refine returned {len(result.edge_costs)} costs and {len(result.payloads)} "
                             f"payloads for a path of {len(edges)} edges")
        refined = path[0].g + sum(cost + node.discrete_cost for cost, node in zip(result.edge_costs, edges))
        self.solutions.append(Solution(goal, result, refined))


# ------------------------------------------------------------------------------------------------
# chaining subtasks
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ChainPlan:
    """A whole-task plan: one solution per subtask, in order. ``cost``: the total (g carried over from
    subtask to subtask); ``state``: the full symbolic state at the end; ``root``: where a further
    search would start."""

    subtasks: tuple[Task, ...]
    solutions: tuple[Solution, ...]
    cost: float
    state: frozenset[str]
    root: Root

    @property
    def actions(self) -> list[str]:
        return [action for solution in self.solutions for action in solution.actions]


@dataclasses.dataclass
class ChainResult:
    """``plans``: the K best whole-task plans, best first. ``searches``: every subtask search run, in
    order, as (subtask, result). ``failure``: the first search that found nothing (None if none did)."""

    status: SearchStatus
    plans: list[ChainPlan]
    searches: list[tuple[Task, SearchResult]]
    failure: tuple[Task, SearchResult] | None

    @property
    def best(self) -> ChainPlan | None:
        return self.plans[0] if self.plans else None


def search_chain(
    task: Task,
    root: Root,
    edge_costs: EdgeCostFn,
    refine: RefineFn | None = None,
    config: SearchConfig | None = None,
    prune: Pruning = Pruning(),
    clock: Callable[[], float] = time.perf_counter,
    on_solution: Callable[[Task, Solution], None] | None = None,
) -> ChainResult:
    """Solve ``task`` subtask by subtask: decompose, search the first subtask, continue from each of
    its solutions (symbolic state, world payload, g and touched objects carried over), re-decompose
    (the authors' ``plan_iterative``). With ``n_solutions = K`` every subtask search asks for K
    solutions and the K cheapest combinations are kept (exact, at up to K^subtasks searches; a branch
    whose prefix already costs more than the K-th complete plan is cut). Budgets apply per search.
    ``on_solution(subtask, solution)`` is called before the chain continues from a solution (with
    ``n_solutions = 1``: the plan's subtasks as each is solved, in order)."""
    config = config or SearchConfig()
    graph = causal_graph(task)
    searches: list[tuple[Task, SearchResult]] = []
    failures: list[tuple[Task, SearchResult]] = []

    def plans_from(state: frozenset[str], start: Root, done: tuple) -> list[ChainPlan]:
        subtasks = decompose(task, state, prune, graph)
        if not subtasks:
            if not task.goal_reached(state):
                return []  # goals left that no component holds: cannot happen for a decomposable task
            return [ChainPlan(tuple(s for s, _ in done), tuple(sol for _, sol in done), start.g, state, start)]
        subtask = subtasks[0]
        result = search_subtask(subtask, start, edge_costs, refine, config, clock)
        searches.append((subtask, result))
        if not result.solutions:
            failures.append((subtask, result))
        plans: list[ChainPlan] = []
        for solution in result.solutions:
            if len(plans) >= config.n_solutions and solution.cost >= plans[config.n_solutions - 1].cost:
                break  # costs never decrease along a chain
            if on_solution is not None:
                on_solution(subtask, solution)
            plans += plans_from(solution.apply(state), solution.next_root(), done + ((subtask, solution),))
            plans = sorted(plans, key=lambda plan: plan.cost)[: config.n_solutions]
        return plans

    plans = plans_from(frozenset(task.initial_state), root, ())
    failure = failures[0] if failures else None
    if plans:
        status = SearchStatus.SOLVED
    else:
        status = failure[1].status if failure else SearchStatus.EXHAUSTED
    return ChainResult(status, plans, searches, failure)
