"""Collision avoidance of stage 2: the collision constraint of every refined piece, switched by its action, and
the collision model's check that accepts or rejects the refined piece (docs/planner.md, "Collision avoidance").

A piece's geometry (`piece_geometry`): the robot's collision model (`sydebo.collision`), carrying the held
box when the piece carries one; the scene's solids at the piece's knot times, every box where the world
before the action has it (belt boxes move), less the held box and, in a push stroke, the pushed box (it
moves with the stroke; the push mode models its contact); every moving sphere against every obstacle,
except what the action switches off: the fingers against the action's own box on every move but the one
to a pre-grasp (they straddle the box they grasp and touch the box they push). A pair closer than the
margin at the piece's first or last knot (a contact the action makes or breaks: a held box lifted off or
set down on its support, the fingers at a grasp) keeps no less than it has there
(`sydebo.to.collision_block.required_distances`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..collision import (FINGER_LINKS, CollisionModel, CollisionPairs, ObstacleSet, base_pose, load_collision_model,
                         scene_obstacles, signed_distances)
from ..spatial import matrix_to_quaternion
from ..to.collision_block import CollisionConstraint, collision_constraint, required_distances
from ..trajectory import CARRYING
from .config import CollisionConfig

# How far (m) a refined piece may come inside a pair's required distance and still be accepted: ADMM
# leaves x within its primal tolerance of the block's projection.
ACCEPT_TOLERANCE = 2e-4


@dataclasses.dataclass(frozen=True)
class PieceGeometry:
    """What a piece is checked against: the model (with the held box), the obstacles at its knots
    (centres ``[K, O, 3]``), the pairs with the action's switches, and the knot times ``[K]``."""

    model: CollisionModel
    obstacles: ObstacleSet
    pairs: CollisionPairs
    times: torch.Tensor

    def constraint(self, q: torch.Tensor, config: CollisionConfig, keep: torch.Tensor | None = None) -> CollisionConstraint:
        """The collision constraint for the warm start q ``[K, n]`` (`sydebo.to.collision_block.collision_constraint`)."""
        return collision_constraint(self.model, self.obstacles, self.pairs, q, config.margin, config.reach, config.rho, keep)

    def shortfall(self, q: torch.Tensor, margin: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(distances d [K, P], required distances r [P] (`required_distances` with ``margin``), r - d [K, P],
        -inf for inactive pairs: > 0 inside the bound) of the piece at q ``[K, n]``."""
        distance = signed_distances(self.model, self.obstacles, self.pairs, q)  # [K, P]
        required = required_distances(distance[0], distance[-1], margin)
        return distance, required, torch.where(torch.isfinite(distance), required - distance, -torch.inf)

    def check(self, q: torch.Tensor, margin: float) -> tuple[dict | None, torch.Tensor]:
        """The refined piece q ``[K, n]`` against every pair: (the pair that comes closest to its required
        distance, {"clearance", "allowed", "part", "obstacle", "t"} (m, s), None without pairs; the [P] mask
        of the pairs inside it by more than ``ACCEPT_TOLERANCE``)."""
        distance, allowed, short = self.shortfall(q, margin)
        if not short.numel() or not bool(torch.isfinite(short).any()):
            return None, torch.zeros(len(self.pairs.part), dtype=torch.bool, device=distance.device)
        k, p = divmod(int(short.argmax()), short.shape[1])
        record = {"clearance": float(distance[k, p]), "allowed": float(allowed[p]), "part": self.pairs.part[p],
                  "obstacle": self.pairs.obstacle_name[p], "t": float(self.times[k])}
        return record, (short > ACCEPT_TOLERANCE).any(0)

    def soft_cost(self, q: torch.Tensor, distance: float, weight: float) -> float:
        """Stage 1's soft collision cost of the piece at q ``[K, n]`` (the geometry's knots): ``weight`` times
        the sum over knots and pairs of max(0, r - d)^2, r = ``distance`` or what the first or last knot has
        if less."""
        return weight * float(self.shortfall(q, distance)[2].clamp_min(0.0).square().sum())


def _box_poses(world, times: np.ndarray, skip: set, to: dict) -> dict[str, torch.Tensor]:
    """Every box of ``world`` but ``skip`` and the held one as poses [K, 7] (position, quaternion w, x, y, z)
    at ``times``."""
    poses = {}
    for name, placement in world.boxes.items():
        if name in skip or placement.where == "gripper":
            continue
        matrices = np.stack([placement.pose_at(t) for t in times]) if placement.moving else placement.pose[None]
        matrices = torch.as_tensor(np.array(matrices), **to)
        pose = torch.cat((matrices[:, :3, 3], matrix_to_quaternion(matrices[:, :3, :3])), -1)
        poses[name] = pose.expand(len(times), 7)
    return poses


class Geometries:
    """`PieceGeometry` of the pieces of one scene; the robot's collision model is built once."""

    def __init__(self, query):
        self._query = query
        robot = query.robot
        to = dict(dtype=robot.dtype, device=robot.device)
        self._model = load_collision_model(robot, base_pose(query.scene, **to))
        self._held: dict[tuple[str, bytes], CollisionModel] = {}

    def _carrying(self, held) -> CollisionModel:
        key = (held.name, held.grasp.tobytes())
        if key not in self._held:
            size = self._query.scene.box(held.name).size
            self._held[key] = self._model.with_held_box(held.name, size, torch.as_tensor(np.array(held.grasp)))
        return self._held[key]

    def __call__(self, segment, world, carried, pushed: bool = False, knots: np.ndarray | None = None) -> PieceGeometry:
        """The geometry of ``segment`` (a `sydebo.query.MotionSegment`) in ``world`` (the world before its
        action); ``carried``: the box the action holds (a `HeldBox`, attached in carrying pieces);
        ``pushed``: the piece is a push stroke (its box is left out); ``knots``: the knot indices to build
        it for (default: all N + 1)."""
        robot = self._query.robot
        to = dict(dtype=robot.dtype, device=robot.device)
        held = carried if carried is not None and segment.interaction in CARRYING else None
        model = self._model if held is None else self._carrying(held)
        knots = np.arange(segment.N + 1) if knots is None else knots
        times = segment.t_start + segment.dt * knots
        skip = {held.name} if held is not None else set()
        if pushed and segment.box is not None:
            skip.add(segment.box)
        poses = _box_poses(world, times, skip, to)
        exclude = tuple(box.name for box in self._query.scene.boxes if box.name not in poses)  # not where the scene has it
        obstacles = scene_obstacles(self._query.scene, poses, torch.as_tensor(times, **to), exclude=exclude, **to)
        pairs = model.pairs(obstacles)
        if segment.box is not None and not segment.clears_own_box and segment.box in obstacles.names:
            pairs = pairs.with_active(~pairs.select(FINGER_LINKS, [segment.box]))
        return PieceGeometry(model, obstacles, pairs, torch.as_tensor(times, **to))
