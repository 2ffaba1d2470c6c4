"""The entry point: `plan(scene)` -> `Plan`. Builds the query and the two stages, runs the search over
the causal-graph subtasks (or the whole task), and assembles the solutions into plans."""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

from ..config import check_value
from ..errors import ConfigError
from ..query import GeometricQuery, QueryConfig, default_query_config, load_query_config
from ..robot import RobotModel, load_robot
from ..scenes import Scene, scene_to_dict
from ..search import Root, SearchResult, Solution, search_chain, search_subtask
from ..symbolic import problem_from_scene
from ..symbolic.errors import SymbolicError
from ..threads import on_library_threads
from .assembly import solution_segments
from .avoidance import Geometries
from .config import PlannerConfig, resolve_to_modes
from .results import Plan, ProgressFn, Telemetry
from .stage1 import edge_costs
from .stage2 import Refinement, refine_path

# The search statistics summed over every search of a plan.
SEARCH_STATS = ("nodes_expanded", "nodes_generated", "edges_pruned", "dead_ends", "goals_found", "refinement_calls",
                "refinement_failures", "lookahead_states")


@on_library_threads
def plan(scene: Scene, n_solutions: int = 1, decompose: bool = True, seed: int = 0,
         config: PlannerConfig | None = None, robot: RobotModel | None = None,
         progress: ProgressFn | None = None) -> "Plan | list[Plan]":
    """Plan ``scene``'s task (`sydebo.planner`). Returns a `Plan`, or the ``n_solutions`` best `Plan`s (best
    first) when ``n_solutions > 1``. ``decompose=False`` searches the whole task at once (the scalability
    baseline). ``seed`` seeds the IK restarts (the only randomness). ``progress(kind, data)`` is called on
    every search event (``search_start``, ``expand``, ``refine``) and, when one plan is asked for, as each
    subtask is solved (``subtask_solved``, with its segments: `ProgressFn`).

    A task that cannot be solved gives a `Plan` without segments whose ``status`` says why the search
    stopped and whose `explain()` names the failing subtask, its goals and the reasons (IK, TO status,
    symbolic dead end, budget). Symbolic errors of the scene's problem (e.g. a goal no action achieves)
    give ``status == "symbolic_error"``. A task with nothing to do (every goal holds at the start, or no
    box has a destination) gives a solved `Plan` without actions, cost 0, whose report says so.
    Arguments of the wrong type or range raise `sydebo.errors.ConfigError`.
    """
    _check_arguments(scene, n_solutions, decompose, seed, config)
    config = config or PlannerConfig()
    robot = robot or load_robot(scene.robot.model)
    started = time.perf_counter()
    to_modes = {f"stage{k}": resolve_to_modes(robot, k) for k in ((1, 2) if config.refine else (1,))}
    metadata = {"to_modes": to_modes, "decompose": decompose, "n_solutions": n_solutions,
                "stand_in_modes": {stage: sorted(m for m, t in modes.items() if m != t) for stage, modes in to_modes.items()}}
    common = dict(scene=scene.name, config=config.to_dict(), scene_data=scene_to_dict(scene), seed=seed)
    try:
        task = problem_from_scene(scene).load()
    except SymbolicError as error:
        report = f"the scene's symbolic problem cannot be solved: {error}"
        return _without_actions(common, metadata, "symbolic_error", report, [], {},
                                {"total": time.perf_counter() - started}, n_solutions)
    if task.goals <= task.initial_state:
        why = "every goal holds at the start" if task.goals else "no box has a destination under the sorting rule"
        return _without_actions(common, metadata, "solved", f"nothing to do: {why}", [], {},
                                {"total": time.perf_counter() - started}, n_solutions, cost=0.0, search_cost=0.0)

    telemetry = Telemetry(progress, started=started)
    query = make_query(scene, robot, config, seed)
    assembled = SubtaskSegments(query, telemetry)
    searches, candidates, status = _search(task, query, config, n_solutions, decompose, telemetry, assembled)
    stats = dict(telemetry.counts)
    for key in SEARCH_STATS:
        stats[key] = sum(getattr(r.stats, key) for _, r in searches)
    stats["searches"] = len(searches)
    stats["to_calls"] = stats["stage1_ddp_calls"] + stats["stage2_admm_calls"]
    timings = {**telemetry.times, "lookahead": sum(r.stats.time_lookahead for _, r in searches),
               "search": sum(r.stats.time_total for _, r in searches), "total": time.perf_counter() - started}
    common["search_events"] = telemetry.events
    if not candidates:
        return _unsolved(searches, status, common, metadata, stats, timings, n_solutions)
    results = {id(t): r for t, r in searches}
    plans = [_assemble(subtasks, solutions, cost, results, assembled, config, common, metadata, stats, timings)
             for subtasks, solutions, cost in candidates]
    return plans if n_solutions > 1 else plans[0]


