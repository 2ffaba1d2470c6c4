"""Stage 2, one arm piece: DDP-ADMM of a free or carrying segment (paper §IV, Algorithm 2) within the
planning limits' boxes, or, carrying a box, within the contact limits with the box merged into the arm.

Warm start: the piece's stage-1 solution (the paper's choice), and, if that does not converge, once more
the cubic joint-space interpolation inside the boxes (`sydebo.to.cubic_warm_start`): a stage-1 solution
far outside the velocity box can make ADMM diverge (docs/planner.md). A converged piece whose RK4 steps
jump (`OCProblem.integration_error` above ``INTEGRATION_TOLERANCE``: a stage-1 solution that teleports the
wrist through a singular posture can converge to one) counts as not converged ("unresolved").
"""

from __future__ import annotations

import dataclasses
import numpy as np
import torch

from ..query import GeometricQuery
from ..robot import PlanningLimits, RobotModel, with_payload
from ..scenes import box_body
from ..to import ADMMOptions, OCProblem, cubic_warm_start, default_blocks, solve_admm
from ..to.collision_block import CollisionConstraint, solve_admm_avoiding
from ..to.contact import ContactConfig, contact_blocks
from .results import Payload, SegmentSolution, Telemetry


# rad: the largest joint-angle difference between one RK4 step and two half steps that a refined piece may
# show (the paper's scenes stay below 0.03 at dt = 0.05 s; a step that jumps shows 100).
INTEGRATION_TOLERANCE = 0.1


@dataclasses.dataclass(frozen=True)
class Stage2Blocks:
    """The projection blocks of stage 2: ``free`` motion within the planning limits; pieces in contact
    (``carrying`` a held box, the ``push`` stroke with its friction cone) within both the planning and the
    contact limits (notes §9: tighter torques; the contact q box is the URDF's, wider than the planning
    one), ``contact_limits`` being that intersection."""

    free: tuple
    carrying: tuple
    push: tuple
    contact_limits: PlanningLimits

    @classmethod
    def for_robot(cls, robot: RobotModel) -> "Stage2Blocks":
        limits = robot.planning_limits.intersection(robot.contact_limits or robot.planning_limits)
        in_contact = dataclasses.replace(robot, contact_limits=limits)
        return cls(free=tuple(default_blocks(robot)), carrying=tuple(contact_blocks(in_contact, "hold")),
                   push=tuple(contact_blocks(in_contact, "push", mu=ContactConfig().gripper_friction)),
                   contact_limits=limits)


class Payloads:
    """The arm with a held box merged into the link carrying the TCP (`sydebo.robot.with_payload`: the
    rigid grasp as a composite body), one per box and grasp; the box's mass and inertia are the
    catalogue's (`sydebo.scenes.box_body`)."""

    def __init__(self, query: GeometricQuery):
        self._query = query
        self._cache: dict[tuple[str, bytes], Payload] = {}

    def __call__(self, held) -> Payload:
        """The payload of ``held`` (a `sydebo.query.HeldBox`)."""
        key = (held.name, held.grasp.tobytes())
        if key not in self._cache:
            box = box_body(self._query.scene.box(held.name).size)
            frame = self._query.robot.tcp_frame
            model = with_payload(self._query.robot, frame, np.array(held.grasp), box.mass, box.inertia)
            spec = {"box": held.name, "frame": frame, "mass": box.mass, "inertia": list(box.inertia),
                    "pose": np.asarray(held.grasp).tolist()}
            self._cache[key] = Payload(model, spec)
        return self._cache[key]


def too_short(robot: RobotModel, segment, x0: torch.Tensor) -> str | None:
    """Why ``segment`` cannot meet the velocity box from ``x0`` (None if it may): some joint has to move
    farther than qd_max times the duration. ADMM cannot converge there; it would only spend its cap."""
    nq = robot.nq
    qd_max = torch.as_tensor(robot.planning_limits.qd_max, dtype=x0.dtype)
    needed = ((segment.x_goal[:nq] - x0[:nq]).abs() / qd_max).max(0)
    duration = segment.N * segment.dt
    if float(needed.values) <= duration:
        return None
    joint = int(needed.indices)
    return (f"joint {joint + 1} must move {float((segment.x_goal[joint] - x0[joint]).abs()):.3f} rad in {duration:.2f} s, "
            f"which takes at least {float(needed.values):.2f} s at its velocity limit {float(qd_max[joint]):.2f} rad/s")


