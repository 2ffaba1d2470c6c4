"""Playback: where links and boxes are over a run (the replay's and the record's frames)."""

import numpy as np
import pytest
import torch

from sydebo import playback
from sydebo.kinematics import frame_pose
from sydebo.scenes import load_scene
from sydebo.spatial import yaw_pose
from sydebo.trajectory import RunData, TrajectoryError

from test_viz import Q0, Q1, moving_segment


def test_held_box_follows_the_hand_and_a_throw_flies(robot):
    scene = load_scene("clutter")
    box = scene.box("box_0")
    # hold box_0 while moving fast, then let go: it flies and lands on something
    hold = moving_segment(Q0, Q1, 0.0, 0.6, action="(throw iiwa box_0)", held_object="box_0")
    after = moving_segment(Q1, Q1, 0.6, 1.5, action="(move iiwa b b)")
    after.qd[:] = 0.0
    run = RunData([hold, after])
    times, links, boxes = playback.frames(run, scene, robot, fps=50)
    poses = boxes["box_0"]
    with torch.no_grad():
        q = np.stack([np.interp(times, run.concatenated()["t"], run.concatenated()["q"][:, j]) for j in range(7)], 1)
        hand = yaw_pose(scene.robot.position) @ frame_pose(robot, torch.from_numpy(q), robot.tcp_frame).numpy()
    held = times < 0.6 - 1e-9
    relative = np.linalg.inv(hand[held]) @ poses[held]
    np.testing.assert_allclose(relative, np.broadcast_to(relative[0], relative.shape), atol=1e-9)  # rigid
    assert np.linalg.norm(poses[held][-1, :3, 3] - box.position) > 0.1
    flight = poses[~held, :3, 3]
    assert flight[0, 2] > flight[-1, 2]  # falls
    rest = playback.rest_height(scene, flight[-1, :2], box.size[2] / 2)
    assert flight[-1, 2] == pytest.approx(rest)  # and lands
    other = boxes["box_1"]
    np.testing.assert_array_equal(other[:, :3, 3], np.broadcast_to(scene.box("box_1").position, (times.size, 3)))
    assert set(links) >= {"iiwa_link_1", "iiwa_link_7", "wsg_50_base"}


def test_belt_boxes_move_and_recorded_poses_are_followed(robot):
    scene = load_scene("conveyor")
    pose = np.tile([0.5, 0.5, 1.0, 1.0, 0.0, 0.0, 0.0], (41, 1))
    pose[:, 2] = np.linspace(1.0, 1.2, 41)
    run = RunData([moving_segment(Q0, Q1, 0.0, 2.0, object_poses={"box_3": pose})])
    times, _, boxes = playback.frames(run, scene, robot, fps=10)
    start = np.array(scene.box("box_0").position)
    velocity = np.array(scene.belt.velocity)
    np.testing.assert_allclose(boxes["box_0"][:, :3, 3], start + times[:, None] * velocity, atol=1e-12)
    np.testing.assert_allclose(boxes["box_3"][:, 2, 3], np.interp(times, run.segments[0].t, pose[:, 2]), atol=1e-12)


def test_bad_input(robot):
    scene = load_scene("clutter")
    with pytest.raises(TrajectoryError, match="box_99"):
        playback.frames(RunData([moving_segment(Q0, Q1, 0, 1, held_object="box_99")]), scene, robot)
    with pytest.raises(TrajectoryError, match="no segments"):
        playback.frames(RunData([]), scene, robot)
