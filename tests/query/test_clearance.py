"""Clearance (sydebo.query.clearance): transfer moves keep the gripper and the carried box above tables,
belt, bins and boxes on their straight joint-space paths (checked with independent FK); a move that still
passes too low prunes its child naming the obstacle."""

from __future__ import annotations

import dataclasses

import pytest

from sydebo.query import GeometricQuery, load_query_config

from .helpers import TRANSFERS, lowest_clearance_along, pyperplan_plan, run_plan, with_side_grasps


@pytest.mark.parametrize("run", ["clutter_run", "conveyor_run"])
def test_transfer_moves_clear_tables_belt_bins_and_boxes(run, request, robot):
    """Every move to a transit or a pre-pose keeps the fingertips (and a carried box) at least the configured
    margin above whatever it passes over, on its straight joint-space path (FK here, not the query's)."""
    scene = request.getfixturevalue(run.replace("_run", ""))
    query = request.getfixturevalue(run.replace("_run", "_query"))
    margin = query.config.clearance.margin
    _, requests = request.getfixturevalue(run)
    world = query.initial_state()[0]
    checked = 0
    for req in requests:
        for seg in req.segments:
            assert seg.checked == (seg.name in TRANSFERS), (req.action.name, seg.name)  # what the planner re-checks
            if seg.name in TRANSFERS:
                lowest = lowest_clearance_along(robot, scene, world, seg, _left_out(req, seg))
                assert lowest >= margin - 1e-9, (req.action.name, seg.name, lowest)
                checked += 1
        world = req.world
    assert checked >= 12


def _left_out(request, seg) -> set:
    """The boxes a transfer move need not clear: the action's own, except on the way to a pre-grasp (only
    the final approach closes in on the box to be grasped)."""
    approaching = request.action.name.startswith("(move-to-object")
    assert seg.clears_own_box == approaching, (request.action.name, seg.name)
    return set() if approaching else {request.action.box}


def test_the_move_to_a_side_pre_grasp_clears_the_belt_box_it_goes_to_grasp(conveyor, conveyor_query, robot):
    """A side grasp's pre-grasp stands beside a belt box's path, below its top, and the box rides toward
    it: the move there must keep the gripper clear of that box at the move's start and end, or be given a
    transit (FK here)."""
    _, plan = pyperplan_plan(conveyor)
    picked = {"box_2", "box_8"}  # the planner's side grasps on this scene (the others have no IK side-on)
    requests = run_plan(conveyor_query, with_side_grasps(plan, picked))
    margin = conveyor_query.config.clearance.margin
    world, checked = conveyor_query.initial_state()[0], 0
    for req in requests:
        if req.action.name.startswith("(move-to-object-side"):
            for seg in req.segments:
                if seg.name in ("transit", "pre-grasp"):
                    for at in (seg, dataclasses.replace(seg, t_start=seg.t_start + seg.duration)):
                        lowest = lowest_clearance_along(robot, conveyor, world, at, exclude=set())
                        assert lowest >= margin - 1e-9, (req.action.name, seg.name, lowest)
                    checked += 1
        world = req.world
    assert checked >= len(picked)


def test_a_move_that_passes_too_low_is_pruned_naming_the_obstacle(clutter, robot):
    config = load_query_config("clutter")
    strict = dataclasses.replace(config, transit=None, clearance=dataclasses.replace(config.clearance, margin=0.1))
    query = GeometricQuery(clutter, robot, strict)
    world, robot_state = query.initial_state()
    requests = run_plan(query, ["(move-to-object-top iiwa box_3 table_0)", "(grasp-top iiwa box_3)",
                                "(move-to-free-table iiwa box_3 table_2)", "(release iiwa box_3 table_2)"])
    (child,) = query.expand(requests[-1].world, requests[-1].robot, ["(move-to-object-side iiwa box_1 table_0)"])
    assert not child.feasible and child.failure.waypoint == "pre-grasp"
    # the lowest pass is over the box it goes to grasp (the move to a pre-grasp clears its own box too)
    assert "mm above box_1" in child.failure.reason and "clearance margin 100 mm" in child.failure.reason
