"""The observed symbolic situation and the symbolic search from it, on hand-made observations."""

import math

import numpy as np
import pytest
from pyperplan.search import breadth_first_search

from sydebo.scenes import generate_clutter_scene, load_scene
from sydebo.sim.outcome import observed_place
from sydebo.sim.situation import CONFIRM_TIME, UNSUPPORTED, SymbolicSituation
from sydebo.symbolic import fact_arguments, plan_by_decomposition

from .helpers import robot_and_tables

UPRIGHT = (1.0, 0.0, 0.0, 0.0)
ON_ITS_SIDE = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # 90 degrees about x


def pose(x, y, z, quaternion=UPRIGHT):
    return np.array([x, y, z, *quaternion])


def of(box, actions):
    """The actions that name ``box``."""
    return [a for a in actions if box in fact_arguments(a)]


def without(box, actions):
    return [a for a in actions if box not in fact_arguments(a)]


def planned_actions(situation):
    """The task's actions by pyperplan, subtask by subtask (what a plan's actions are, without geometry)."""
    return [op.name for op in plan_by_decomposition(situation.task, breadth_first_search)]


@pytest.fixture(scope="module")
def conveyor():
    return load_scene("conveyor")


def test_a_box_is_placed_by_where_it_is_seen(conveyor):
    box = conveyor.box("box_0")
    x, y, z = box.position
    assert observed_place(conveyor, "box_0", pose(x, y, z)) == "belt"
    assert observed_place(conveyor, "box_0", pose(x, y, z + 0.3)) is None  # in the air
    assert observed_place(conveyor, "box_0", pose(x + 0.5, y, box.size[2] / 2)) is None  # on the floor
    side_z = conveyor.belt.top_z + box.size[1] / 2
    assert observed_place(conveyor, "box_0", pose(x, y, side_z, ON_ITS_SIDE)) is None  # tipped over
    bin_ = conveyor.bins[1]
    assert observed_place(conveyor, "box_0", pose(*bin_.centre, bin_.bottom_z + box.size[2] / 2)) == bin_.name
    # lying on its side in a bin still counts as in it
    assert observed_place(conveyor, "box_0", pose(*bin_.centre, bin_.bottom_z + 0.03, ON_ITS_SIDE)) == bin_.name


def test_a_place_change_counts_once_it_lasts(conveyor):
    situation = SymbolicSituation(conveyor)
    state = situation.state(planned_actions(situation), 0)
    seen = {box.name: pose(*box.position) for box in conveyor.boxes}
    floor = pose(0.585, -0.8, 0.085)
    assert situation.watch(0.0, state, {**seen, "box_0": floor}) == []
    assert situation.away("box_0")
    assert situation.watch(0.05, state, seen) == [] and not situation.away("box_0")  # a jolt: back on the belt
    assert situation.watch(0.1, state, {**seen, "box_0": floor}) == []
    assert situation.watch(0.1 + CONFIRM_TIME / 2, state, {**seen, "box_0": floor}) == []
    (change,) = situation.watch(0.1 + CONFIRM_TIME, state, {**seen, "box_0": floor})
    assert (change.box, change.expected, change.observed) == ("box_0", "belt", UNSUPPORTED)


def test_a_box_off_the_belt_drops_its_actions_and_names_its_goal(conveyor):
    situation = SymbolicSituation(conveyor)
    actions = planned_actions(situation)
    state = situation.state(actions, 0)
    change = situation.change("box_0", "belt", pose(0.585, -0.8, 0.085))
    result = situation.resequence(state, actions, [change])
    assert list(result.actions) == without("box_0", actions)
    assert set(result.dropped) == set(of("box_0", actions)) and len(result.dropped) >= 2
    assert list(result.unreachable) == ["(in box_0 bin_3)"]
    assert change.describe().startswith("box_0 expected on belt, seen on no surface or bin at (0.58, -0.80, 0.09) m")
    assert result.unreachable["(in box_0 bin_3)"] == "no action moves box_0 from no surface or bin"
    assert "goal (in box_0 bin_3) unreachable" in result.describe()
    # the situation acted on, the state keeps the box off the belt and the rest of the plan applies
    situation.acted_on(0, [change])
    assert "(on box_0 belt)" not in situation.state(list(result.actions), 0)
    assert situation.task.goals - {"(in box_0 bin_3)"} <= situation.state(list(result.actions), len(result.actions))


def test_a_box_knocked_into_its_bin_needs_no_more_actions(conveyor):
    situation = SymbolicSituation(conveyor)
    actions = planned_actions(situation)
    bin_ = next(b for b in conveyor.bins if b.name == "bin_3")
    change = situation.change("box_0", "belt", pose(*bin_.centre, bin_.bottom_z + 0.1))
    result = situation.resequence(situation.state(actions, 0), actions, [change])
    assert result.satisfied == ("(in box_0 bin_3)",) and not result.unreachable
    assert list(result.actions) == without("box_0", actions)


def test_a_lost_box_no_longer_blocks_the_box_behind_it():
    scene = generate_clutter_scene(2, seed=0, group_size=2)  # box_1 (black) stands in front of box_0 (red)
    situation = SymbolicSituation(scene)
    actions = planned_actions(situation)
    assert actions[0].startswith("(move-to-object") and "box_1" in fact_arguments(actions[0])
    # the approach to box_1 has begun when it is knocked off the table: the robot is ready to move again
    change = situation.change("box_1", "table_0", pose(0.6, -0.2, 0.085))
    result = situation.resequence(situation.state(actions, 1), actions[1:], [change])
    assert list(result.actions) == of("box_0", actions)
    assert not result.unreachable and not result.searched


def test_a_box_pushed_onto_another_table_is_searched_again():
    tables = [{"name": "table_a", "role": "init", "centre": [0.6, 0.2], "size": [0.2, 0.2], "top_z": 0.736},
              {"name": "table_b", "role": "init", "centre": [0.6, -0.2], "size": [0.2, 0.2], "top_z": 0.736},
              {"name": "table_c", "role": "goal", "centre": [0.0, 0.6], "size": [0.4, 0.4], "top_z": 0.736}]
    boxes = [{"name": "box_0", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [0.6, 0.2, 0.821]},
             {"name": "box_1", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [0.6, -0.25, 0.821]}]
    scene = robot_and_tables(*tables, boxes=boxes, sorting={"red": ["table_c"], "black": []}, name="two_tables")
    situation = SymbolicSituation(scene)
    actions = planned_actions(situation)
    change = situation.change("box_0", "table_a", pose(0.62, -0.16, 0.821))
    assert change.observed == "table_b"
    result = situation.resequence(situation.state(actions, 0), actions, [change])
    assert result.searched == ("(on box_0 table_c)",)
    assert any(a.startswith("(move-to-object") and a.endswith("box_0 table_b)") for a in result.actions)
    assert of("box_1", result.actions) == of("box_1", actions)
    state = situation.observed_state(situation.state(actions, 0), [change])
    for action in result.actions:
        state = situation.operators[action].apply(state)
    assert situation.task.goals <= state
