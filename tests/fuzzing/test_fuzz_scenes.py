"""Fuzzing scenes: valid ones (built-in and generated) and corrupted ones, as mappings and as YAML files.

A scene loads, or `SceneError` says why (from a file: naming the file); a loaded scene writes back to
itself with finite numbers only, and its PDDL task is generated and grounded, or a symbolic error other
than malformed PDDL says why it cannot be (the generated text is always well-formed).
"""

import yaml
from hypothesis import given
from hypothesis import strategies as st

from sydebo.scenes import Scene, SceneError, generate_clutter_scene, generate_conveyor_scene, load_scene, scene_from_dict, scene_to_dict
from sydebo.symbolic import PDDLError, decompose, problem_from_scene

from .harness import assert_finite, examples, outcome
from .mutations import mutated, mutated_text

BASES = [scene_to_dict(scene) for scene in (
    generate_clutter_scene(1), generate_clutter_scene(3, seed=1, group_size=3), generate_clutter_scene(4, seed=2, group_size=2),
    generate_conveyor_scene(2, group_size=2), generate_conveyor_scene(3, seed=1), load_scene("clutter"), load_scene("conveyor"))]
SCENES = st.sampled_from(BASES).flatmap(mutated)


def check_scene(result) -> None:
    assert isinstance(result, (Scene, SceneError)), result
    if isinstance(result, SceneError):
        return
    data = scene_to_dict(result)
    assert_finite(data)
    assert scene_from_dict(data) == result
    task = outcome(None, lambda: problem_from_scene(result).load())
    assert not isinstance(task, PDDLError), f"the scene's generated PDDL is malformed: {task}"
    if not isinstance(task, Exception):
        outcome(None, decompose, task)


@given(SCENES)
@examples(700)
def test_scene_mappings_load_or_say_why(data):
    check_scene(outcome("scenes", scene_from_dict, data))


@given(SCENES, st.booleans(), st.data())
@examples(200)
def test_scene_files_load_or_name_the_file(tmp_path_factory, data, corrupt_text, draw):
    path = tmp_path_factory.getbasetemp() / "fuzzed_scene.yaml"
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    path.write_text(draw.draw(mutated_text(text)) if corrupt_text else text)
    result = outcome("scene files", load_scene, path)
    check_scene(result)
    if isinstance(result, SceneError):
        assert str(result).startswith(str(path)), result
