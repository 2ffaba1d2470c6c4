"""Timing (sydebo.query.timing): the push wait, and motions stretched to the velocity limits after IK with
what depends on their end (waits, belt-box targets) following."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from sydebo.query import GeometricQuery, QueryConfig, push_wait
from sydebo.query.config import QUERY_DIR

from .helpers import POSITION_TOL, ROTATION_TOL, pose_residual, segment, world_tcp


def test_push_wait_reproduces_the_recorded_example():
    # notes §7.2: box_4 2.05 m upstream of the push lane, belt 0.033 m/s, gripper in place at 36.5 s.
    wait = push_wait((0.655, -1.6, 0.846), 0.0, (0.8, 0.45, 0.0), (0.0, 0.033, 0.0), 36.5)
    assert wait == pytest.approx(2.05 / 0.033 - 36.5) and round(wait, 2) == 25.62


def stretchable(request):
    """The free and hold motions of a request that the query times from the velocity limits (a throw's swing
    and follow-through keep their timing)."""
    names = [s.name for s in request.segments]
    timed = names.index("swing") if "swing" in names else len(names)
    return [s for i, s in enumerate(request.segments) if i < timed and not s.stationary and s.interaction in ("free", "hold")]


def slowest_joint_time(robot, seg) -> float:
    """max_j |Δq_j| / qd_max_j: the least time the segment could take at the velocity limits."""
    return float(((seg.goal_q - seg.start_q).abs() / robot.planning_limits.qd_max).max())


def assert_consistent_times(requests):
    """Segments follow each other without gaps, requests too; the state after a request is at its end."""
    t = requests[0].start_time
    for request in requests:
        assert request.start_time == pytest.approx(t, abs=1e-9)
        for seg in request.segments:
            assert seg.t_start == pytest.approx(t, abs=1e-9)
            t = seg.t_start + seg.duration
        assert request.end_time == pytest.approx(t, abs=1e-9) and request.robot.time == pytest.approx(t, abs=1e-9)
        held = request.world.held
        if held is not None:  # the carried box's placement is dated at the end of the request
            assert request.world.boxes[held.name].time == pytest.approx(t, abs=1e-9)


@pytest.mark.parametrize("run", ["clutter_run", "conveyor_run"])
def test_paper_plans_meet_the_velocity_bound_with_the_margin(run, request, robot):
    _, requests = request.getfixturevalue(run)
    query = request.getfixturevalue(run.replace("_run", "_query"))
    margin = query.config.timing.velocity_margin
    assert margin == 1.5
    for req in requests:  # (that stretching happens is tested with larger margins below)
        for seg in stretchable(req):
            needed = margin * slowest_joint_time(robot, seg)
            assert seg.duration >= needed * (1 - 1e-9), (req.action.name, seg.name, seg.duration, needed)
    assert_consistent_times(requests)


def test_throw_keeps_its_swing_and_follow_through_timing(conveyor_run, conveyor_query):
    _, requests = conveyor_run
    throws = [r for r in requests if r.action.verb == "throw"]
    assert len(throws) == 2
    for throw in throws:
        swing, follow = segment(throw, "swing"), segment(throw, "follow-through")
        assert (swing.duration, follow.duration) == pytest.approx(conveyor_query.config.throw.durations[1:])
        assert throw.throw.time == pytest.approx(swing.t_start + swing.duration)


def slow_config(name, margin):
    data = yaml.safe_load((QUERY_DIR / f"{name}.yaml").read_text())
    data["timing"]["velocity_margin"] = margin
    return QueryConfig.from_dict(data)


def test_a_larger_margin_stretches_motions_to_exactly_the_knots_it_needs(clutter, clutter_query, robot):
    query = GeometricQuery(clutter, robot, slow_config("clutter", 6.0))
    action = "(move-to-object-top iiwa box_3 table_0)"
    (nominal,) = clutter_query.expand(*clutter_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    dt = query.config.timing.dt
    for fast_seg, slow_seg in zip(nominal.segments, slow.segments):
        needed = 6.0 * slowest_joint_time(robot, slow_seg)
        assert slow_seg.N == max(round(fast_seg.duration / dt), math.ceil(needed / dt - 1e-9))
    assert slow.end_time > nominal.end_time + 1.0
    assert_consistent_times([slow])


def test_stretched_belt_approach_is_aimed_at_the_new_end_time(conveyor, conveyor_query, robot):
    """A longer approach ends later, when the belt has carried the box farther: the grasp is aimed at the box
    there and solved again."""
    query = GeometricQuery(conveyor, robot, slow_config("conveyor", 4.0))
    action = "(move-to-object-top iiwa box_0 belt)"
    (nominal,) = conveyor_query.expand(*conveyor_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    assert slow.feasible and slow.end_time > nominal.end_time + 0.5
    box = conveyor.box("box_0")
    expected = np.array(box.position) + np.array(conveyor.belt.velocity) * slow.end_time
    grasp = segment(slow, "grasp")
    np.testing.assert_allclose(grasp.target[:2, 3], expected[:2], atol=1e-12)
    position, rotation = pose_residual(world_tcp(robot, conveyor, grasp.goal_q), grasp.target)
    assert position <= POSITION_TOL and rotation <= ROTATION_TOL
    for seg in stretchable(slow):
        assert seg.duration >= 4.0 * slowest_joint_time(robot, seg) * (1 - 1e-9)
    (grasped,) = query.expand(slow.world, slow.robot, ["(grasp-top iiwa box_0)"])
    assert grasped.feasible  # the gripper is at the box when the motion ends


def test_stretched_push_approach_waits_less(conveyor, conveyor_query, robot):
    query = GeometricQuery(conveyor, robot, slow_config("conveyor", 4.0))
    action = "(move-to-push iiwa box_4 bin_0 belt)"
    (nominal,) = conveyor_query.expand(*conveyor_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    arrival = lambda r: segment(r, "push-start").t_start + segment(r, "push-start").duration  # noqa: E731
    assert arrival(slow) > arrival(nominal) + 1.0
    assert slow.wait == pytest.approx(nominal.wait - (arrival(slow) - arrival(nominal)))
    assert slow.end_time == pytest.approx(nominal.end_time, abs=query.config.timing.dt)  # the box arrives then
