"""Bending a grasp (sydebo.sim.Deformer): the gripper meets the box where it is, the rest of the plan is
kept, and the bent motion stays within the robot's limits (FK and limits checked here)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sydebo.kinematics import frame_pose
from sydebo.sim.deform import Deformer
from sydebo.spatial import yaw_pose


def _tcp(robot, scene, q):
    with torch.no_grad():
        base = yaw_pose(scene.robot.position, scene.robot.yaw)
        return base @ frame_pose(robot, torch.from_numpy(q), robot.tcp_frame).numpy()


@pytest.mark.parametrize("shift", [(0.0, 0.15, 0.0), (0.02, 0.05, 0.0), (-0.02, 0.0, 0.0)])
def test_a_bent_grasp_meets_the_moved_box_and_keeps_the_rest_of_the_plan(upstream_scene, upstream_plan, robot, shift):
    """The one-box belt plan's top grasp, the box 15 cm downstream (the belt 20 % fast), or a few cm off."""
    scene, segments = upstream_scene, list(upstream_plan.segments)
    index = next(i for i, s in enumerate(segments) if s.action.startswith("(grasp"))
    approach, grasp, after = segments[index - 1: index + 2]
    start = approach.t_start + 1.0
    bent = Deformer(robot, scene).bend([approach, grasp, after], start, np.array(shift))
    assert bent is not None
    new_approach, new_grasp, new_after = bent
    # the gripper closes where the box now is, the whole grasp long
    moved = _tcp(robot, scene, new_grasp.q)[:, :3, 3] - _tcp(robot, scene, grasp.q)[:, :3, 3]
    np.testing.assert_allclose(moved, np.broadcast_to(shift, moved.shape), atol=2e-4)
    # before the bend starts and after the lift's end nothing changes
    early = approach.t <= start
    np.testing.assert_array_equal(new_approach.q[early], approach.q[early])
    lift_end = after.info["pieces"][0]["N"]
    np.testing.assert_allclose(new_after.q[lift_end:], after.q[lift_end:], atol=1e-12)
    for segment in bent:  # within the URDF's joint range and speed
        assert np.all(np.abs(segment.qd) <= robot.velocity_limit.numpy())
        assert np.all((segment.q >= robot.q_lower.numpy()) & (segment.q <= robot.q_upper.numpy()))
        assert np.all(np.isfinite(segment.tau))


def test_a_bend_out_of_reach_or_too_fast_is_refused(upstream_scene, upstream_plan, robot):
    segments = list(upstream_plan.segments)
    index = next(i for i, s in enumerate(segments) if s.action.startswith("(grasp"))
    triple = segments[index - 1: index + 2]
    deformer = Deformer(robot, upstream_scene)
    assert deformer.bend(triple, triple[0].t_start + 1.0, np.array([0.8, 0.0, 0.0])) is None  # beyond the reach
    late = triple[0].t_end - 1.1  # 0.1 s before the final descent: too little time to get there
    assert deformer.bend(triple, late, np.array([0.0, 0.05, 0.0])) is None
