"""The query's outputs (sydebo.query.segments): segments chained from the parent's state and batched per
(interaction, N) for the trajectory optimiser, with per-request totals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml

from sydebo.query import GeometricQuery, QueryConfig, batch_segments, request_totals
from sydebo.query.config import QUERY_DIR

from .helpers import set_aside


def test_children_batch_by_interaction_and_knots(clutter_query):
    world, robot_state = clutter_query.initial_state()
    world = set_aside(world, ("box_1", "box_2", "box_6", "box_7"))
    actions = [f"(move-to-object-{m} iiwa {b} table_0)" for b in ("box_3", "box_4", "box_0") for m in ("top", "side")]
    children = clutter_query.expand(world, robot_state, actions)
    assert children[0].feasible and not children[4].feasible and children[5].feasible  # box_0: side only
    batches = batch_segments(children)
    rows = [(r, s) for batch in batches for r, s in batch.members]
    expected = [(r, s) for r, c in enumerate(children) if c.feasible for s, seg in enumerate(c.segments) if not seg.stationary]
    assert sorted(rows) == sorted(expected)
    for batch in batches:
        for b, (r, s) in enumerate(batch.members):
            seg = children[r].segments[s]
            assert seg.interaction == batch.interaction and seg.N == batch.N and batch.dt[b] == seg.dt
            assert torch.equal(batch.x0[b], torch.cat((seg.start_q, seg.start_qd)))
            assert torch.equal(batch.x_goal[b], torch.cat((seg.goal_q, torch.zeros(7, dtype=torch.float64))))
    # Continuity: each segment starts where the previous one ends; the first at the parent's q.
    for child in children:
        q = robot_state.q
        for seg in child.segments:
            assert torch.equal(seg.start_q, q)
            q = seg.goal_q
    totals = request_totals(batches, [torch.ones(batch.B, dtype=torch.float64) for batch in batches], len(children))
    assert totals.tolist() == [float(len(c.motion_segments)) for c in children]


def test_fixed_knots_make_one_batch_per_interaction(clutter, robot):
    data = yaml.safe_load((QUERY_DIR / "clutter.yaml").read_text())
    data["timing"]["knots_per_segment"] = 40
    query = GeometricQuery(clutter, robot, QueryConfig.from_dict(data))
    children = query.expand(*query.initial_state(), ["(move-to-object-top iiwa box_3 table_0)", "(move-to-object-side iiwa box_4 table_0)"])
    (batch,) = batch_segments(children)
    # from rest (gripper pointing up) the top grasp turns at a transit before its pre-grasp (the side one's
    # transit is out of reach: it goes straight)
    names = [s.name for c in children for s in c.segments]
    assert names == ["transit", "pre-grasp", "grasp", "pre-grasp", "grasp"]
    assert batch.N == 40 and batch.B == len(names)
    durations = [seg.duration for child in children for seg in child.segments]
    np.testing.assert_allclose(batch.dt.numpy() * 40, durations)
    margin, qd_max = query.config.timing.velocity_margin, robot.planning_limits.qd_max
    nominal_durations = [2.5, query.config.transit.descent_duration, 0.75, 2.5, 0.75]
    for duration, nominal, seg in zip(durations, nominal_durations, [s for c in children for s in c.segments]):
        # the configured duration, or just long enough for the velocity limits (dt stretches, N stays)
        needed = margin * float(((seg.goal_q - seg.start_q).abs() / qd_max).max())
        assert duration == pytest.approx(max(nominal, needed))
