"""Collision avoidance in stage 2: on the scenes with obstacles the query's straight transfer collides, so
without the collision constraint the refined piece is rejected naming the part, the obstacle and the time,
and with it the plan is solved; every refined plan keeps the margin from every solid, measured by coal on
the URDF's exact geometry (`coal_oracle`)."""

import dataclasses

import pytest

from coal_oracle import plan_clearance
from sydebo.collision import min_clearance
from sydebo.planner import plan
from sydebo.scenes import load_scene

from .helpers import QUICK, STAGE1

SCENES = {"wall_between_tables": "wall", "screen_on_goal_table": "screen"}


@pytest.fixture(scope="module", params=sorted(SCENES))
def obstacle_scene(request):
    return load_scene(request.param)


def test_the_straight_transfer_collides_without_the_constraint(obstacle_scene, robot):
    config = dataclasses.replace(QUICK, collision=dataclasses.replace(QUICK.collision, block=False))
    result = plan(obstacle_scene, config=config, robot=robot)
    assert not result.solved
    report = result.explain()
    obstacle = SCENES[obstacle_scene.name]
    assert "(move-to-goal-table iiwa box_0 table_1), segment 'pre-place': box_0 comes within -" in report
    assert f"mm of {obstacle} at t = " in report and "(at least 5.0 mm required" in report


def test_the_constraint_finds_the_way_over_the_obstacle(obstacle_scene, robot):
    result = plan(obstacle_scene, config=QUICK, robot=robot)
    assert result.solved, result.explain()
    assert result.stats["stage2_collision_linearisations"] > 0
    clearance = min_clearance(result, obstacle_scene, robot)  # every knot, every part against every solid
    assert clearance.distance >= 0.005 - 2e-4, clearance
    assert plan_clearance(result, obstacle_scene, robot, 0.005)[0] >= -2e-4  # coal on the exact URDF geometry


def test_the_refined_two_box_plan_keeps_the_margin(refined, scene, robot):
    worst = plan_clearance(refined, scene, robot, 0.005)
    assert worst[0] >= -2e-4, worst


def test_stage1_soft_collision_cost_charges_the_colliding_transfer(robot):
    """With ``stage1_weight`` the stage-1 edge cost of the wall scene's transfer, whose stage-1 solution
    passes the held box through the wall, grows by the soft cost; the collision-free grasp's does not."""
    scene = load_scene("wall_between_tables")
    costs = {}
    for weight in (0.0, 1e6):
        config = dataclasses.replace(STAGE1, collision=dataclasses.replace(STAGE1.collision, stage1_weight=weight))
        result = plan(scene, config=config, robot=robot)
        assert result.solved, result.explain()
        costs[weight] = result.search_cost
    # 3 cm required, the box 2-3 cm inside the wall at several knots: more than 1e6 * (0.05 m)^2
    assert costs[1e6] - costs[0.0] > 1e6 * 0.05 ** 2
