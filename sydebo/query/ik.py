"""IK across all children: one batched `inverse_kinematics` call per waypoint level (level k = the k-th
waypoint of every child still alive, seeded with that child's previous solution; level 0 with the
parent's q). A waypoint out of reach prunes its child with an `Infeasibility` naming it; a transit out of
reach moves to its next candidate or is dropped instead.

``query`` below is the `GeometricQuery` whose robot, base pose and config apply.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from sydebo.kinematics import inverse_kinematics

from .draft import Draft, Step
from .transits import drop_transit, next_candidate

logger = logging.getLogger(__name__)


def solve_waypoints(query, drafts: list[Draft], pending: dict[int, list[Step]] | None = None) -> None:
    """One batched IK call per waypoint level; a child whose waypoint fails is pruned. ``pending``: the
    steps to solve per draft index (default: every waypoint of every draft). A step is seeded with its
    previous solution if it has one, else with the one before it (level 0: the parent's q). A transit is
    solved after the pre-pose below it, from that solution, and seeds nothing: the pre-pose and what
    follows are solved as without it."""
    ik = query.config.ik
    current = {i: draft.robot.q for i, draft in enumerate(drafts)}
    if pending is None:
        pending = {i: [step for step in draft.steps if step.target is not None] for i, draft in enumerate(drafts)}
    pending = {i: _ik_order(steps) for i, steps in pending.items()}
    level, retry = 0, {}
    while True:
        members = [(i, steps[level]) for i, steps in pending.items()
                   if drafts[i].failure is None and level < len(steps)]
        if not members:
            break
        targets = torch.as_tensor(np.stack([query.base_inverse @ step.target for _, step in members]),
                                  dtype=query.robot.dtype, device=query.robot.device)
        seeds = torch.stack([current[i] if step.q is None else step.q for i, step in members])
        result = inverse_kinematics(query.ik_robot, targets, frame=query.robot.tcp_frame, q_seed=seeds, n_seeds=ik.n_seeds,
                                    position_tolerance=ik.position_tolerance, rotation_tolerance=ik.rotation_tolerance,
                                    max_iterations=ik.max_iterations, seed=ik.seed + level,
                                    step_rule=ik.step_rule)
        for j, (i, step) in enumerate(members):
            if bool(result.success[j]):
                step.q = result.q[j]
                if not step.optional:
                    current[i] = step.q
            elif step.optional:  # a transit out of reach: try the next one, else go straight to the pre-pose
                if next_candidate(query, drafts[i], step):
                    retry[i] = [step]
                else:
                    drop_transit(drafts[i], step)
            else:
                errors = float(result.position_error[j]), float(result.rotation_error[j])
                _fail_unreachable(query, drafts[i], step, *errors)
        level += 1
    for i, (transit,) in retry.items():  # IK starts from where the move starts (the transit is there)
        transit.q = drafts[i].q_before(transit)
    if retry:
        solve_waypoints(query, drafts, retry)


def _ik_order(steps: list[Step]) -> list[Step]:
    """The steps with each transit moved after the pre-pose it precedes (when that is solved too)."""
    ordered = []
    for step in steps:
        if step.optional and any(other.transit is step for other in steps):
            continue
        ordered.append(step)
        if step.transit is not None and step.transit in steps:
            ordered.append(step.transit)
    return ordered


def _fail_unreachable(query, draft: Draft, step: Step, position_error: float, rotation_error: float) -> None:
    """Prune the draft at a waypoint IK could not reach, with the waypoint's pose and the residual."""
    ik = query.config.ik
    xyz = ", ".join(f"{v:.3f}" for v in step.target[:3, 3])
    draft.fail(
        f"no IK solution for waypoint {step.name!r} at world ({xyz}), approach axis "
        f"{np.round(step.target[:3, 0], 3).tolist()}: residual {position_error:.4f} m / {rotation_error:.4f} rad "
        f"(tolerance {ik.position_tolerance} m / {ik.rotation_tolerance} rad)",
        waypoint=step.name, pose=step.target, position_error=position_error, rotation_error=rotation_error)
    logger.debug("pruned %s", draft.failure)
