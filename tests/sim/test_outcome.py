"""The outcome of an execution: goals judged on hand-made simulated states, boxes the plan did not
move, the contact windows; a gripper grazing a table; the two-box plan executed on MuJoCo."""

import math

import numpy as np
import pandas as pd
import pytest
import torch

pytest.importorskip("mujoco")

from sydebo import sim  # noqa: E402
from sydebo.kinematics import frame_pose  # noqa: E402
from sydebo.scenes import BIN_WALL, generate_clutter_scene, load_scene  # noqa: E402
from sydebo.trajectory import RunData, Segment  # noqa: E402

from .helpers import ROBOT_BASE, TABLE_TOP, robot_and_tables  # noqa: E402

RED = (0.06, 0.06, 0.17)
STILL = np.zeros(6)


def pose(x, y, z, roll=0.0, yaw=0.0):
    """World pose (xyz, quaternion w, x, y, z) turned by ``yaw`` about z, then by ``roll`` about x."""
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return np.array([x, y, z, cy * cr, cy * sr, sy * sr, sy * cr])


def tilted_resting_z(top, tilt):
    """Centre height of the red block resting on a corner edge, tilted by ``tilt`` about x."""
    return top + math.cos(tilt) * RED[2] / 2 + math.sin(tilt) * RED[1] / 2


# ------------------------------------------------------------------------------------------------
# Goals on hand-made states
# ------------------------------------------------------------------------------------------------
ON_GOAL = "(on box_0 table_1)"  # clutter: table_1 centred at (0, 0.762), 0.7112 x 0.762, top 0.736


@pytest.mark.parametrize("state, satisfied, detail", [
    (pose(0.1, 0.7, TABLE_TOP + 0.085), True, "resting on table_1: tilt 0.0 degrees"),
    (pose(0.1, 0.7, TABLE_TOP + 0.085, yaw=2.0), True, "resting on table_1"),  # any yaw
    (pose(0.3556 + 0.01, 0.7, TABLE_TOP + 0.085), False, "centre 1.0 cm outside table_1's top"),  # over the edge
    (pose(0.3556 - 0.01, 0.7, TABLE_TOP + 0.085), True, "resting on table_1"),  # just inside it
    (pose(0.1, 0.7, TABLE_TOP + 0.03, roll=math.pi / 2), False, "tilted 90 degrees"),  # tipped over on its side
    (pose(0.1, 0.7, tilted_resting_z(TABLE_TOP, math.radians(11)), roll=math.radians(11)), False, "tilted 11 degrees"),
    (pose(0.1, 0.7, tilted_resting_z(TABLE_TOP, math.radians(9)), roll=math.radians(9)), True, "tilt 9.0 degrees"),
    (pose(0.1, 0.7, 0.085), False, "lowest corner -73.6 cm from table_1's top"),  # on the floor under it
    (pose(0.1, 0.7, TABLE_TOP + 0.17 + 0.085), False, "lowest corner +17.0 cm from table_1's top"),  # on another box
    (pose(0.1, -0.7, TABLE_TOP + 0.085), False, "outside table_1's top"),  # resting on another table
])
def test_on_a_table(state, satisfied, detail):
    scene = load_scene("clutter")
    holds, why = sim.goal_holds(ON_GOAL, scene, state, STILL)
    assert holds is satisfied and detail in why, why


def test_a_moving_box_does_not_rest():
    scene = load_scene("clutter")
    state = pose(0.1, 0.7, TABLE_TOP + 0.085)
    assert sim.goal_holds(ON_GOAL, scene, state, [0.0, 0.009, 0.0, 0.0, 0.0, 0.0])[0]
    holds, why = sim.goal_holds(ON_GOAL, scene, state, [0.0, 0.02, 0.0, 0.0, 0.0, 0.0])
    assert not holds and why == "moving at 2.0 cm/s"


IN_GOAL = "(in box_0 bin_0)"  # conveyor: bin_0 at (0.9, 0.55), bottom 0.5045, 0.49 x 0.63 x 0.21 turned 90 degrees
BIN_FLOOR = 0.5045 + BIN_WALL


@pytest.mark.parametrize("state, satisfied, detail", [
    (pose(0.9, 0.55, BIN_FLOOR + 0.085), True, "resting in bin_0"),
    (pose(1.1, 0.7, BIN_FLOOR + 0.03, roll=math.pi / 2), True, "resting in bin_0"),  # on its side, in a corner
    (pose(0.9 + 0.31, 0.55, BIN_FLOOR + 0.085), False, "centre 0.5 cm outside bin_0's walls"),  # in the wall (x: 0.63 long)
    (pose(0.9, 0.55 + 0.24, BIN_FLOOR + 0.085), False, "centre 0.5 cm outside bin_0's walls"),  # y: 0.49 wide
    (pose(0.9, 0.55, 0.5045 + 0.21 + 0.085), False, "not between bin_0's bottom"),  # on the rim's level
    (pose(0.9, 0.0, BIN_FLOOR + 0.085), False, "outside bin_0's walls"),  # in bin_1
])
def test_in_a_bin(state, satisfied, detail):
    holds, why = sim.goal_holds(IN_GOAL, load_scene("conveyor"), state, STILL)
    assert holds is satisfied and detail in why, why


