"""`plan` end to end on the two-box clutter scene (one red box behind one black box), stage 1 and refined;
bad tasks reported; the paper scenes (slow)."""

import dataclasses

import numpy as np
import pytest

from coal_oracle import plan_clearance
from sydebo.planner import PlannerConfig, plan
from sydebo.scenes import generate_conveyor_scene, load_scene
from sydebo.search import SearchConfig

from .helpers import (QUICK_YAML, STAGE1, check_boxes_on_tables, check_dynamics_per_knot, check_limits, check_throws_land,
                      replay_reaches_goal)


def test_plan_solves_the_symbolic_task(scene, refined):
    assert refined.solved, refined.explain()
    assert replay_reaches_goal(scene, refined.actions)
    # the black box in front is cleared first, then the red one goes to the goal table
    assert refined.actions[0].endswith("box_1 table_0)") and refined.actions[-1] == "(release iiwa box_0 table_1)"
    assert len(refined.actions) == 8
    # top grasps at 0.8-0.9 m from the base are out of reach: pruned with an IK reason, side grasps taken
    assert all("side" in a for a in refined.actions if a.startswith("(move-to-object"))
    assert refined.stats["edges_pruned"] >= 1


def test_costs_add_up(refined):
    # total = Σ refined J_path + Σ J_discrete; J_discrete = α^p · 10 for the first touch of each box
    discrete = [s.info["discrete_cost"] for s in refined.segments]
    assert sorted(d for d in discrete if d) == [10.0, 15.0]
    assert refined.total_cost == pytest.approx(sum(s.cost for s in refined.segments) + sum(discrete), rel=1e-12)
    for s in refined.segments:
        assert s.cost == pytest.approx(sum(p["cost"] for p in s.info["pieces"]), rel=1e-12)
        assert s.info["stage"] == 2 and s.status == "converged"
    assert np.isfinite(refined.search_cost) and refined.search_cost > 0


def test_segments_are_continuous(refined):
    assert refined.continuity(atol=1e-9) == []
    assert refined.segments[0].t[0] == 0.0
    assert np.abs(refined.segments[0].q[0]).max() == 0.0  # the robot starts at rest at q = 0


def test_no_decompose_reaches_the_same_goals(scene, robot):
    decomposed = plan(scene, config=STAGE1, robot=robot)
    monolithic = plan(scene, decompose=False, config=STAGE1, robot=robot)
    assert decomposed.solved and monolithic.solved
    assert replay_reaches_goal(scene, decomposed.actions) and replay_reaches_goal(scene, monolithic.actions)
    assert monolithic.actions == decomposed.actions  # one subtask here: the same search
    assert all(s.info["stage"] == 1 for s in monolithic.segments)


def test_several_solutions_come_as_a_list(scene, robot):
    """K = 2 on a scene whose tree holds one plan (side grasps forced, one slot each): a list with it."""
    plans = plan(scene, n_solutions=2, config=STAGE1, robot=robot)
    single = plan(scene, config=STAGE1, robot=robot)
    assert isinstance(plans, list) and [p.actions for p in plans] == [single.actions]
    assert plans[0].total_cost == single.total_cost


def test_unreachable_goal_is_reported(scene, robot):
    far = dataclasses.replace(scene, robot=dataclasses.replace(scene.robot, position=(-1.5, 0.0, scene.robot.position[2])))
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=50))
    result = plan(far, config=config, robot=robot)
    assert not result.solved and result.status == "exhausted"
    assert result.segments == []
    report = result.explain()
    assert "subtask 1" in report and "(on box_0 table_1)" in report and "no IK solution" in report


def test_a_task_with_nothing_to_do_is_solved_without_actions(scene, robot):
    red, black = scene.boxes
    goal = scene.tables_with_role("goal")[0]
    delivered = dataclasses.replace(red, position=(*goal.centre, red.position[2]))
    for boxes, why in [((black,), "no box has a destination under the sorting rule"),
                       ((delivered, black), "every goal holds at the start")]:
        result = plan(dataclasses.replace(scene, boxes=boxes), config=STAGE1, robot=robot)
        assert (result.status, result.actions, result.cost, result.report) == ("solved", [], 0.0, f"nothing to do: {why}")


def test_budget_stops_the_search(scene, robot):
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=2))
    result = plan(scene, config=config, robot=robot)
    assert result.status == "node_budget" and "node budget" in result.explain()


def test_blocked_bin_is_reported_with_its_subgoal(robot):
    """A lid over bin_1 (a slab just above its rim, under the belt): the black box bound for it cannot be
    released there; the plan ends with a report naming the subgoal and the reason, not an exception or an
    endless search."""
    from sydebo.scenes import Table

    scene = generate_conveyor_scene(2, seed=0)
    bin_1 = [b for b in scene.bins if b.name == "bin_1"][0]
    lid = Table(name="lid", centre=bin_1.centre, size=(bin_1.size[1] + 0.1, bin_1.size[0] + 0.1),
                top_z=bin_1.rim_z + 0.01, thickness=0.005, yaw=bin_1.yaw, role="robot")
    blocked = dataclasses.replace(scene, tables=(*scene.tables, lid))
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=100, time_budget=120.0))
    result = plan(blocked, config=config, robot=robot)
    assert not result.solved and result.segments == []
    report = result.explain()
    assert "(in box_1 bin_1)" in report and "bin_1 has no open area" in report, report


