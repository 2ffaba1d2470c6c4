"""Stage 2: refinement of a goal path (paper §III-C, Algorithm 1's ADMM at a goal; Algorithm 2).

Every segment of the path is solved by DDP-ADMM in order, each from the refined end of the one before
(so the plan is continuous), warm-started from stage 1: free pieces and carrying pieces (the held box
merged into the arm) by `pieces.refine_segment`, a push stroke in its contact mode by
`push.refine_push`. A refined piece is then checked for clearance (`clearance`). A piece that cannot
meet its velocity box, does not converge, starts outside a limit box or comes too close to the scene
rejects the path with the reason; the search then goes on to the next-best goal (the paper's fallback).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from ..query import GeometricQuery
from ..query.clearance import left_out
from ..search import RefineResult
from .config import CARRYING, PlannerConfig
from .pieces import Payloads, Stage2Blocks, refine_segment, too_short
from .push import refine_push
from .results import EdgeSolution, SegmentSolution, Telemetry

# How far (m) a refined piece may come below its allowed clearance: the arm drifts up to 2.9 mm while the
# fingers open on a placed box (measured on the clutter plan's releases).
CLEARANCE_TOLERANCE = 0.005


@dataclasses.dataclass(frozen=True)
class Refinement:
    """What stage 2 works with: the query, the settings, the optimiser's mode per interaction
    (``modes``, `config.resolve_to_modes` at stage 2), the projection blocks and the payload models."""

    query: GeometricQuery
    config: PlannerConfig
    modes: dict[str, str]
    blocks: Stage2Blocks
    payloads: Payloads


def refine_path(path, stage2: Refinement, telemetry: Telemetry) -> RefineResult:
    """The search's ``refine(path)`` (`sydebo.search`): DDP-ADMM of every segment of the path, in order,
    each starting at the previous refined end (module docstring)."""
    robot = stage2.query.robot
    _, start = path[0].world
    x = torch.cat((start.q, start.qd))
    edges = []
    with telemetry.timed("stage2_admm"):
        for parent, node in zip(path[:-1], path[1:]):
            try:
                edge, reason = _refine_edge(parent, node, x, stage2, telemetry)
            except ValueError as error:  # a start state outside a limit box: the path cannot be refined
                return _reject(path, f"{node.action.name}: {error}", telemetry)
            if reason is not None:
                return _reject(path, reason, telemetry)
            edges.append(edge)
            x = edge.segments[-1].x[-1]
    end_world, end_robot = path[-1].world
    robot_state = dataclasses.replace(end_robot, q=x[: robot.nq].clone(), qd=x[robot.nq:].clone())
    costs = [edge.cost for edge in edges]
    telemetry.emit("refine", actions=len(edges), accepted=True, cost=float(sum(costs)))
    return RefineResult(True, costs, edges, world=(end_world, robot_state))


def _refine_edge(parent, node, x: torch.Tensor, stage2: Refinement, telemetry: Telemetry
                 ) -> tuple[EdgeSolution | None, str | None]:
    """One action's pieces refined from ``x``: (its refined edge, None), or (None, why it was rejected)."""
    stage1: EdgeSolution = node.payload
    world = parent.world[0]
    carried = node.world[0].held or world.held
    pieces = []
    for piece in stage1.segments:
        where = f"{stage1.request.action.name}, segment '{piece.segment.name}'"
        short = too_short(stage2.query.robot, piece.segment, x)
        if short:
            return None, f"{where}: infeasible: {short}"
        refined = _refine_piece(piece, x, carried, world, stage1, stage2, telemetry)
        if refined.status != "converged":
            return None, f"{where}: DDP-ADMM ended {refined.status}"
        refined = dataclasses.replace(refined, clearance=clearance(refined, world, stage2.query))
        close = too_close(refined)
        if close:
            return None, f"{where}: {close}"
        pieces.append(refined)
        x = refined.x[-1]
    return EdgeSolution(stage1.request, tuple(pieces), stage=2), None


def _refine_piece(piece: SegmentSolution, x: torch.Tensor, carried, world, stage1: EdgeSolution, stage2: Refinement,
                  telemetry: Telemetry) -> SegmentSolution:
    """A push stroke in its contact mode; any other piece as arm motion, carrying the held box if any."""
    config, interaction = stage2.config, piece.segment.interaction
    if stage2.modes[interaction] == "push" and piece.segment.box is not None:
        options = dataclasses.replace(config.admm, max_iterations=config.push_admm_iterations)
        return refine_push(piece, x, stage2.query, world, stage1.request, options, stage2.blocks, telemetry)
    payload = stage2.payloads(carried) if carried is not None and interaction in CARRYING else None
    return refine_segment(piece, x, stage2.query.robot, config.admm, stage2.blocks, telemetry, payload)


def clearance(refined: SegmentSolution, world, query: GeometricQuery) -> dict[str, Any] | None:
    """How close a refined piece's knots come to the scene (`GeometricQuery.clearance`: the gripper's hull
    and, in hold/throw pieces, the held box, over tables, the belt, bin rims and other boxes' tops;
    ``world``: the world before the action): the least clearance (m) with its obstacle, part, world
    point and time, and the least it may be (``allowed``, `too_close`). None without a clearance config
    or when no knot is over an obstacle.

    Allowed: the query's margin on the moves whose straight joint paths it checks (``MotionSegment.checked``:
    transfer moves, transits, the throw's pieces), 0 on the others (they leave or reach a contact: a
    lift, a descent to a grasp or placement, a gripper action), and never more than the piece's own first
    or last knot has (a lift starts with the box on the table, a placement ends 5 mm above it), less
    ``CLEARANCE_TOLERANCE``. The refined trajectory is not the query's straight joint path (velocity
    boxes, warm starts), so it is checked again here (docs/planner.md)."""
    if query.config.clearance is None:
        return None
    s = refined.segment
    held = world.held if s.interaction in CARRYING else None
    poses = query.tcp_pose(refined.x[:, :query.robot.nq])
    t0, t1 = s.t_start, s.t_start + s.duration

    def lowest(subset):
        return query.clearance(subset, world, t0, t1, held, exclude=left_out(s.box, s.clears_own_box))

    gap, obstacle, point, part, knot = lowest(poses)
    if obstacle is None:
        return None
    required = query.config.clearance.margin if s.checked else 0.0
    allowed = min(required, lowest(poses[:1])[0], lowest(poses[-1:])[0]) - CLEARANCE_TOLERANCE
    return {"clearance": gap, "allowed": allowed, "obstacle": obstacle, "part": part,
            "point": [float(v) for v in point], "t": t0 + knot * s.dt}


def too_close(piece: SegmentSolution) -> str | None:
    """Why a refined piece passes too close to the scene (`clearance`), or None."""
    c = piece.clearance
    if c is None or c["clearance"] >= c["allowed"]:
        return None
    where = ", ".join(f"{v:.3f}" for v in c["point"])
    return (f"{c['part']} comes within {c['clearance']:.3f} m of {c['obstacle']} at t = {c['t']:.2f} s (world {where}; "
            f"allowed {c['allowed']:.3f} m, refined trajectory)")


def _reject(path, reason: str, telemetry: Telemetry) -> RefineResult:
    telemetry.counts["stage2_rejections"] += 1
    telemetry.emit("refine", actions=len(path) - 1, accepted=False, reason=reason)
    return RefineResult(False, reason=reason)
