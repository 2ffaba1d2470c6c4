"""Playback: where the robot's links and the scene's boxes are at any time of a run (world frame).

The frames a replay animates (`sydebo.viz`) and a run record stores as ``/tf`` (`sydebo.records`):

* links: every URDF link with visuals, by forward kinematics of the run's joint trajectory (linearly
  interpolated between knots) and the scene's robot base pose;
* boxes, by these rules, in order: a box a segment records in ``object_poses`` follows those poses; a
  box a segment holds (``held_object``) moves rigidly with the TCP from where it was when the hold
  began; a box released faster than ``throw_speed`` flies ballistically (`sydebo.ballistics`) from
  where and how it left the hand until it comes down on a table, the belt, a bin's bottom or the
  floor; an untouched belt box moves with the belt; every other box stays where it is.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .ballistics import flight_position
from .kinematics import frame_pose
from .robot import STANDARD_GRAVITY, RobotModel, load_robot, urdf_shapes
from .scenes import BIN_WALL
from .spatial import quaternion_to_matrix, yaw_pose
from .trajectory import RunData, TrajectoryError, as_rundata

DEFAULT_FPS = 25.0
THROW_SPEED = 0.3  # m/s: a box released faster than this flies


def link_poses(robot: RobotModel, scene, q: np.ndarray) -> dict[str, np.ndarray]:
    """World poses [F, 4, 4] of every URDF link that has visuals, at joint positions ``q`` [F, n]."""
    base = yaw_pose(scene.robot.position, scene.robot.yaw)
    links = sorted({shape.link for shape in urdf_shapes(robot.urdf_path, "visual")})
    with torch.no_grad():
        qt = torch.as_tensor(q, dtype=torch.float64)
        return {link: base @ frame_pose(robot, qt, link).numpy() for link in links}


def rest_height(scene, xy, half_height: float) -> float:
    """Centre height at which a falling box of half height ``half_height`` lands at ``xy``."""
    best = half_height  # the floor
    for surface in scene.surfaces():
        if surface.contains_xy(xy):
            best = max(best, surface.top_z + half_height)
    for bin_ in scene.bins:
        local = (np.asarray(xy) - bin_.centre) @ np.array([[math.cos(bin_.yaw), math.sin(bin_.yaw)],
                                                           [-math.sin(bin_.yaw), math.cos(bin_.yaw)]]).T
        if np.all(np.abs(local) <= np.array(bin_.size[:2]) / 2):
            best = max(best, bin_.bottom_z + BIN_WALL + half_height)
    return best


def _active_segments(run: RunData, times: np.ndarray) -> np.ndarray:
    """Per time, the index of the segment running then (-1 between segments)."""
    starts = np.array([s.t_start for s in run.segments])
    ends = np.array([s.t_end for s in run.segments])
    index = np.searchsorted(starts, times, side="right") - 1
    return np.where((index >= 0) & (times <= ends[np.clip(index, 0, None)] + 1e-12), index, -1)


def box_poses(run: RunData, scene, times: np.ndarray, hand: np.ndarray, throw_speed: float = THROW_SPEED
              ) -> dict[str, np.ndarray]:
    """World poses [F, 4, 4] of every box at ``times`` [F], given the TCP's world poses ``hand`` [F, 4, 4]
    (the rules of the module docstring)."""
    names = {box.name for box in scene.boxes}
    for segment in run.segments:
        unknown = ({segment.held_object} - {None} | set(segment.object_poses)) - names
        if unknown:
            raise TrajectoryError(f"segment {segment.action!r} moves {sorted(unknown)}, which scene {scene.name!r} lacks")
    active = _active_segments(run, times)
    return {box.name: _box_track(run, scene, box, times, active, hand, throw_speed) for box in scene.boxes}


def _box_track(run, scene, box, times, active, hand, throw_speed) -> np.ndarray:
    on_belt = scene.belt is not None and scene.support_of(box) is scene.belt
    pose = yaw_pose(box.position, box.yaw)
    moved, attached, relative, launch, flying = False, False, None, None, False
    previous = pose.copy()
    poses = np.empty((times.size, 4, 4))
    for f, t in enumerate(times):
        segment = run.segments[active[f]] if active[f] >= 0 else None
        if segment is not None and box.name in segment.object_poses:
            recorded = segment.object_poses[box.name]
            k = min(int(np.searchsorted(segment.t, t, side="right")) - 1, segment.t.size - 1)
            pose = np.eye(4)
            pose[:3, :3] = quaternion_to_matrix(torch.from_numpy(recorded[max(k, 0), 3:])).numpy()
            pose[:3, 3] = [np.interp(t, segment.t, recorded[:, j]) for j in range(3)]
            moved, attached, flying = True, False, False
        elif segment is not None and segment.held_object == box.name:
            if not attached:
                relative = np.linalg.inv(hand[f]) @ pose
                attached = True
            pose = hand[f] @ relative
            moved, flying = True, False
        else:
            if attached:  # just released: a fast box flies from where and how it left the hand
                attached = False
                released = times[f - 1] if f > 0 else t
                velocity = (pose[:3, 3] - previous[:3, 3]) / max(t - released, 1e-12)
                flying = np.linalg.norm(velocity) > throw_speed
                launch = (pose[:3, 3].copy(), velocity, released)
            if flying:
                start, velocity, released = launch
                position = flight_position(start, velocity, np.asarray(t - released), STANDARD_GRAVITY)
                rest = rest_height(scene, position[:2], box.size[2] / 2)
                if position[2] <= rest:
                    position[2], flying = rest, False
                pose = pose.copy()
                pose[:3, 3] = position
            elif not moved and on_belt:
                pose = yaw_pose(scene.box_position_at(box.name, float(t)), box.yaw)
        previous = poses[f - 1] if f > 0 else pose
        poses[f] = pose
    return poses


def frames(run, scene, robot: RobotModel | None = None, fps: float = DEFAULT_FPS, throw_speed: float = THROW_SPEED):
    """``(times [F], link poses {link: [F, 4, 4]}, box poses {box: [F, 4, 4]})`` of a run (a `RunData` or
    a plan) in ``scene`` at ``fps`` frames per second of plan time."""
    run = as_rundata(run)
    if not run.segments:
        raise TrajectoryError("the run has no segments to play back")
    robot = robot or load_robot(scene.robot.model)
    series = run.concatenated()
    times = np.arange(series["t"][0], series["t"][-1] + 1e-9, 1.0 / fps)
    q = np.stack([np.interp(times, series["t"], series["q"][:, j]) for j in range(robot.nq)], 1)
    links = link_poses(robot, scene, q)
    with torch.no_grad():
        tcp = frame_pose(robot, torch.from_numpy(q), robot.tcp_frame).numpy()
    hand = yaw_pose(scene.robot.position, scene.robot.yaw) @ tcp
    return times, links, box_poses(run, scene, times, hand, throw_speed)
