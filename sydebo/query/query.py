"""The geometric query: symbolic actions -> gripper waypoints -> batched IK -> trajectory segments.

For each child of a search node -- a (world state, robot state, action) triple -- the query builds the
action's TCP waypoints from the scene and the current world (boxes where they are now; belt boxes
predicted where they will be when the motion ends), solves IK for the waypoints of *all* children in one
batched call per waypoint level (level k = every child's k-th waypoint, seeded with that child's
previous solution; level 0 with the parent's q), and returns a :class:`MotionRequest` per child: its
segments for the trajectory optimiser, the world and robot state after the action, or the reason it
was pruned. `GeometricQuery.evaluate` runs the steps in order; the package docstring says where each
one lives.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import torch

from sydebo.kinematics import frame_pose
from sydebo.robot import RobotModel
from sydebo.scenes import Bin, Scene

from .actions import ParsedAction, QueryError, find_table
from .assemble import assemble
from .clearance import check_clearance, clear_paths, gripper_clearance
from .config import QueryConfig, default_query_config
from .draft import Draft
from .geometry import base_pose, bin_release_point, inverse, table_slots
from .ik import solve_waypoints
from .segments import MotionRequest
from .sketch import sketch
from .state import HeldBox, RobotState, WorldState
from .throw import throw_releases
from .timing import retime


class GeometricQuery:
    """Turns children of a search node into trajectory segments (module docstring).

    Args:
        scene: the scene (world frame, robot base pose, tables, belt, bins, boxes).
        robot: the arm model (``sydebo.robot.load_robot()``); IK and FK run on its dtype/device.
        config: a :class:`QueryConfig`; default: the built-in one for the scene's scenario.

    Attributes besides those: ``base`` / ``base_inverse``, the robot base pose in the world and its
    inverse; ``ik_robot``, the robot IK solves with (its planning box less ``ik.joint_margin``).

    Typical use by the search::

        query = GeometricQuery(scene, robot)
        world, robot_state = query.initial_state()
        children = query.expand(world, robot_state, [op.name for op in applicable])
        alive = [c for c in children if c.feasible]          # c.failure says why the others went
        to_modes = resolve_to_modes(robot)                    # sydebo.planner: interaction -> optimiser mode
        for batch in batch_segments(alive):                   # one OCProblem per (interaction, N)
            problem = OCProblem(robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=to_modes[batch.interaction])
    """

    def __init__(self, scene: Scene, robot: RobotModel, config: QueryConfig | None = None):
        self.scene = scene
        self.robot = robot
        self.config = config or default_query_config(scene.scenario)
        if robot.tcp_frame is None:
            raise QueryError(f"robot {robot.name!r} names no tcp_frame (the frame that grasps; its limits YAML)")
        throw = self.config.throw
        if throw is not None and throw.release_seed is not None and len(throw.release_seed) != robot.nq:
            raise QueryError(f"throw.release_seed has {len(throw.release_seed)} joint values; robot {robot.name!r} has {robot.nq}")
        self.base = base_pose(scene)
        self.base_inverse = inverse(self.base)
        # IK keeps its solutions ik.joint_margin inside the planning box: at the box's edge (J2, J4, J6: the
        # URDF limits) the simulator's joint-limit constraint pushes back on the controller.
        limits = robot.planning_limits
        self.ik_robot = dataclasses.replace(robot, planning_limits=dataclasses.replace(
            limits, q_max=limits.q_max - self.config.ik.joint_margin)) if self.config.ik.joint_margin > 0 else robot
        self._slots: dict[str, np.ndarray] = {}
        self._release_points: dict[tuple[str, str], np.ndarray | None] = {}

    # -- states --------------------------------------------------------------------------------
    def initial_state(self, q: torch.Tensor | None = None) -> tuple[WorldState, RobotState]:
        """The scene at time 0 and the robot at rest at ``q`` (default: all joints 0, as the authors),
        gripper open."""
        table = self.config.table
        world = WorldState.from_scene(self.scene, *((table.slot_pitch, table.slot_edge_margin, table.slot_reach)
                                                    if table is not None else ()))
        q = torch.zeros(self.robot.nq, dtype=self.robot.dtype, device=self.robot.device) if q is None else q
        return world, RobotState.at_rest(q, self.config.gripper.open_width)

    # -- look-ups ------------------------------------------------------------------------------
    def slots(self, table: str) -> np.ndarray:
        """Slot centres of a table (world xy, [K, 2]) in the order they are filled."""
        if table not in self._slots:
            if self.config.table is None:
                raise QueryError("the query config has no 'table' section")
            t = self.config.table
            self._slots[table] = table_slots(self.scene, find_table(self.scene, table), t.slot_pitch, t.slot_edge_margin,
                                             t.slot_reach)
        return self._slots[table]

    def release_point(self, bin_: Bin, box: str, world: WorldState | None = None) -> np.ndarray | None:
        """Where (world xy) ``box`` is dropped into ``bin_``: its open area nearest to the base
        (`geometry.bin_release_point`), with ``world`` at least ``bin.release_spacing`` from the boxes
        already in the bin; None when walls and overhanging surfaces cover it all."""
        occupied = () if world is None else tuple(
            (round(float(p.pose[0, 3]), 6), round(float(p.pose[1, 3]), 6))
            for name, p in sorted(world.boxes.items()) if p.where == bin_.name and name != box)
        key = (bin_.name, box, occupied)
        if key not in self._release_points:
            config = self.config.bin
            half_extent = max(self.scene.box(box).size[:2]) / 2
            self._release_points[key] = bin_release_point(
                self.scene, bin_, half_extent, config.wall_margin, config.surface_clearance,
                occupied=np.array(occupied).reshape(-1, 2), spacing=config.release_spacing)
        return self._release_points[key]

    def tcp_pose(self, q: torch.Tensor) -> np.ndarray:
        """World pose(s) of the IK frame at joint vector(s) q ([..., n] -> [..., 4, 4])."""
        pose = frame_pose(self.robot, q, self.robot.tcp_frame).detach().cpu().numpy()
        return self.base @ pose

    def clearance(self, poses: np.ndarray, world: WorldState, t0: float, t1: float, held: HeldBox | None = None,
                  exclude=()) -> tuple[float, str | None, np.ndarray | None, str | None, int]:
        """The least clearance of the gripper's hull and of ``held`` at the TCP ``poses`` [K, 4, 4] over the
        obstacles of ``world`` during [t0, t1]: (clearance m, obstacle, world point, part, index into
        ``poses``) (`sydebo.query.clearance.gripper_clearance`)."""
        return gripper_clearance(self, poses, world, t0, t1, held, exclude)

    # -- the query -----------------------------------------------------------------------------
    def expand(self, world: WorldState, robot: RobotState, actions: Sequence) -> list[MotionRequest]:
        """All children of one node: ``actions`` (pyperplan operators or names) from (world, robot)."""
        return self.evaluate([(world, robot, action) for action in actions])

    def evaluate(self, requests: Sequence[tuple[WorldState, RobotState, object]]) -> list[MotionRequest]:
        """Children of any nodes, each ``(world, robot, action)``, with one batched IK call per waypoint
        level across all of them. Returns one :class:`MotionRequest` per request, in order."""
        if not requests:
            return []
        parsed = [ParsedAction.parse(action) for _, _, action in requests]
        start_tcp = self.tcp_pose(torch.stack([robot.q for _, robot, _ in requests]))
        drafts = [Draft(p, world, robot, tcp) for p, (world, robot, _), tcp in zip(parsed, requests, start_tcp)]
        for draft in drafts:
            sketch(self, draft)
        solve_waypoints(self, drafts)
        throw_releases(self, [d for d in drafts if d.failure is None and d.throw is not None])
        clear_paths(self, drafts)
        retime(self, drafts)
        check_clearance(self, drafts)
        return assemble(self, drafts)
