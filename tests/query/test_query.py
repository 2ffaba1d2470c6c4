"""The whole query (sydebo.query.query) on the paper scenes' plans: every waypoint reached by IK, within the
joint limits, the requests chained in time and state, every box where the plan puts it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from .helpers import POSITION_TOL, ROTATION_TOL, pose_residual, segment, world_tcp

# moves whose gripper turns between pointing down and level (the first approach from rest, gripper up, too)
TRANSITS_IN_CLUTTER_PLAN = 4


def assert_waypoints_reached(robot, scene, requests):
    residuals = []
    for request in requests:
        for seg in request.motion_segments:
            residuals.append(pose_residual(world_tcp(robot, scene, seg.goal_q), seg.target))
    residuals = np.array(residuals)
    assert residuals[:, 0].max() <= POSITION_TOL and residuals[:, 1].max() <= ROTATION_TOL
    limit = robot.planning_limits.q_max
    for request in requests:
        for seg in request.segments:
            assert bool((seg.goal_q.abs() <= limit + 1e-12).all())
    return residuals


def test_clutter_plan_is_kinematically_feasible(clutter_run, clutter, robot):
    plan, requests = clutter_run
    assert len(plan) == 24
    residuals = assert_waypoints_reached(robot, clutter, requests)
    transits = sum(seg.name == "transit" for request in requests for seg in request.segments)
    assert transits == TRANSITS_IN_CLUTTER_PLAN
    # 12 motions of 2 waypoints (6 approaches, 6 placements), 11 with a lift, and the transits
    assert len(residuals) == 35 + transits
    for previous, request in zip(requests, requests[1:]):
        assert request.start_time == pytest.approx(previous.end_time)
        assert torch.equal(request.segments[0].start_q, previous.segments[-1].goal_q)


def test_conveyor_plan_is_kinematically_feasible(conveyor_run, conveyor, robot):
    plan, requests = conveyor_run
    assert len(plan) == 32
    assert_waypoints_reached(robot, conveyor, requests)
    verbs = [request.action.verb for request in requests]
    assert verbs.count("throw") == 2 and verbs.count("push") == 1
    final = requests[-1].world
    targets = {"box_0": "bin_3", "box_1": "bin_1", "box_2": "bin_1", "box_3": "bin_0", "box_4": "bin_0",
               "box_5": "bin_2", "box_6": "bin_2", "box_7": "bin_3", "box_8": "bin_1"}
    assert {name: final.boxes[name].where for name in targets} == targets
    for request in requests:  # every belt box is grasped where the belt has carried it by then
        if request.action.kind == "approach":
            box = conveyor.box(request.action.box)
            expected = np.array(box.position) + np.array(conveyor.belt.velocity) * request.end_time
            np.testing.assert_allclose(segment(request, "grasp").target[:2, 3], expected[:2], atol=1e-12)
    for name, bin_name in targets.items():  # and every box lies inside its bin
        bin_ = [b for b in conveyor.bins if b.name == bin_name][0]
        local = np.abs(np.array(final.boxes[name].pose[:2, 3]) - bin_.centre)
        assert local[0] < bin_.size[1] / 2 and local[1] < bin_.size[0] / 2