def test_unknown_goals_are_refused():
    scene = load_scene("clutter")
    with pytest.raises(sim.SimError, match="only"):
        sim.goal_holds("(holding iiwa box_0)", scene, pose(0, 0, 1), STILL)
    with pytest.raises(sim.SimError, match="has no table 'table_9'"):
        sim.goal_holds("(on box_0 table_9)", scene, pose(0, 0, 1), STILL)


# ------------------------------------------------------------------------------------------------
# Boxes and contacts of a hand-made execution
# ------------------------------------------------------------------------------------------------
def still_segment(action, t0, t1, held=None, **kwargs):
    """A segment whose arm does not move (the outcome reads only its times, action and boxes)."""
    return Segment(action, [t0, t1], np.zeros((2, 7)), np.zeros((2, 7)), np.zeros((1, 7)), held_object=held, **kwargs)


def two_box_execution():
    """The two-box scene, a hand-made plan carrying box_0 to its goal table, and the state it leaves."""
    scene = generate_clutter_scene(2, seed=0, group_size=2)  # box_0 (red, goal table_1) behind box_1 (black)
    placed = pose(0.05, 0.65, TABLE_TOP + 0.085 + 0.005)  # the plan's place pose: 5 mm above the table
    run = RunData([still_segment("(grasp-side iiwa box_0)", 0.0, 1.0),
                   still_segment("(move-to-goal-table iiwa box_0 table_1)", 1.0, 2.0, held="box_0"),
                   still_segment("(release iiwa box_0 table_1)", 2.0, 3.0, held="box_0",
                                 object_poses={"box_0": [placed, placed]}),
                   still_segment("(move-to-object-top iiwa box_1 table_0)", 3.5, 4.0)])
    poses = {"box_0": pose(0.05, 0.65, TABLE_TOP + 0.085), "box_1": pose(*scene.box("box_1").position)}
    return scene, run, sim.SimState(5.0, np.zeros(7), np.zeros(7), poses, {n: STILL for n in poses}, None, [])


def test_boxes_the_plan_does_not_move_must_stay():
    scene, run, state = two_box_execution()
    outcome = sim.evaluate_outcome(run, scene, state)
    assert outcome.success and outcome.goals["satisfied"].tolist() == [True]
    boxes = outcome.boxes.set_index("box")
    assert boxes.loc["box_0", "moved"] and not boxes.loc["box_1", "moved"]
    assert boxes.loc["box_0", ["planned_x", "planned_y", "planned_z"]].tolist() == pytest.approx([0.05, 0.65, 0.826])
    assert boxes.loc["box_0", "error"] == pytest.approx(0.005)  # dropped from the place pose onto the table
    assert math.isnan(boxes.loc["box_0", "displacement"]) and boxes.loc["box_1", "displacement"] == 0.0
    state.box_poses["box_1"] = state.box_poses["box_1"] + [0.0, 0.03, 0, 0, 0, 0, 0]  # knocked 3 cm aside
    knocked = sim.evaluate_outcome(run, scene, state)
    assert not knocked.success and knocked.goals["satisfied"].all()
    assert knocked.boxes.set_index("box").loc["box_1", "displacement"] == pytest.approx(0.03)
    assert knocked.failures() == ["box_1 moved 3.0 cm though the plan does not move it"]
    state.box_poses["box_1"] = state.box_poses["box_1"] - [0.0, 0.015, 0, 0, 0, 0, 0]  # 1.5 cm: within the 2 cm
    assert sim.evaluate_outcome(run, scene, state).success


