"""Batched waypoint IK (sydebo.query.ik): waypoints out of reach prune their child naming the waypoint, its
pose and the residual; solutions keep off the joint limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sydebo.query import BoxPlacement, GeometricQuery

from .helpers import POSITION_TOL, set_aside


def test_far_box_is_pruned_with_action_waypoint_pose_and_residual(clutter_query):
    world, robot_state = clutter_query.initial_state()
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.821)  # 2 m in front of the base
    world = world.with_box("box_3", BoxPlacement(far, "table_0"))
    (child,) = clutter_query.expand(world, robot_state, ["(move-to-object-top iiwa box_3 table_0)"])
    failure = child.failure
    assert not child.feasible and child.segments == () and child.world is None
    assert failure.action == "(move-to-object-top iiwa box_3 table_0)" and failure.waypoint == "pre-grasp"
    assert failure.pose[0, 3] == pytest.approx(2.0) and failure.position_error > 0.5
    assert "pre-grasp" in str(failure) and "2.000" in str(failure) and "residual" in str(failure)


def test_far_boxes_are_out_of_top_grasp_reach_but_side_grasps_work(clutter_query):
    """box_0 and box_5 stand 0.84-0.87 m from the base: beyond a vertical gripper's reach, which is why
    the authors grasped them from the side (once the boxes in their side corridors are gone: with them the
    gripper's pre-grasp overlaps them and the clearance check prunes it)."""
    world, robot_state = clutter_query.initial_state()
    world = set_aside(world, ("box_1", "box_2", "box_6", "box_7"))
    actions = [f"(move-to-object-{mode} iiwa {box} table_0)" for box in ("box_0", "box_5") for mode in ("top", "side")]
    top_0, side_0, top_5, side_5 = clutter_query.expand(world, robot_state, actions)
    assert not top_0.feasible and not top_5.feasible and side_0.feasible and side_5.feasible
    assert top_0.failure.position_error > POSITION_TOL


def test_the_step_rule_comes_from_the_config(clutter, clutter_query, robot):
    """``ik.step_rule`` reaches the solver: the top approach to box_3 (first in the clutter) is solved
    under both rules, to other joint values: from the same starts the rules end at other points of the
    7-DOF arm's self-motion (joints 1 and 3 apart by up to 1.5 rad), which is why they give other plans."""
    config = clutter_query.config
    projected = GeometricQuery(clutter, robot, dataclasses.replace(
        config, ik=dataclasses.replace(config.ik, step_rule="projected")))
    assert config.ik.step_rule == "descent"
    action = ["(move-to-object-top iiwa box_3 table_0)"]
    children = [query.expand(*query.initial_state(), action)[0] for query in (clutter_query, projected)]
    assert all(child.feasible for child in children)
    goals = [torch.stack([seg.goal_q for seg in child.motion_segments]) for child in children]
    assert (goals[0] - goals[1]).abs().amax(0)[[0, 2]].min().item() > 0.5


def test_ik_keeps_off_the_joint_limits(clutter_run, clutter_query, robot):
    _, requests = clutter_run
    bound = robot.planning_limits.q_max - clutter_query.config.ik.joint_margin
    for req in requests:
        for seg in req.motion_segments:
            assert bool((seg.goal_q.abs() <= bound + 1e-9).all()), (req.action.name, seg.name)
