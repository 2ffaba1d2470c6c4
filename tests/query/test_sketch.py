"""Sketching (sydebo.query.sketch): waypoints per action against independent geometry, belt timing of
approaches and pushes, pruning by the sketchers' own checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from sydebo.query import BoxPlacement, GeometricQuery, QueryConfig
from sydebo.query.config import QUERY_DIR

from .helpers import POSITION_TOL, ROTATION_TOL, pose_residual, segment, world_tcp


def test_missing_section_prunes_the_action_naming_it(conveyor, robot):
    data = yaml.safe_load((QUERY_DIR / "conveyor.yaml").read_text())
    del data["push"]
    query = GeometricQuery(conveyor, robot, QueryConfig.from_dict(data))
    (child,) = query.expand(*query.initial_state(), ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert not child.feasible and "'push' section" in child.failure.reason


def test_top_grasp_waypoints_sit_above_the_box_centre(clutter, clutter_query, robot):
    config = clutter_query.config.top_grasp
    (child,) = clutter_query.expand(*clutter_query.initial_state(), ["(move-to-object-top iiwa box_3 table_0)"])
    assert child.feasible
    box = clutter.box("box_3")
    grasp_point = np.array(box.position) + [0, 0, box.size[2] / 2 - config.depth]
    grasp, pre = segment(child, "grasp"), segment(child, "pre-grasp")
    np.testing.assert_allclose(grasp.target[:3, 3], grasp_point, atol=1e-12)
    np.testing.assert_allclose(pre.target[:3, 3], grasp_point + [0, 0, config.approach], atol=1e-12)
    np.testing.assert_allclose(grasp.target[:3, 0], [0, 0, -1], atol=1e-12)  # pointing down
    assert abs(grasp.target[:3, 1] @ [0, 1, 0]) == pytest.approx(1.0)  # fingers close across the box's y
    for seg in (pre, grasp):  # FK of the IK solution reaches the waypoint
        position, rotation = pose_residual(world_tcp(robot, clutter, seg.goal_q), seg.target)
        assert position <= POSITION_TOL and rotation <= ROTATION_TOL
    assert pre.interaction == grasp.interaction == "free" and grasp.gripper_width == clutter_query.config.gripper.open_width


def test_side_grasp_approaches_along_the_robot_forward_axis(clutter, clutter_query, robot):
    config = clutter_query.config.side_grasp
    world, robot_state = clutter_query.initial_state()
    (blocked,) = clutter_query.expand(world, robot_state, ["(move-to-object-side iiwa box_1 table_0)"])
    # box_3 stands in box_1's side corridor at the start: the gripper would pass through it
    assert not blocked.feasible and "box_3" in blocked.failure.reason and blocked.failure.waypoint == "pre-grasp"
    away = np.eye(4)
    away[:3, 3] = (0.0, -0.7, 0.821)  # box_3 set aside on table_2
    world = world.with_box("box_3", BoxPlacement(away, "table_2"))
    (child,) = clutter_query.expand(world, robot_state, ["(move-to-object-side iiwa box_1 table_0)"])
    assert child.feasible
    box = clutter.box("box_1")
    grasp, pre = segment(child, "grasp"), segment(child, "pre-grasp")
    np.testing.assert_allclose(grasp.target[:3, 3], np.array(box.position) + [0, 0, box.size[2] / 2 - config.depth], atol=1e-12)
    np.testing.assert_allclose(grasp.target[:3, 0], [1, 0, 0], atol=1e-12)  # level, along the base's x
    np.testing.assert_allclose(grasp.target[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(pre.target[:3, 3], grasp.target[:3, 3] - [config.approach, 0, 0], atol=1e-12)
    for seg in (pre, grasp):
        position, rotation = pose_residual(world_tcp(robot, clutter, seg.goal_q), seg.target)
        assert position <= POSITION_TOL and rotation <= ROTATION_TOL


def test_belt_box_is_grasped_where_it_is_when_the_motion_ends(conveyor, conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    later = dataclasses.replace(robot_state, time=4.0)
    for state in (robot_state, later):
        (child,) = conveyor_query.expand(world, state, ["(move-to-object-top iiwa box_0 belt)"])
        box = conveyor.box("box_0")
        t_end = child.end_time
        assert t_end >= state.time + sum(conveyor_query.config.top_grasp.durations) - 1e-9  # stretched at most
        assert t_end == pytest.approx(child.segments[-1].t_start + child.segments[-1].duration)
        expected = np.array(box.position) + np.array(conveyor.belt.velocity) * t_end
        np.testing.assert_allclose(segment(child, "grasp").target[:2, 3], expected[:2], atol=1e-12)


def test_move_to_push_waits_for_the_box_then_push_meets_it(conveyor, conveyor_query, robot):
    world, robot_state = conveyor_query.initial_state()
    (pre,) = conveyor_query.expand(world, robot_state, ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert pre.feasible
    start = segment(pre, "push-start")
    arrival = start.t_start + start.duration
    lane_y = start.target[1, 3]
    expected_wait = (lane_y - conveyor.box("box_4").position[1]) / conveyor.belt.velocity[1] - arrival
    assert pre.wait == pytest.approx(expected_wait)
    assert pre.end_time - arrival == pytest.approx(expected_wait, abs=conveyor_query.config.timing.dt)
    assert segment(pre, "wait").stationary
    (push,) = conveyor_query.expand(pre.world, pre.robot, ["(push iiwa box_4 bin_0)"])
    assert push.feasible and push.segments[0].interaction == "push"
    landed = push.world.boxes["box_4"]
    bin_0 = [b for b in conveyor.bins if b.name == "bin_0"][0]
    assert landed.where == "bin_0" and not landed.moving
    assert abs(landed.pose[0, 3] - bin_0.centre[0]) < bin_0.size[1] / 2 and abs(landed.pose[1, 3] - bin_0.centre[1]) < bin_0.size[0] / 2
    end = push.segments[0]
    position, rotation = pose_residual(world_tcp(robot, conveyor, end.goal_q), end.target)
    assert position <= POSITION_TOL and rotation <= ROTATION_TOL


def test_a_push_after_the_box_has_passed_is_pruned(conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    late = dataclasses.replace(robot_state, time=100.0)
    (child,) = conveyor_query.expand(world, late, ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert not child.feasible and "crosses the push lane" in child.failure.reason and child.wait < 0


def test_push_without_waiting_is_pruned(conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    (child,) = conveyor_query.expand(world, robot_state, ["(push iiwa box_4 bin_0)"])
    assert not child.feasible and "not in front of the gripper" in child.failure.reason
