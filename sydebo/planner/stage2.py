"""Stage 2: refinement of a goal path (paper §III-C, Algorithm 1's ADMM at a goal; Algorithm 2).

Every segment of the path is solved by DDP-ADMM in order, each from the refined end of the one before
(so the plan is continuous), warm-started from stage 1: free pieces and carrying pieces (the held box
merged into the arm) by `pieces.refine_segment`, a push stroke in its contact mode by
`push.refine_push`, each with its collision constraint (`avoidance`), and then checked against the scene
with every pair of the collision model. A piece that cannot meet its velocity box, does not converge, starts outside a
limit box or comes closer to the scene than the margin rejects the path with the reason (link, obstacle,
time); the search then goes on to the next-best goal (the paper's fallback).
"""

from __future__ import annotations

import dataclasses

import torch

from ..query import GeometricQuery
from ..search import RefineResult
from .avoidance import Geometries
from .config import CARRYING, PlannerConfig, resolve_to_modes
from .pieces import Payloads, Stage2Blocks, refine_segment, too_short
from .push import refine_push
from .results import EdgeSolution, SegmentSolution, Telemetry


@dataclasses.dataclass(frozen=True)
class Refinement:
    """What stage 2 works with: the query, the settings, the optimiser's mode per interaction
    (``modes``, `config.resolve_to_modes` at stage 2), the projection blocks, the payload models and the
    pieces' collision geometry."""

    query: GeometricQuery
    config: PlannerConfig
    modes: dict[str, str]
    blocks: Stage2Blocks
    payloads: Payloads
    geometries: Geometries

    @classmethod
    def for_query(cls, query: GeometricQuery, config: PlannerConfig, geometries: Geometries | None = None) -> "Refinement":
        """Stage 2 of ``query``'s scene and robot with ``config`` (``geometries``: the scene's pieces' collision
        geometry, when it is already built)."""
        robot = query.robot
        return cls(query, config, resolve_to_modes(robot, 2), Stage2Blocks.for_robot(robot), Payloads(query),
                   geometries or Geometries(query))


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
        refined, close = _avoiding(piece, x, carried, world, stage1, stage2, telemetry)
        if refined.status != "converged":
            return None, f"{where}: DDP-ADMM ended {refined.status}"
        if close is not None:
            return None, f"{where}: {_too_close(close)}"
        pieces.append(refined)
        x = refined.x[-1]
    return EdgeSolution(stage1.request, tuple(pieces), stage=2), None


def _is_stroke(piece: SegmentSolution, stage2: Refinement) -> bool:
    return stage2.modes[piece.segment.interaction] == "push" and piece.segment.box is not None


def _avoiding(piece: SegmentSolution, x: torch.Tensor, carried, world, stage1: EdgeSolution, stage2: Refinement,
              telemetry: Telemetry) -> tuple[SegmentSolution, dict | None]:
    """The piece refined with its collision constraint, and checked with every pair: (the refined piece,
    its closest pair inside the margin or None). A piece that comes too close through pairs its constraint
    did not hold (farther than ``reach`` in the warm start) is solved once more with them."""
    collision, nq = stage2.config.collision, stage2.query.robot.nq
    if collision is None:  # no collision avoidance in stage 2: the query's pre-filter only
        return _refine_piece(piece, x, carried, world, stage1, stage2, telemetry), None
    geometry = stage2.geometries(piece.segment, world, carried, pushed=_is_stroke(piece, stage2))
    warm = piece.x[:, :nq].clone()
    warm[0] = x[:nq]
    keep = None
    for _ in range(2):
        constraint = geometry.constraint(warm, collision, keep) if collision.block else None
        refined = _refine_piece(piece, x, carried, world, stage1, stage2, telemetry, constraint)
        record, inside = geometry.check(refined.x[:, :nq], collision.margin)
        refined = dataclasses.replace(refined, clearance=record)
        close = record if bool(inside.any()) else None
        if close is None or constraint is None or not (inside & ~constraint.selected).any():
            return refined, close
        keep = inside | constraint.selected
        telemetry.counts["stage2_collision_resolves"] += 1
    return refined, close


def _refine_piece(piece: SegmentSolution, x: torch.Tensor, carried, world, stage1: EdgeSolution, stage2: Refinement,
                  telemetry: Telemetry, constraint=None) -> SegmentSolution:
    """A push stroke in its contact mode; any other piece as arm motion, carrying the held box if any."""
    config, interaction = stage2.config, piece.segment.interaction
    if _is_stroke(piece, stage2):
        options = dataclasses.replace(config.admm, max_iterations=config.push_admm_iterations)
        return refine_push(piece, x, stage2.query, world, stage1.request, options, stage2.blocks, telemetry, constraint)
    payload = stage2.payloads(carried) if carried is not None and interaction in CARRYING else None
    return refine_segment(piece, x, stage2.query.robot, config.admm, stage2.blocks, telemetry, payload, constraint)


def _too_close(close: dict) -> str:
    """Why a refined piece was rejected: the part, the obstacle, the distance, the time."""
    return (f"{close['part']} comes within {1000 * close['clearance']:.1f} mm of {close['obstacle']} at "
            f"t = {close['t']:.2f} s (at least {1000 * close['allowed']:.1f} mm required; collision model, refined "
            f"trajectory)")


def _reject(path, reason: str, telemetry: Telemetry) -> RefineResult:
    telemetry.counts["stage2_rejections"] += 1
    telemetry.emit("refine", actions=len(path) - 1, accepted=False, reason=reason)
    return RefineResult(False, reason=reason)
