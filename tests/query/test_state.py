"""World state along the query (sydebo.query.state): table slots per branch, copy-on-write, read-only."""

from __future__ import annotations

import numpy as np
import pytest

from .helpers import POSITION_TOL


def grasped(query, box, mode="top"):
    world, robot_state = query.initial_state()
    for action in (f"(move-to-object-{mode} iiwa {box} table_0)", f"(grasp-{mode} iiwa {box})"):
        (request,) = query.expand(world, robot_state, [action])
        assert request.feasible, request.failure
        world, robot_state = request.world, request.robot
    return world, robot_state


def test_table_slots_are_independent_across_branches(clutter_query):
    world, robot_state = grasped(clutter_query, "box_3")
    first, second = clutter_query.expand(world, robot_state, ["(move-to-free-table iiwa box_3 table_2)"] * 2)
    assert first.world.occupied_slots["table_2"] == second.world.occupied_slots["table_2"] == {0}
    assert "table_2" not in world.occupied_slots  # the parent is untouched
    assert world.held.destination is None and first.world.held.destination == ("table_2", 0)
    with pytest.raises(ValueError):
        world.boxes["box_3"].pose[0, 3] = 0.0  # placements are read-only


def test_table_slots_are_never_reused_along_a_branch(clutter_run, clutter_query, clutter):
    plan, requests = clutter_run
    final = requests[-1].world
    table_2 = [t for t in clutter.tables if t.name == "table_2"][0]
    slots = clutter_query.slots("table_2")
    placed = {name: p for name, p in final.boxes.items() if p.where == "table_2"}
    assert set(placed) == {"box_1", "box_2", "box_3", "box_4"}
    assert len({p.slot for p in placed.values()}) == 4 == len(final.occupied_slots["table_2"])
    for placement in placed.values():  # resting on the table, at its slot (to the IK tolerance)
        assert placement.pose[2, 3] == pytest.approx(table_2.top_z + clutter.box("box_1").size[2] / 2)
        assert np.linalg.norm(placement.pose[:2, 3] - slots[placement.slot]) < 2 * POSITION_TOL
        assert table_2.contains_xy(placement.pose[:2, 3])
    assert {final.boxes[b].where for b in ("box_0", "box_5")} == {"table_1"}