def test_contacts_count_outside_their_actions_windows():
    scene, run, state = two_box_execution()
    log = pd.DataFrame([
        (0.50, "wsg_50_finger_left_collision_0", "box_0_geom", 2e-3, 5.0),  # grasping box_0: its action's
        (1.50, "wsg_50_finger_left_collision_0", "box_0_geom", 2e-3, 5.0),  # holding it
        (3.05, "wsg_50_finger_right_collision_0", "box_0_geom", 2e-3, 5.0),  # in the wait after its release
        (3.55, "wsg_50_finger_right_collision_0", "box_0_geom", 2e-3, 5.0),  # just after the next segment starts
        (0.50, "wsg_50_finger_right_collision_0", "box_1_geom", 0.5e-3, 1.0),  # the neighbour, shallow
        (0.501, "wsg_50_finger_right_collision_0", "box_1_geom", 0.7e-3, 2.0),  # ... the next step, 2 points
        (0.501, "wsg_50_finger_right_collision_0", "box_1_geom", 0.6e-3, 2.0),
        (0.51, "wsg_50_finger_right_collision_0", "box_1_geom", 0.1e-3, 1.0),  # ... after a 9 ms break
        (2.00, "iiwa_link_5_collision_1", "table_1", 3e-3, 40.0),  # the goal table, deep
        (3.70, "wsg_50_finger_left_collision_0", "box_0_geom", 1.5e-3, 3.0),  # box_0, 0.2 s into the next action
    ], columns=["t", "geom_a", "geom_b", "depth", "force"])
    outcome = sim.evaluate_outcome(run, scene, state, log)
    contacts = outcome.contacts
    assert contacts.columns.tolist() == ["t", "t_end", "action", "geom_a", "geom_b", "depth", "force"]
    assert contacts[["t", "geom_b"]].values.tolist() == [[0.5, "box_1_geom"], [2.0, "table_1"], [3.7, "box_0_geom"]]
    neighbour = contacts.iloc[0]
    assert neighbour["t_end"] == 0.51 and neighbour["depth"] == 0.7e-3 and neighbour["force"] == 4.0  # summed points
    assert neighbour["action"] == "(grasp-side iiwa box_0)"
    assert contacts.iloc[1]["action"] == "(release iiwa box_0 table_1)"
    assert not outcome.success
    assert outcome.failures() == [
        "unintended contact of iiwa_link_5_collision_1 with table_1 at 2.000-2.000 s in (release iiwa box_0 table_1): "
        "3.0 mm deep, 40.0 N",
        "unintended contact of wsg_50_finger_left_collision_0 with box_0_geom at 3.700-3.700 s in "
        "(move-to-object-top iiwa box_1 table_0): 1.5 mm deep, 3.0 N"]
    shallow = sim.evaluate_outcome(run, scene, state, log[log["depth"] < 1e-3])
    assert shallow.success and len(shallow.contacts) == 1  # reported, but under 1 mm


def test_a_gripper_sweeping_through_a_table_is_an_unintended_contact(robot, smooth_run):
    """The smooth move, with a small table whose top lies 2 cm above the left fingertip halfway."""
    segment = smooth_run.segments[0]
    halfway = segment.q[segment.t.size // 2]
    with torch.no_grad():
        tip = frame_pose(robot, torch.from_numpy(halfway), sim.FINGERTIPS[0])[:3, 3].numpy() + ROBOT_BASE
    table = {"name": "table_9", "role": "free", "centre": tip[:2].tolist(), "size": [0.08, 0.08], "top_z": tip[2] + 0.02}
    scene = robot_and_tables(
        {"name": "table_0", "role": "init", "centre": [0.0, -0.9], "size": [0.1, 0.1], "top_z": TABLE_TOP}, table,
        boxes=[{"name": "box_0", "colour": "red", "size": list(RED), "position": [0.0, -0.9, TABLE_TOP + 0.085]}],
        sorting={"red": ["table_0"], "black": []})
    outcome = sim.track(smooth_run, scene=scene).outcome
    assert outcome.goals["satisfied"].all() and not outcome.boxes["disturbed"].any()
    assert not outcome.success
    deep = outcome.contacts[outcome.contacts["depth"] > 1e-3]
    assert set(deep["geom_b"]) == {"table_9"}
    assert all(name.startswith(("wsg_50_", "iiwa_link_")) and "_collision_" in name for name in deep["geom_a"])
    assert deep["force"].max() > 10.0 and 0.5 < deep["t"].min() < 1.0  # from where the path meets the top on
    assert any("with table_9" in line for line in outcome.failures())


# ------------------------------------------------------------------------------------------------
# A real plan
# ------------------------------------------------------------------------------------------------
def test_two_box_plan_succeeds_on_mujoco(two_box_plan):
    report = sim.track(two_box_plan)
    outcome = report.outcome
    assert outcome.success, outcome.failures()
    assert outcome.goals["goal"].tolist() == ["(on box_0 table_1)"] and outcome.goals["satisfied"].all()
    boxes = outcome.boxes.set_index("box")
    assert boxes["moved"].all()  # box_1 is in box_0's way: both carried
    assert boxes["error"].max() <= 0.01  # measured 5.6 mm: released 5 mm above the table, as planned
    assert outcome.contacts.empty  # the fingers touched nothing they should not


@pytest.mark.slow
def test_two_box_plan_fails_when_the_goal_box_is_elsewhere(two_box_plan):
    """box_0 really 6 cm to the side of where the planner believed: the side grasp misses it."""
    report = sim.track(two_box_plan, disturbance=sim.Disturbance(box_offsets={"box_0": (0.0, 0.06, 0.0)}))
    outcome = report.outcome
    assert not outcome.success
    goal = outcome.goals.set_index("goal").loc["(on box_0 table_1)"]
    assert not goal["satisfied"] and "outside table_1's top" in goal["detail"]
    assert report.segments["reason"].str.startswith("box_0 not grasped").any()
