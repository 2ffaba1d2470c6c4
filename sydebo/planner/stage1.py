"""Stage 1: the search's edge costs (paper §III-C). All children of an expanded node are queried together
(`sydebo.query.GeometricQuery.expand`: waypoints, batched IK) and their segments solved by ONE batched
DDP per (interaction, N) group, in the arm-only stand-in modes (`config.resolve_to_modes`, stage 1):
J_path of a child is the sum of its segments' costs."""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np

from ..query import GeometricQuery, batch_segments
from ..search import EdgeCost
from ..to import DDPOptions, OCProblem, solve_ddp
from .avoidance import Geometries
from .config import CollisionConfig
from .results import EdgeSolution, SegmentSolution, Telemetry


def edge_costs(parent, operators, query: GeometricQuery, modes: Mapping[str, str], options: DDPOptions,
               telemetry: Telemetry, collision: tuple[CollisionConfig, Geometries] | None = None) -> list[EdgeCost]:
    """The search's ``edge_costs(parent, operators)`` (`sydebo.search`): one `EdgeCost` per operator, in
    order, with an `EdgeSolution` payload and the (world, robot) state after the action, or the reason
    the child is pruned (IK, a diverged DDP). ``modes``: interaction -> optimiser mode in stage 1.
    ``collision``: (the settings, the pieces' geometry) of the soft collision cost, when its weight is > 0."""
    if parent.parent is None:
        telemetry.searches += 1
        telemetry.emit("search_start", search=telemetry.searches, children=len(operators))
    world, robot_state = parent.world
    with telemetry.timed("query"):
        requests = query.expand(world, robot_state, [op.name for op in operators])
    alive = [r for r in requests if r.feasible]
    with telemetry.timed("stage1_ddp"):
        solved = _solve_batches(alive, query, modes, options, telemetry)
    if collision is not None and collision[0].stage1_weight > 0:
        with telemetry.timed("stage1_collision"):
            solved = _with_collision_costs(solved, alive, world, *collision)
    answers = _answers(requests, solved, telemetry)
    telemetry.emit("expand", depth=parent.depth, action=parent.action.name if parent.action else None, g=parent.g,
                   children=len(requests), feasible=len(alive))
    return answers


def _solve_batches(alive, query: GeometricQuery, modes, options: DDPOptions, telemetry: Telemetry):
    """Every segment of the feasible requests, stationary ones included, by (request, segment) index."""
    solved: dict[tuple[int, int], SegmentSolution] = {}
    counts = telemetry.counts
    for batch in batch_segments(alive, include_stationary=True):
        to_mode = modes[batch.interaction]
        problem = OCProblem(query.robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=to_mode)
        result = solve_ddp(problem, options)
        counts["stage1_ddp_calls"] += 1
        counts["stage1_problems"] += batch.B
        counts["stage1_largest_batch"] = max(counts["stage1_largest_batch"], batch.B)
        for row, (r, s) in enumerate(batch.members):
            solved[r, s] = SegmentSolution(alive[r].segments[s], to_mode, result.x[row], result.u[row],
                                           float(result.cost[row]), result.status[row], float(result.defect[row]))
    return solved


def _with_collision_costs(solved, alive, world, config: CollisionConfig, geometries: Geometries):
    """Every solved piece with its soft collision cost (`PieceGeometry.soft_cost` on every
    ``stage1_stride``-th knot and the last), in the world before its action."""
    costed = {}
    for (r, s), piece in solved.items():
        knots = np.unique(np.append(np.arange(0, piece.segment.N + 1, config.stage1_stride), piece.segment.N))
        carried = alive[r].world.held or world.held
        geometry = geometries(piece.segment, world, carried, knots=knots)
        cost = geometry.soft_cost(piece.x[knots, :geometry.model.robot.nq], config.stage1_distance, config.stage1_weight)
        costed[r, s] = dataclasses.replace(piece, collision_cost=cost)
    return costed


def _answers(requests, solved, telemetry: Telemetry) -> list[EdgeCost]:
    answers, index = [], 0
    for request in requests:
        if not request.feasible:
            answers.append(EdgeCost.infeasible(str(request.failure), request.failure))
            continue
        pieces = tuple(solved[index, s] for s in range(len(request.segments)))
        index += 1
        diverged = [p.segment.name for p in pieces if p.status == "diverged"]
        if diverged:
            telemetry.counts["stage1_diverged"] += 1
            answers.append(EdgeCost.infeasible(f"{request.action.name}: stage-1 DDP diverged on segment(s) {diverged}"))
            continue
        unconverged = sum(p.status == "max_iterations" for p in pieces)
        if unconverged:  # ranked all the same, on the cost DDP reached by its cap (docs/planner.md)
            telemetry.counts["stage1_unconverged_edges"] += 1
            telemetry.counts["stage1_unconverged_segments"] += unconverged
        edge = EdgeSolution(request, pieces, stage=1)
        answers.append(EdgeCost.feasible(edge.cost, edge, (request.world, request.robot)))
    return answers