def _check_arguments(scene, n_solutions, decompose, seed, config) -> None:
    if not isinstance(scene, Scene):
        raise ConfigError(key="scene", expected="a sydebo.scenes.Scene", got=type(scene).__name__)
    check_value("n_solutions", n_solutions, int, "at_least_one")
    check_value("decompose", decompose, bool)
    check_value("seed", seed, int, "seed")
    if config is not None and not isinstance(config, PlannerConfig):
        raise ConfigError(key="config", expected="a PlannerConfig or None", got=type(config).__name__)


def query_settings(scene: Scene, config: PlannerConfig, seed: int = 0) -> QueryConfig:
    """The query settings ``plan`` uses for ``scene``: the config's query file (or the scenario's built-in
    one) with the config's discretisation and the IK seed; a bad file raises `QueryConfigError`."""
    query_config = load_query_config(config.query) if config.query else default_query_config(scene.scenario)
    overrides = {k: v for k, v in (("dt", config.dt), ("knots_per_segment", config.knots_per_segment)) if v is not None}
    timing = dataclasses.replace(query_config.timing, **overrides)
    return dataclasses.replace(query_config, timing=timing, ik=dataclasses.replace(query_config.ik, seed=seed))


def make_query(scene: Scene, robot: RobotModel, config: PlannerConfig, seed: int) -> GeometricQuery:
    """The geometric query of ``scene`` with `query_settings`."""
    return GeometricQuery(scene, robot, query_settings(scene, config, seed))


def _search(task, query: GeometricQuery, config: PlannerConfig, n_solutions: int, decompose: bool,
            telemetry: Telemetry, assembled: "SubtaskSegments"):
    """The searches run ([(subtask, result)]), the candidate plans [(subtasks, solutions, cost)] and the
    overall status."""
    robot = query.robot
    geometries = Geometries(query)
    collision = (config.collision, geometries) if config.collision is not None else None
    costs = functools.partial(edge_costs, query=query, modes=resolve_to_modes(robot, 1), options=config.ddp,
                              telemetry=telemetry, collision=collision)
    refine = None
    if config.refine:
        stage2 = Refinement.for_query(query, config, geometries)
        refine = functools.partial(refine_path, stage2=stage2, telemetry=telemetry)
    search_config = dataclasses.replace(config.search, n_solutions=n_solutions)
    root = Root(query.initial_state())
    # one plan asked for: each subtask's solution is final as soon as it is found, so it is reported then
    solved = assembled.report if n_solutions == 1 and telemetry.progress is not None else None
    if decompose:
        chain = search_chain(task, root, costs, refine, search_config, on_solution=solved)
        return chain.searches, [(p.subtasks, p.solutions, p.cost) for p in chain.plans], str(chain.status)
    result = search_subtask(task, root, costs, refine, search_config)
    if solved is not None and result.solutions:
        solved(task, result.solutions[0])
    candidates = [((task,), (solution,), solution.cost) for solution in result.solutions]
    return [(task, result)], candidates, "solved" if result.solutions else str(result.status)