@pytest.mark.slow
def test_real_clutter_stage1(robot):
    """The paper's clutter scene, stage 1 only at dt 0.05: the 24-action plan sorting both red boxes."""
    scene = load_scene("clutter")
    result = plan(scene, config=STAGE1, robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 24 and replay_reaches_goal(scene, result.actions)


@pytest.mark.slow
def test_real_clutter_refined(robot, pin_model, pin_data):
    """The paper's clutter scene with stage 2 (planner_quick.yaml, about 2 min on 2 cores): 24 actions,
    both red boxes on the goal table and the four black ones on the free table, every segment dynamically
    consistent, inside the limits and continuous."""
    scene = load_scene("clutter")
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 24 and replay_reaches_goal(scene, result.actions)
    assert all(s.info["stage"] == 2 and s.status == "converged" for s in result.segments)
    assert result.continuity(atol=1e-9) == []
    check_dynamics_per_knot(result, robot, pin_model, pin_data, every=8)
    check_limits(result, robot)
    check_boxes_on_tables(scene, result, {"box_0": "table_1", "box_5": "table_1", **{f"box_{i}": "table_2" for i in range(1, 5)}})
    worst = plan_clearance(result, scene, robot, 0.005)  # coal on the URDF's exact geometry, every knot
    assert worst[0] >= -2e-4, worst


@pytest.mark.slow
def test_real_conveyor_refined(robot, pin_model, pin_data):
    """The paper's conveyor scene with stage 2 (planner_quick.yaml, 2-4 min on 2 cores): all 9 boxes to their
    bins (box_0 and box_7 thrown, box_4 pushed), each belt box grasped where the belt has carried it by
    then, thrown boxes landing in bin_3 by an independent ballistic integration of the refined release."""
    scene = load_scene("conveyor")
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 32 and replay_reaches_goal(scene, result.actions)
    verbs = [a.split()[0][1:] for a in result.actions]
    assert verbs.count("throw") == 2 and verbs.count("push") == 1
    assert [a for a in result.actions if a.startswith("(push")] == ["(push iiwa box_4 bin_0)"]
    assert all(s.info["stage"] == 2 and s.status == "converged" for s in result.segments)
    assert result.continuity(atol=1e-9) == []
    check_dynamics_per_knot(result, robot, pin_model, pin_data, every=8)
    check_limits(result, robot)
    boxes = {b.name: b for b in scene.boxes}
    velocity = np.array(scene.belt.velocity)
    for s in result.segments:
        if s.action.startswith("(grasp"):  # the box stands where the belt has carried it when the fingers close
            (name,) = s.object_poses
            expected = np.array(boxes[name].position) + velocity * s.t[0]
            assert np.linalg.norm(s.object_poses[name][-1, :2] - expected[:2]) <= 0.01, (s.action, name)
    check_throws_land(scene, result, robot)
    # the push stroke is refined in the push mode: box_4 ends over bin_0 (where the stroke leaves it; the model
    # does not drop it in), pushed inside the friction cone
    (push,) = [s for s in result.segments if s.action.startswith("(push")]
    (stroke,) = push.info["pieces"]
    assert stroke["to_mode"] == "push" and stroke["friction_violation"] <= 1e-3
    bin_0 = next(b for b in scene.bins if b.name == "bin_0")
    local = np.abs(push.object_poses["box_4"][-1, :2] - np.array(bin_0.centre))
    assert local[0] < bin_0.size[1] / 2 and local[1] < bin_0.size[0] / 2
    # coal on the URDF's exact geometry, every knot: within 1 mm of the margin. Lifting away from box_1 just
    # released in bin_1, the left finger passes 4.5 mm from it; the planner bounds that pair by what the
    # piece's first knot has by the finger's sphere cover, which lies inside the margin there
    worst = plan_clearance(result, scene, robot, 0.005)
    assert worst[0] >= -1e-3, worst


@pytest.mark.slow
def test_real_clutter_eight_solutions(robot):
    """`--solutions 8` on the paper's clutter scene, stage 1 (about 70 s): 8 distinct 24-action sequences
    with distinct costs, best first, all reaching the goal; they differ in grasp choices and ordering."""
    scene = load_scene("clutter")
    plans = plan(scene, n_solutions=8, config=STAGE1, robot=robot)
    assert len(plans) == 8 and all(p.solved for p in plans)
    assert len({tuple(p.actions) for p in plans}) == 8
    costs = [p.total_cost for p in plans]
    assert costs == sorted(costs) and len(set(costs)) == 8
    assert all(len(p.actions) == 24 and replay_reaches_goal(scene, p.actions) for p in plans)
    verbs = {tuple(a.split()[0] for a in p.actions) for p in plans}  # grasp choices (top/side) vary
    order = {tuple(a.split()[2] for a in p.actions if a.startswith("(grasp")) for p in plans}  # box order varies
    assert len(verbs) > 1 and len(order) > 1


def test_small_conveyor_throw_lands_in_the_far_bin(robot):
    """One red belt box, refined (about 25 s): grasped on the belt, thrown into bin_3."""
    scene = generate_conveyor_scene(1, seed=0)
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert result.actions == ["(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)", "(throw iiwa box_0 bin_3)"]
    check_limits(result, robot)
    assert result.continuity(atol=1e-9) == []
    check_throws_land(scene, result, robot)
    worst = plan_clearance(result, scene, robot, 0.005)  # coal on the URDF's exact geometry, every knot
    assert worst[0] >= -2e-4, worst
