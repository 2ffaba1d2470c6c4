"""Transits (sydebo.query.transits): a move that turns the gripper turns at a transit first."""

from __future__ import annotations

import numpy as np

from .helpers import run_plan


def test_a_top_to_side_move_turns_at_a_transit(clutter_query, clutter):
    """After setting a top-grasped box down on the free table, the move to a side pre-grasp turns the
    gripper from pointing down to level. It turns at a transit first: the pre-grasp raised is beyond the
    elbow's reach so close to the base, so the transit is where the move starts (the lift's pose) with the
    pre-grasp's orientation; then the gripper travels level and lowers onto the pre-grasp."""
    (child,) = run_plan(clutter_query, ["(move-to-object-top iiwa box_3 table_0)", "(grasp-top iiwa box_3)",
                                       "(move-to-free-table iiwa box_3 table_2)", "(release iiwa box_3 table_2)",
                                       "(move-to-object-side iiwa box_1 table_0)"])[-1:]
    assert [s.name for s in child.segments] == ["lift", "transit", "pre-grasp", "grasp"]
    lift, transit, pre = child.segments[:3]
    np.testing.assert_allclose(transit.target[:3, :3], pre.target[:3, :3], atol=1e-12)
    np.testing.assert_allclose(transit.target[:3, 3], lift.target[:3, 3], atol=1e-12)
    assert transit.target[2, 3] > pre.target[2, 3] + 0.2
