"""The throw (sydebo.query.throw): the release lands the box in the far bin, within the velocity box and
clear of the belt; a release through the belt and a bad release seed are named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from sydebo.query import GeometricQuery, QueryError, load_query_config

from .helpers import lowest_clearance_along, path_points, run_plan, segment, world_tcp


def test_throw_release_lands_the_box_in_the_far_bin(conveyor, conveyor_query, robot):
    world, robot_state = conveyor_query.initial_state()
    for action in ("(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)"):
        (request,) = conveyor_query.expand(world, robot_state, [action])
        world, robot_state = request.world, request.robot
    (throw,) = conveyor_query.expand(world, robot_state, ["(throw iiwa box_0 bin_3)"])
    assert throw.feasible and [s.interaction for s in throw.segments] == ["hold", "hold", "throw", "free", "free"]
    landing = throw.segments[-1]  # the arm waits, still, until the box rests in the bin
    assert landing.name == "landing" and landing.stationary
    release = throw.throw
    # Independent ballistic integration (semi-implicit Euler, 0.1 ms) until the box falls to rim height.
    position, velocity, t, dt = release.position.copy(), release.velocity.copy(), 0.0, 1e-4
    bin_3 = [b for b in conveyor.bins if b.name == "bin_3"][0]
    while position[2] > bin_3.rim_z or velocity[2] > 0:
        velocity[2] -= 9.81 * dt
        position += velocity * dt
        t += dt
    assert np.linalg.norm(position - release.target) < 0.01 and t == pytest.approx(release.flight_time, abs=1e-3)
    assert abs(position[0] - bin_3.centre[0]) < bin_3.size[1] / 2 and abs(position[1] - bin_3.centre[1]) < bin_3.size[0] / 2
    # The release joint velocity moves the box centre (carried rigidly by the TCP) at the launch velocity.
    grasp = world.held.grasp
    eps = 1e-6
    ahead = (world_tcp(robot, conveyor, release.q + eps * release.qd) @ grasp)[:3, 3]
    behind = (world_tcp(robot, conveyor, release.q - eps * release.qd) @ grasp)[:3, 3]
    np.testing.assert_allclose((ahead - behind) / (2 * eps), release.velocity, atol=1e-4)
    swing, follow = segment(throw, "swing"), segment(throw, "follow-through")
    assert torch.equal(swing.goal_qd, release.qd) and torch.equal(follow.start_qd, release.qd)
    assert swing.gripper_width < follow.gripper_width  # the gripper opens at the release
    assert throw.world.boxes["box_0"].where == "bin_3" and throw.world.held is None and not throw.robot.at_contact
    # inside the velocity box, and placed for a uniform acceleration over the swing and deceleration after it
    limits = robot.planning_limits
    assert float((release.qd.abs() / limits.qd_max).max()) == pytest.approx(release.speed_ratio, rel=1e-9)
    assert release.speed_ratio <= conveyor_query.config.throw.max_speed_ratio
    windup = segment(throw, "windup")
    torch.testing.assert_close(windup.goal_q, release.q - release.qd * swing.duration / 2)
    torch.testing.assert_close(follow.goal_q, release.q + release.qd * follow.duration / 2)
    assert bool((follow.goal_q.abs() <= limits.q_max).all()) and bool((windup.goal_q.abs() <= limits.q_max).all())
    # clear of the belt (and bins, boxes) along lift -> wind-up, the swing and the follow-through: independent
    # FK of the fingertips, the TCP and (until the release) the held box's corners on the straight paths
    margin = conveyor_query.config.clearance.margin
    lowest = {name: lowest_clearance_along(robot, conveyor, world, segment(throw, name), {"box_0"}, samples=101)
              for name in ("windup", "swing", "follow-through")}
    assert min(lowest.values()) >= margin - 1e-9, lowest
    assert lowest["swing"] > 0.05  # the grid's choice clears the belt by 63 mm (data/query/conveyor.yaml)
    belt = conveyor.belt
    for name in ("windup", "swing"):  # explicitly: nothing of gripper or box below the belt top over the belt
        points = path_points(robot, conveyor, world, segment(throw, name), samples=101, with_box=True)
        on_belt = np.abs(points[:, 0] - belt.centre[0]) <= belt.size[0] / 2
        assert on_belt.any() and points[on_belt, 2].min() >= belt.top_z + margin, name


def test_a_throw_through_the_belt_is_pruned_naming_it(conveyor, robot):
    """A release chosen for the speed ratio alone (0.90 m, 0.20 m, -1.0 rad; 1.0 rad launch; 1 s swing)
    swings box_0 under the belt top: the clearance check prunes it."""
    config = load_query_config("conveyor")
    ratio_only = dataclasses.replace(config.throw, release=dataclasses.replace(config.throw.release, radius=0.90, height=0.20),
                                     launch_angle=1.0, durations=(2.0, 1.0, 1.0),
                                     release_seed=(0.18, 1.15, -0.57, -0.68, 0.65, 0.84, -0.22))
    query = GeometricQuery(conveyor, robot, dataclasses.replace(config, throw=ratio_only))
    requests = run_plan(query, ["(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)"])
    (child,) = query.expand(requests[-1].world, requests[-1].robot, ["(throw iiwa box_0 bin_3)"])
    assert not child.feasible and child.failure.waypoint in ("windup", "swing")
    assert "above belt" in child.failure.reason and "clearance margin 20 mm" in child.failure.reason


def test_release_seed_of_the_wrong_length_is_named(conveyor, robot):
    config = load_query_config("conveyor")
    bad = dataclasses.replace(config, throw=dataclasses.replace(config.throw, release_seed=(0.0, 1.0)))
    with pytest.raises(QueryError, match="release_seed has 2 joint values"):
        GeometricQuery(conveyor, robot, bad)