def _assemble(subtasks, solutions, cost, results, assembled: "SubtaskSegments", config: PlannerConfig, common,
              metadata, stats, timings) -> Plan:
    """One candidate's solutions (one per subtask, in order) as a `Plan`: one segment per action."""
    segments, gripper = [], assembled.query.config.gripper.open_width
    for k, solution in enumerate(solutions):
        part, gripper = assembled.of(solution, k, gripper)
        segments += part
    search_cost = sum(s.search_cost - s.path[0].g for s in solutions)
    entries = [_subtask_entry(t, results.get(id(t)), s) for t, s in zip(subtasks, solutions)]
    report = (f"solved: {len(segments)} actions in {len(subtasks)} subtask(s), total cost {cost:.6g}"
              f" ({'refined' if config.refine else 'stage 1 only'})")
    return Plan(segments=segments, metadata=metadata, timings=timings, status="solved", cost=cost,
                search_cost=search_cost, subtasks=entries, stats=stats, report=report, **common)


class SubtaskSegments:
    """The segments of each subtask solution, assembled once (`solution_segments`) and shared: by the
    ``subtask_solved`` reports, as each subtask is solved, and by the plans put together at the end, so
    the plan holds the very segments that were reported."""

    def __init__(self, query: GeometricQuery, telemetry: Telemetry):
        self.query, self.telemetry = query, telemetry
        self._assembled: dict[tuple[int, int, float], tuple[list, float]] = {}
        self._reported_gripper = query.config.gripper.open_width
        self._reported = 0

    def of(self, solution: Solution, subtask: int, gripper_start: float) -> tuple[list, float]:
        """The segments of ``solution`` as subtask ``subtask`` of a plan, and the finger opening after it."""
        key = (id(solution), subtask, gripper_start)
        if key not in self._assembled:
            self._assembled[key] = solution_segments(solution, subtask, gripper_start, self.query)
        return self._assembled[key]

    def report(self, task, solution: Solution) -> None:
        """`search_chain`'s ``on_solution`` when one plan is asked for (each subtask's solution is then
        final): emits ``subtask_solved`` with the subtask's segments."""
        segments, self._reported_gripper = self.of(solution, self._reported, self._reported_gripper)
        self.telemetry.emit("subtask_solved", segments=segments, subtask=self._reported, actions=solution.actions,
                            cost=solution.cost)
        self._reported += 1


def _subtask_entry(task, result: SearchResult | None, solution: Solution | None) -> dict[str, Any]:
    objects = getattr(task, "objects", None) or getattr(task, "boxes", ())
    entry = {"name": task.name, "objects": sorted(objects), "goals": sorted(task.goals)}
    if solution is not None:
        entry.update(actions=solution.actions, cost=solution.cost, search_cost=solution.search_cost,
                     refined=solution.refinement is not None)
    if result is not None:
        entry.update(status=str(result.status), explain=result.explain(),
                     nodes_expanded=result.stats.nodes_expanded, time=result.stats.time_total)
    return entry


def _unsolved(searches, status, common, metadata, stats, timings, n_solutions):
    """The failed plan of a search that found no candidate: the first subtask without a solution."""
    failed_task, failed_result = next(((t, r) for t, r in searches if not r.solutions), searches[-1])
    index = [t for t, _ in searches].index(failed_task)
    report = (f"subtask {index + 1} of the chain (objects {sorted(getattr(failed_task, 'objects', ()))}, goals "
              f"{sorted(failed_task.goals)}) failed: {failed_result.explain()}")
    subtasks = [_subtask_entry(t, r, r.best) for t, r in searches]
    return _without_actions(common, metadata, status, report, subtasks, stats, timings, n_solutions)


def _without_actions(common, metadata, status, report, subtasks, stats, timings, n_solutions, **costs):
    """A plan without segments: a failed one (costs NaN), or one with nothing to do (``costs`` 0)."""
    empty = Plan(segments=[], metadata=metadata, timings=timings, status=status, report=report, subtasks=subtasks,
                 stats=stats, **costs, **{"search_events": [], **common})
    return [empty] if n_solutions > 1 else empty