def limit_excess(robot: RobotModel, x: torch.Tensor, u: torch.Tensor,
                 limits: PlanningLimits | None = None) -> dict[str, float]:
    """How far the dynamics-consistent (x, u) leaves each box, relative to its bound (0: inside;
    ``limits``: the boxes it was solved with, default the planning limits). ADMM keeps x̄, ū inside and
    x within its primal tolerance of them, so x may leave by that much."""
    limits, nq = limits or robot.planning_limits, robot.nq
    pairs = {"q": (x[:, :nq], limits.q_max), "qd": (x[:, nq:], limits.qd_max), "tau": (u, limits.tau_max)}
    return {name: float(((value.abs() - bound) / bound).clamp_min(0).max()) for name, (value, bound) in pairs.items()}


def residual_histories(result) -> dict[str, np.ndarray]:
    """Each block's residual history of the first (only) problem of a DDP-ADMM result."""
    return {name: history[:, 0].detach().cpu().numpy() for name, history in result.residuals.items()}


def admm(problem: OCProblem, x_init: torch.Tensor, u_init: torch.Tensor, blocks, options: ADMMOptions,
         telemetry: Telemetry, solver=solve_admm, constraint: CollisionConstraint | None = None):
    """One counted DDP-ADMM solve of a one-problem batch from the warm start (x_init, u_init); with a
    collision ``constraint``, by sequential convex programming (`sydebo.to.collision_block.solve_admm_avoiding`)."""
    if constraint is None:
        result = solver(problem, list(blocks), options, x_init=x_init[None], u_init=u_init[None])
    else:
        result = solve_admm_avoiding(problem, list(blocks), constraint, options, x_init=x_init[None],
                                     u_init=u_init[None], solver=solver)
        telemetry.counts["stage2_collision_linearisations"] += int(result.timings["linearisations"])
    telemetry.counts["stage2_admm_calls"] += 1
    telemetry.counts["stage2_admm_iterations"] += int(result.admm_iterations[0])
    return result


def _status(problem: OCProblem, result) -> str:
    """The solver's status, or "unresolved" when the converged trajectory jumps within a step (its
    integration error, `OCProblem.integration_error`, above ``INTEGRATION_TOLERANCE``)."""
    if result.status[0] == "converged" and float(problem.integration_error(result.x, result.u)[0]) > INTEGRATION_TOLERANCE:
        return "unresolved"
    return result.status[0]


def refine_segment(piece: SegmentSolution, x0: torch.Tensor, robot: RobotModel, options: ADMMOptions,
                   blocks: Stage2Blocks, telemetry: Telemetry, payload: Payload | None = None,
                   constraint: CollisionConstraint | None = None) -> SegmentSolution:
    """DDP-ADMM of one arm segment from ``x0`` (module docstring). ``payload``: the arm with the held box
    merged in, for carrying pieces, which are solved within the contact limits. ``constraint``: the
    piece's collision constraint."""
    segment = piece.segment
    model = payload.model if payload is not None else robot
    piece_blocks, limits = (blocks.carrying, blocks.contact_limits) if payload is not None else (blocks.free, None)
    problem = OCProblem(model, x0, segment.x_goal, segment.N, segment.dt, mode=piece.to_mode)
    x_init = piece.x.clone()
    x_init[0] = x0  # the stage-1 solution started at the query's nominal state
    result = admm(problem, x_init, piece.u, piece_blocks, options, telemetry, constraint=constraint)
    warm_start, status = "stage1", _status(problem, result)
    if status != "converged" and set(problem.state_layout) == {"q", "qd"}:
        telemetry.counts["stage2_cubic_restarts"] += 1
        x_cubic, u_cubic = cubic_warm_start(problem)
        result = admm(problem, x_cubic[0], u_cubic[0], piece_blocks, options, telemetry, constraint=constraint)
        warm_start = "cubic"
        status = _status(problem, result)
    return SegmentSolution(segment, piece.to_mode, result.x[0], result.u[0], float(result.cost[0]), status,
                           float(result.defect[0]), int(result.admm_iterations[0]), residual_histories(result),
                           limit_excess(robot, result.x[0], result.u[0], limits), warm_start, payload)
