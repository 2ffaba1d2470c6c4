"""Scenes: the built-in paper scenes, YAML round trips, validation errors, generators."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest
import yaml

from sydebo.scenes import (
    BLACK_BOX_SIZE,
    LARGE_BOX_SIZE,
    RED_BLOCK_SIZE,
    SCENES_DIR,
    OrientedBox,
    SceneError,
    generate_clutter_scene,
    generate_conveyor_scene,
    load_scene,
    save_scene,
    scene_from_dict,
    scene_to_dict,
)

# Notes §4.2 (clutter) and §4.3 (conveyor): box xy (world) and yaw.
CLUTTER_XY = {
    "box_0": (0.66, -0.098), "box_1": (0.53, -0.15), "box_2": (0.52, -0.03), "box_3": (0.38, -0.1),
    "box_4": (0.46, 0.25), "box_5": (0.60, 0.24), "box_6": (0.5, 0.125), "box_7": (0.6, 0.1),
    "box_8": (0.85, -0.12), "box_9": (0.72, -0.2), "box_10": (0.78, 0.0),
}
CONVEYOR_XY = {
    "box_0": (0.585, -0.5), "box_1": (0.655, -0.95), "box_2": (0.505, -0.95), "box_3": (0.6, -1.4),
    "box_4": (0.655, -1.6), "box_5": (0.52, -2.05), "box_6": (0.6, -2.68), "box_7": (0.505, -3.28),
    "box_8": (0.55, -3.9),
}


def test_clutter_scene_is_the_papers():
    scene = load_scene("clutter")
    assert scene.scenario == "sorting"
    assert [box.name for box in scene.boxes] == [f"box_{i}" for i in range(11)]
    assert {box.name for box in scene.boxes if box.colour == "red"} == {"box_0", "box_5"}
    for box in scene.boxes:
        assert box.position[:2] == pytest.approx(CLUTTER_XY[box.name])
        assert box.size == (RED_BLOCK_SIZE if box.colour == "red" else BLACK_BOX_SIZE)
        support = scene.support_of(box)
        assert support.name == "table_0" and support.role == "init"
        assert box.position[2] == pytest.approx(support.top_z + box.size[2] / 2)
    assert scene.box("box_8").yaw == 0.25 and scene.box("box_10").yaw == 0.5
    assert scene.robot.position == (-0.2, 0.0, 0.7645)
    assert [t.name for t in scene.tables_with_role("goal")] == ["table_1"]
    assert [t.name for t in scene.tables_with_role("free")] == ["table_2"]


def test_conveyor_scene_is_the_papers():
    scene = load_scene("conveyor")
    assert scene.scenario == "conveyor"
    assert [box.name for box in scene.boxes] == [f"box_{i}" for i in range(9)]
    assert scene.belt.velocity == (0.0, 0.033, 0.0)
    for box in scene.boxes:
        assert box.position[:2] == pytest.approx(CONVEYOR_XY[box.name])
        assert scene.support_of(box) is scene.belt
    assert scene.box("box_4").size == LARGE_BOX_SIZE
    assert [b.name for b in scene.bins] == ["bin_0", "bin_1", "bin_2", "bin_3"]
    # Reachability is computed from the robot's reach: only the far bin is out of it.
    assert {b.name: scene.is_reachable(b) for b in scene.bins} == {
        "bin_0": True, "bin_1": True, "bin_2": True, "bin_3": False,
    }
    assert [b.name for b in scene.boxes if not scene.graspable(b, 0.1)] == ["box_4"]


def test_boxes_move_with_the_belt():
    scene = load_scene("conveyor")
    assert scene.box_position_at("box_0", 10.0) == pytest.approx((0.585, -0.5 + 0.33, 0.831))
    clutter = load_scene("clutter")
    assert clutter.box_position_at("box_0", 10.0) == clutter.box("box_0").position


@pytest.mark.parametrize("scene", [load_scene("clutter"), load_scene("conveyor"), generate_clutter_scene(7, 3, 2)])
def test_yaml_round_trip(scene, tmp_path):
    path = tmp_path / "scene.yaml"
    save_scene(scene, path)
    assert load_scene(path) == scene


def test_load_scene_by_path_and_unknown_name():
    assert load_scene(SCENES_DIR / "clutter.yaml") == load_scene("clutter")
    with pytest.raises(SceneError, match="unknown scene 'kitchen'"):
        load_scene("kitchen")


def _clutter_dict():
    return scene_to_dict(load_scene("clutter"))


def test_unknown_colour_is_rejected():
    data = _clutter_dict()
    data["boxes"][3]["colour"] = "green"
    with pytest.raises(SceneError, match=re.escape("boxes[3].colour: expected one of ['red', 'black'], got 'green'")):
        scene_from_dict(data)


def test_overlapping_boxes_are_rejected():
    data = _clutter_dict()
    x, y, z = data["boxes"][0]["position"]
    data["boxes"][1]["position"] = [x + 0.03, y, z]
    with pytest.raises(SceneError, match=re.escape("boxes[1]: box_1 overlaps box_0 (boxes[0])")):
        scene_from_dict(data)


def test_touching_boxes_are_accepted():
    data = _clutter_dict()
    x, y, z = data["boxes"][0]["position"]  # red, 0.06 wide; box_1 is black, 0.065 deep along x
    data["boxes"][1]["position"] = [x - (0.06 + 0.065) / 2, y, z]
    scene_from_dict(data)


def test_floating_box_is_rejected():
    data = _clutter_dict()
    data["boxes"][2]["position"][2] += 0.05
    with pytest.raises(SceneError, match=r"boxes\[2\].position: box box_2 .* does not rest on any table or belt"):
        scene_from_dict(data)


def test_sorting_rule_must_name_known_places_and_targets_must_fit_it():
    data = _clutter_dict()
    data["sorting"]["red"] = ["table_9"]
    with pytest.raises(SceneError, match=re.escape("sorting.red[0]: expected a table of this sorting scene")):
        scene_from_dict(data)
    data = scene_to_dict(load_scene("conveyor"))
    data["boxes"][1]["target"] = "bin_3"  # a black box into a red bin
    with pytest.raises(SceneError, match=re.escape("boxes[1].target: expected a destination the rule for black boxes")):
        scene_from_dict(data)


def test_malformed_yaml_is_reported(tmp_path):
    data = _clutter_dict()
    del data["robot"]
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SceneError, match="broken.yaml, line 1: robot: missing"):
        load_scene(path)


CLUTTER_YAML = (SCENES_DIR / "clutter.yaml").read_text()


@pytest.mark.parametrize("old, new, where, message", [
    ("size: [0.06, 0.06, 0.17], position: [0.66", "size: big, position: [0.66", "line 15: boxes[0].size",
     "expected a list, got 'big'"),
    ("position: [0.53, -0.15, 0.821]", "position: [.nan, -0.15, 0.821]", "line 16: boxes[1].position[0]",
     "expected a finite number, got nan"),
    ("position: [0.52, -0.03, 0.821]}", "position: [0.52, -0.03, 0.821], weight: 2}", "line 17: boxes[2].weight",
     "unknown key ['weight']"),
    ("{name: table_2, role: free", "{name: table_1, role: free", "line 13: tables[3].name",
     "the name 'table_1' is taken by tables[2]"),
    ("centre: [0.0, -0.762], size: [0.7112, 0.762]", "centre: [0.0, -0.762], size: [-0.7, 0.762]",
     "line 13: tables[3].size", "expected a non-empty list of finite positive numbers"),
    ("centre: [0.0, -0.762]", "centre: [0.0, -0.5]", "line 13: tables[3]", "table_2 overlaps robot_table (tables[0])"),
    ("yaw: 0.0, reach: 0.8", "yaw: 0.0, reach: -0.8", "line 8: robot.reach", "expected > 0, got -0.8"),
    ("  black: []", "  black: []\n  black: []", "line 30", "not valid YAML: duplicate key 'black' (first at line 29)"),
    ("robot: {name: iiwa,", "robot: {name: iiwa,,", "line 8", "not valid YAML"),
])
def test_scene_file_errors_name_the_line_and_key(tmp_path, old, new, where, message):
    assert CLUTTER_YAML.count(old) == 1
    path = tmp_path / "scene.yaml"
    path.write_text(CLUTTER_YAML.replace(old, new))
    with pytest.raises(SceneError) as error:
        load_scene(path)
    assert str(error.value).startswith(f"{path}, {where}") and message in str(error.value)


def test_a_scene_needs_a_box_and_boxes_start_where_they_can_be_picked():
    data = _clutter_dict()
    data["boxes"] = []
    with pytest.raises(SceneError, match=re.escape("boxes: expected a non-empty value, got []")):
        scene_from_dict(data)
    data = _clutter_dict()
    data["boxes"][0]["position"][:2] = [0.0, -0.1]  # on the robot's own table
    with pytest.raises(SceneError, match=re.escape("boxes[0].position: box box_0 rests on robot_table, the robot's own")):
        scene_from_dict(data)


def test_oriented_box_overlap_accounts_for_yaw():
    square = OrientedBox((0.0, 0.0, 0.5), (1.0, 1.0, 1.0))
    # A square turned 45 degrees reaches sqrt(2)/2 from its centre along x.
    reach = 0.5 + math.sqrt(2) / 2
    assert square.overlaps(OrientedBox((reach - 0.01, 0.0, 0.5), (1.0, 1.0, 1.0), math.pi / 4))
    assert not square.overlaps(OrientedBox((reach + 0.01, 0.0, 0.5), (1.0, 1.0, 1.0), math.pi / 4))
    assert not square.overlaps(OrientedBox((1.0, 0.0, 0.5), (1.0, 1.0, 1.0)))  # touching faces
    assert not square.overlaps(OrientedBox((0.0, 0.0, 1.5), (1.0, 1.0, 1.0)))  # stacked on top


def test_clutter_generator():
    scene = generate_clutter_scene(10, seed=1, group_size=3)
    assert [box.name for box in scene.boxes] == [f"box_{i}" for i in range(10)]
    # Groups of 3, 3, 3, 1: one red goal each.
    assert [box.name for box in scene.boxes if box.colour == "red"] == ["box_0", "box_3", "box_6", "box_9"]
    assert generate_clutter_scene(10, seed=1, group_size=3) == scene
    other = generate_clutter_scene(10, seed=2, group_size=3)
    assert other != scene
    moved = [np.subtract(a.position, b.position) for a, b in zip(scene.boxes, other.boxes)]
    assert 0 < max(np.abs(m).max() for m in moved) <= 0.01  # seeds only jitter
    assert all(scene.support_of(box).name == "table_0" for box in scene.boxes)


def test_conveyor_generator():
    scene = generate_conveyor_scene(7, seed=0, group_size=2)
    assert len(scene.boxes) == 7
    assert all(scene.support_of(box) is scene.belt for box in scene.boxes)
    assert scene.belt.velocity == (0.0, 0.033, 0.0)
    assert [box.colour for box in scene.boxes] == ["red", "red", "black", "black", "red", "red", "black"]
    with pytest.raises(ValueError, match="at most two boxes side by side"):
        generate_conveyor_scene(6, group_size=3)
    with pytest.raises(ValueError):
        generate_clutter_scene(0)


def test_scenes_are_immutable():
    scene = load_scene("clutter")
    with pytest.raises(AttributeError):
        scene.name = "other"  # type: ignore[misc]
    assert replace(scene, name="other").name == "other"
