"""Obstruction geometry: boxes placed to block and not to block the top, side and push approaches."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from sydebo.scenes import (
    BLACK_BOX_SIZE,
    LARGE_BOX_SIZE,
    Belt,
    Box,
    Robot,
    Scene,
    Table,
    generate_clutter_scene,
    generate_conveyor_scene,
    load_scene,
)
from sydebo.symbolic import ApproachModel, approach_volumes, decompose, obstructions, problem_from_scene

MODEL = ApproachModel()
TOP_Z = 0.7
TARGET_XY = (0.6, 0.0)
HALF_Y = BLACK_BOX_SIZE[1] / 2  # 0.0275
HALF_X = BLACK_BOX_SIZE[0] / 2  # 0.0325


def two_box_scene(dx: float, dy: float, target_yaw: float = 0.0, target_size=BLACK_BOX_SIZE, belt_speed=None) -> Scene:
    """A target box_0 and a black box_1 offset by (dx, dy) from it, on a table or on a belt along +y."""
    surface_args = dict(centre=(0.6, 0.0), size=(1.0, 2.0), top_z=TOP_Z)
    boxes = (
        Box("box_0", "red", target_size, (*TARGET_XY, TOP_Z + target_size[2] / 2), target_yaw),
        Box("box_1", "black", BLACK_BOX_SIZE, (TARGET_XY[0] + dx, TARGET_XY[1] + dy, TOP_Z + BLACK_BOX_SIZE[2] / 2)),
    )
    if belt_speed is None:
        return Scene("test", Robot(position=(0.0, 0.0, TOP_Z)), boxes, {"red": (), "black": ()},
                     tables=(Table(name="table_0", role="init", **surface_args),))
    return Scene("test", Robot(position=(0.0, 0.0, TOP_Z)), boxes, {"red": (), "black": ()},
                 belt=Belt(name="belt", velocity=(0.0, belt_speed, 0.0), **surface_args))


def modes_blocked(scene: Scene) -> set[str]:
    """The approach modes of box_0 that box_1 is in."""
    target, other = scene.box("box_0"), scene.box("box_1")
    return {mode for mode, volume in approach_volumes(scene, target, MODEL).items() if volume.intersects(other.solid())}


def test_top_approach_is_blocked_within_the_finger_span():
    # Turned 90 degrees, the fingers close along world x; the side corridor ends at the target's far
    # face (x + 0.0275), so a box just beyond it is in the top volume only.
    reach = MODEL.span / 2 + HALF_X  # finger span edge meets box_1's near face
    assert modes_blocked(two_box_scene(reach - 0.002, 0.0, target_yaw=math.pi / 2)) == {"top"}
    assert modes_blocked(two_box_scene(reach + 0.002, 0.0, target_yaw=math.pi / 2)) == set()


def test_top_approach_is_not_blocked_beside_the_fingers():
    # Unturned, the fingers close along y and are only finger_depth wide along x: a box touching the
    # target's far face (away from the robot) is in no volume.
    assert MODEL.finger_depth / 2 < HALF_X
    assert modes_blocked(two_box_scene(2 * HALF_X + 0.001, 0.0)) == set()


def test_side_approach_is_blocked_between_robot_and_box():
    # In front of the target (robot side), inside the corridor: side only.
    assert modes_blocked(two_box_scene(-0.10, 0.0)) == {"side"}
    # Right at the start of the corridor, just in and just out.
    start = MODEL.side_standoff + HALF_X
    assert modes_blocked(two_box_scene(-(start - 0.002), 0.0)) == {"side"}
    assert modes_blocked(two_box_scene(-(start + 0.002), 0.0)) == set()
    # Beside the corridor.
    side = MODEL.span / 2 + HALF_Y
    assert modes_blocked(two_box_scene(-0.10, side - 0.002)) == {"side"}
    assert modes_blocked(two_box_scene(-0.10, side + 0.002)) == set()


def test_boxes_behind_or_far_aside_do_not_block():
    assert modes_blocked(two_box_scene(0.10, 0.0)) == set()  # behind, away from the robot
    assert modes_blocked(two_box_scene(0.0, 0.15)) == set()  # well aside
    assert obstructions(two_box_scene(0.0, 0.15)) == frozenset()


def test_obstruction_is_directed():
    # The box nearer the robot blocks the farther one, not the other way round.
    assert obstructions(two_box_scene(-0.10, 0.0)) == {("box_0", "box_1")}
    assert obstructions(two_box_scene(0.10, 0.0)) == {("box_1", "box_0")}


def test_large_box_is_pushed_and_its_corridor_is_as_wide_as_it():
    # Beside a large box: outside the gripper's span but inside the box's own width.
    dy = LARGE_BOX_SIZE[1] / 2 + HALF_Y - 0.005
    assert dy > MODEL.span / 2 + HALF_Y
    scene = two_box_scene(-0.15, dy, target_size=LARGE_BOX_SIZE)
    assert set(approach_volumes(scene, scene.box("box_0"))) == {"push"}
    assert modes_blocked(scene) == {"push"}
    assert modes_blocked(two_box_scene(-0.15, dy + 0.01, target_size=LARGE_BOX_SIZE)) == set()


def test_belt_extends_the_volumes_downstream():
    sweep = 0.033 * MODEL.approach_duration
    top_edge = MODEL.span / 2 + HALF_Y  # the unturned top volume spans the fingers along y
    downstream = top_edge + sweep - 0.005
    assert modes_blocked(two_box_scene(0.0, downstream, belt_speed=0.033)) == {"top", "side"}
    assert modes_blocked(two_box_scene(0.0, -downstream, belt_speed=0.033)) == set()  # upstream
    assert modes_blocked(two_box_scene(0.0, downstream, belt_speed=0.0)) == set()  # belt at rest
    assert modes_blocked(two_box_scene(0.0, downstream + 0.01, belt_speed=0.033)) == set()


def test_paper_clutter_obstructions():
    found = obstructions(load_scene("clutter"))
    # The authors' hand-written list (notes §1.2): b obstructs a for (a, b) in ...
    authors = {("box_0", "box_1"), ("box_0", "box_2"), ("box_1", "box_3"), ("box_2", "box_1"), ("box_2", "box_3"), ("box_5", "box_4")}
    involved = {f"box_{i}" for i in range(6)}
    among_goal_chains = {pair for pair in found if set(pair) & involved}
    # Geometry agrees with the authors except box_2 <- box_1 (box_1 is beside box_2, not in front).
    assert among_goal_chains == authors - {("box_2", "box_1")}
    # The other pairs only involve boxes without goals, and never touch boxes 0-5.
    assert found - among_goal_chains == {("box_7", "box_6"), ("box_8", "box_9")}


def test_paper_conveyor_obstructions():
    # The authors wrote box_2 <- box_1 and box_4 <- box_3. Geometry gives the same pairs; for the
    # side-by-side pair it is the nearer box_2 that blocks the farther box_1.
    assert obstructions(load_scene("conveyor")) == {("box_1", "box_2"), ("box_4", "box_3")}


@pytest.mark.parametrize("field, factor", [("open_width", 0.9), ("open_width", 1.1), ("side_standoff", 0.9),
                                           ("side_standoff", 1.1), ("approach_duration", 0.7), ("approach_duration", 1.5)])
def test_paper_decompositions_survive_model_changes(field, factor):
    model = replace(MODEL, **{field: getattr(MODEL, field) * factor})
    for name, expected in [("clutter", [{0, 1, 2, 3}, {4, 5}]), ("conveyor", [{0}, {1, 2}, {3, 4}, {5}, {6}, {7}, {8}])]:
        subtasks = decompose(problem_from_scene(load_scene(name), model).load())
        assert [{int(b.split("_")[1]) for b in s.objects} for s in subtasks] == expected


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("group_size", [1, 2, 4])
def test_generated_clutter_chains_are_what_geometry_finds(seed, group_size):
    scene = generate_clutter_scene(11, seed=seed, group_size=group_size)
    expected = set()
    for start in range(0, 11, group_size):
        members = [f"box_{i}" for i in range(start, min(start + group_size, 11))]
        expected |= set(zip(members, members[1:]))  # each box is blocked by the next one, nearer the robot
    assert obstructions(scene) == expected


@pytest.mark.parametrize("group_size", [1, 2])
def test_generated_conveyor_pairs_are_what_geometry_finds(group_size):
    scene = generate_conveyor_scene(9, seed=4, group_size=group_size)
    expected = {(f"box_{i}", f"box_{i + 1}") for i in range(0, 8, 2)} if group_size == 2 else set()
    assert obstructions(scene) == expected
