"""Clearance of the straight joint-space paths between waypoints: the gripper's hull and a carried box
must keep ``clearance.margin`` above table tops, the belt, bin rims and the other boxes. A failing move
gets a transit, or its transit the next candidate, and is solved again (`clear_paths`); a move that still
fails prunes its child (`check_clearance`). `gripper_clearance` is the check itself, which the planner
also applies to refined trajectories (``GeometricQuery.clearance``). See docs/query.md, "Transits and
clearance".

``query`` below is the `GeometricQuery` whose scene, robot and config apply.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch

from sydebo.scenes import Scene

from .draft import Draft
from .geometry import box_corners, lowest_clearance, yaw_of
from .ik import solve_waypoints
from .state import HeldBox, WorldState
from .transits import insert_transit, next_candidate

logger = logging.getLogger(__name__)

# How far (m) a trajectory bent from a checked one (the executor's bends) may come below its allowed
# clearance: the arm drifts up to 2.9 mm while the fingers open on a placed box (the clutter plan's releases).
CLEARANCE_TOLERANCE = 0.005
# Rounds of giving a failing move a transit or moving its transit to the next candidate (there are three).
_CLEARANCE_ROUNDS = 3


def clear_paths(query, drafts: list[Draft]) -> None:
    """Give a transit to every transfer move whose path fails the clearance check, or move a transit that
    still fails to its next candidate (`sydebo.query.transits.transit_candidates`), and solve them, until
    the paths clear or the candidates run out (`check_clearance` then prunes)."""
    if query.config.transit is None:
        return
    for _ in range(_CLEARANCE_ROUNDS):
        pending = {}
        for i, (step, *_rest) in clearance_violations(query, drafts).items():
            draft = drafts[i]
            transit = step if step.optional else step.transit
            if transit is None:
                if not step.transfer or step.transit_dropped or step.target is None:
                    continue
                transit = insert_transit(query, draft, step)
                transit.q = step.q  # IK starts from the pre-pose's solution (same orientation)
            elif not next_candidate(query, draft, transit):
                continue
            moved = draft.sync() if draft.sync is not None else []  # re-timed: belt targets move
            pending[i] = [s for s in draft.steps if s is transit or s in moved]
        if not pending:
            return
        solve_waypoints(query, drafts, pending)


def check_clearance(query, drafts: list[Draft]) -> None:
    """Prune the children whose transfer moves still pass too close to a surface or a box."""
    margin = query.config.clearance.margin if query.config.clearance is not None else 0.0
    for i, (step, gap, obstacle, point, part) in clearance_violations(query, drafts).items():
        xyz = ", ".join(f"{v:.3f}" for v in point)
        drafts[i].fail(
            f"the {step.interaction} move to waypoint {step.name!r} passes {part} {gap * 1000:.0f} mm above {obstacle} "
            f"at world ({xyz}) (clearance margin {margin * 1000:.0f} mm, straight joint-space path)",
            waypoint=step.name, pose=step.target)
        logger.debug("pruned %s", drafts[i].failure)


def clearance_violations(query, drafts: list[Draft]) -> dict[int, tuple]:
    """Per draft with a violation: (step, clearance, obstacle, world point, 'the gripper' | box name) of its
    worst checked move, sampled along the straight joint-space path from the previous waypoint."""
    config = query.config.clearance
    if config is None:
        return {}
    rows, paths = [], []
    s = torch.linspace(0.0, 1.0, config.samples, dtype=query.robot.dtype, device=query.robot.device)[:, None]
    for i, draft in enumerate(drafts):
        if draft.failure is not None:
            continue
        q, t = draft.robot.q, draft.robot.time
        for step in draft.steps:
            if step.q is not None and step.checked:
                rows.append((i, step, t, t + step.duration))
                paths.append(q + s * (step.q - q))
            if step.q is not None:
                q = step.q
            t += step.duration
    if not rows:
        return {}
    tcp = query.tcp_pose(torch.cat(paths)).reshape(len(rows), config.samples, 4, 4)
    worst: dict[int, tuple] = {}
    for (i, step, t0, t1), poses in zip(rows, tcp):
        draft = drafts[i]
        held = draft.world.held if step.interaction in ("hold", "throw") else None
        gap, obstacle, point, part, _ = gripper_clearance(query, poses, draft.world, t0, t1, held,
                                                          exclude=left_out(draft.action.box, step.clears_own_box))
        if gap < config.margin and (i not in worst or gap < worst[i][1]):
            worst[i] = (step, gap, obstacle, point, part)
    return worst


def left_out(box: str | None, clears_own_box: bool) -> set:
    """The boxes a move's clearance check leaves out: the action's own ``box`` (the gripper reaches into
    it, holds it or pushes it), unless the move ``clears_own_box``: the move to a pre-grasp, which must not
    sweep the gripper through the box it is about to grasp -- a side grasp's pre-grasp stands beside a
    belt box's path, below its top, and the box rides toward it (a top grasp's stands above the box)."""
    return set() if clears_own_box or box is None else {box}


def gripper_clearance(query, poses: np.ndarray, world: WorldState, t0: float, t1: float, held: HeldBox | None = None,
                      exclude=()) -> tuple[float, str | None, np.ndarray | None, str | None, int]:
    """The least clearance of the gripper's hull (``clearance.gripper_min`` .. ``gripper_max`` in the TCP
    frame) and of ``held``'s corners at the TCP ``poses`` ``[K, 4, 4]`` (world) over the obstacles of
    ``world`` during [t0, t1] (`obstacles_of`; ``exclude``: boxes left out, besides the held one):
    (clearance m, obstacle, world point, part: "the gripper" or the held box's name, index into
    ``poses``); (inf, None, None, None, -1) when no point lies over an obstacle."""
    config = query.config.clearance
    lo, hi = np.asarray(config.gripper_min), np.asarray(config.gripper_max)
    parts = [("the gripper", box_corners(hi - lo) + (hi + lo) / 2)]  # [8, 3] in the TCP frame
    if held is not None:
        parts.append((held.name, box_corners(query.scene.box(held.name).size, held.grasp)))
    obstacles = obstacles_of(query.scene, world, t0, t1, exclude={*exclude, held.name if held is not None else None})
    best: tuple = (math.inf, None, None, None, -1)
    for part, local in parts:
        points = (poses[:, None, :3, :3] @ local[None, :, :, None])[..., 0] + poses[:, None, :3, 3]
        gap, index, obstacle = lowest_clearance(points.reshape(-1, 3), obstacles)
        if gap < best[0]:
            best = (gap, obstacle, points.reshape(-1, 3)[index], part, index // len(local))
    return best


def obstacles_of(scene: Scene, world: WorldState, t0: float, t1: float, exclude) -> list[tuple]:
    """What a transfer move must clear: table tops, the belt, bin rims, and every other box's top where
    it is at the move's start and end (belt boxes move)."""
    found = [(s.name, s.centre, np.array(s.size) / 2, s.yaw, s.top_z) for s in scene.surfaces()]
    found += [(b.name, b.centre, np.array(b.size[:2]) / 2, b.yaw, b.rim_z) for b in scene.bins]
    for name, placement in world.boxes.items():
        if name in exclude or placement.where == "gripper":
            continue
        size = scene.box(name).size
        for t in ((t0, t1) if placement.moving else (t0,)):
            pose = placement.pose_at(t)
            found.append((name, pose[:2, 3], np.array(size[:2]) / 2, yaw_of(pose[:3, :3]), pose[2, 3] + size[2] / 2))
    return found
