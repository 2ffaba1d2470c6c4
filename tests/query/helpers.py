"""Helpers shared by the query tests, independent of the module under test where they check it: base pose
and frames from the scene and plain FK, straight-path clearance from FK."""

from __future__ import annotations

import math

import numpy as np
import torch
from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import greedy_best_first_search

from sydebo.kinematics import frame_pose
from sydebo.query import BoxPlacement
from sydebo.symbolic import plan_by_decomposition, problem_from_scene

POSITION_TOL, ROTATION_TOL = 5e-3, 0.05


def scene_base(scene) -> np.ndarray:
    """The robot base pose in the world, from the scene's robot position and yaw."""
    c, s = math.cos(scene.robot.yaw), math.sin(scene.robot.yaw)
    base = np.eye(4)
    base[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    base[:3, 3] = scene.robot.position
    return base


def world_frame(robot, scene, q, frame):
    """World poses [S, 4, 4] of a robot frame along joint vectors q [S, nq] (scene base pose, plain FK)."""
    return scene_base(scene) @ frame_pose(robot, q, frame).numpy()


def world_tcp(robot, scene, q) -> np.ndarray:
    """TCP pose in the world from the scene's base pose and plain FK."""
    return world_frame(robot, scene, q, "wsg_tcp")


def pose_residual(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    position = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return position, float(math.acos(max(-1.0, min(1.0, cos))))


def segment(request, name):
    (found,) = [s for s in request.segments if s.name == name]
    return found


def pyperplan_plan(scene):
    """(the task, the plan pyperplan finds for it: greedy best-first with hFF, by decomposition)."""
    task = problem_from_scene(scene).load()
    plan = plan_by_decomposition(task, lambda t: greedy_best_first_search(t, hFFHeuristic(t)))
    return task, [op.name for op in plan]


def with_side_grasps(plan, boxes):
    """The plan with the top grasps of ``boxes`` replaced by side grasps (the authors' recorded choice)."""
    result = []
    for name in plan:
        verb, *args = name[1:-1].split()
        if args[1] in boxes and verb in ("move-to-object-top", "grasp-top"):
            verb = verb.replace("top", "side")
        result.append(f"({' '.join([verb, *args])})")
    return result


def run_plan(query, actions):
    """Apply actions one after another; returns the requests (all must be feasible)."""
    world, robot_state = query.initial_state()
    requests = []
    for action in actions:
        (request,) = query.expand(world, robot_state, [action])
        assert request.feasible, str(request.failure)
        requests.append(request)
        world, robot_state = request.world, request.robot
    return requests


def set_aside(world, boxes):
    """The world with ``boxes`` moved off to table_2's far edge (out of every path)."""
    for k, name in enumerate(boxes):
        pose = np.eye(4)
        pose[:3, 3] = (-0.3 + 0.1 * k, -1.1, 0.821)
        world = world.with_box(name, BoxPlacement(pose, "table_2"))
    return world


# the moves the clearance check covers (MotionSegment.checked)
TRANSFERS = ("transit", "pre-grasp", "pre-place", "pre-release", "pre-push", "windup", "swing", "follow-through")
GRIPPER_FRAMES = ("wsg_fingertip_left", "wsg_fingertip_right", "wsg_tcp")


def over(centre, half, yaw, points):
    c, s = math.cos(yaw), math.sin(yaw)
    local = (points[:, :2] - np.asarray(centre)) @ np.array([[c, s], [-s, c]]).T
    return np.all(np.abs(local) <= half, axis=1)


def path_points(robot, scene, world, seg, samples, with_box) -> np.ndarray:
    """World points [P, 3] of the fingertips, the TCP and (``with_box``) the held box's corners along a
    segment's straight joint-space path, at ``samples`` points."""
    s = torch.linspace(0, 1, samples, dtype=torch.float64)[:, None]
    path = seg.start_q + s * (seg.goal_q - seg.start_q)
    points = [world_frame(robot, scene, path, frame)[:, :3, 3] for frame in GRIPPER_FRAMES]
    if with_box:
        tcp = world_tcp(robot, scene, path)
        size = np.array(scene.box(world.held.name).size)
        for corner in np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size / 2:
            points.append((tcp @ world.held.grasp @ np.r_[corner, 1.0])[:, :3])
    return np.concatenate(points)


def lowest_clearance_along(robot, scene, world, seg, exclude, samples=41):
    """Independent FK along the straight joint-space path of a segment: the least height of the fingertips
    (and the held box's corners in a hold move) above the table tops, the belt, the bin rims and the other
    boxes' tops they pass over (inf: over nothing)."""
    carrying = seg.interaction in ("hold", "throw") and world.held is not None  # the box leaves at the swing's end
    points = path_points(robot, scene, world, seg, samples, with_box=carrying)
    obstacles = [(t.centre, np.array(t.size) / 2, t.yaw, t.top_z) for t in scene.surfaces()]
    obstacles += [(b.centre, np.array(b.size[:2]) / 2, b.yaw, b.bottom_z + b.size[2]) for b in scene.bins]
    for name, placement in world.boxes.items():
        if name in exclude or placement.where == "gripper":
            continue
        pose, size = placement.pose_at(seg.t_start), scene.box(name).size
        obstacles.append((pose[:2, 3], np.array(size[:2]) / 2, math.atan2(pose[1, 0], pose[0, 0]), pose[2, 3] + size[2] / 2))
    lowest = math.inf
    for centre, half, yaw, top in obstacles:
        inside = over(centre, half, yaw, points)
        if inside.any():
            lowest = min(lowest, float((points[inside, 2] - top).min()))
    return lowest
