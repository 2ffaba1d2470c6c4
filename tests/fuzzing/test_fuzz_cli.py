"""Fuzzing the command line: argument lists for every command, with options drawn from the parser
itself and values from numbers, words, choices and a pool of files and folders, good and bad. Each list
parses, or argparse exits 2 with one line; a parsed one is dispatched up to the point before the heavy
work (`plan_inputs`, `track_inputs` and the run folder `track` reads), which gives its inputs or a
`SydeboError`."""

import argparse
import contextlib
import io
import os

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from sydebo.cli import build_parser, plan_inputs, track_inputs
from sydebo.records import load_rundata
from sydebo.scenes import generate_clutter_scene, scene_to_dict
from sydebo.symbolic import problem_from_scene

from .harness import examples, outcome

ONE_BOX = scene_to_dict(generate_clutter_scene(1))
TWO_BOXES = scene_to_dict(generate_clutter_scene(2, group_size=2))
OVERLAPPING = dict(TWO_BOXES, boxes=[TWO_BOXES["boxes"][0], dict(TWO_BOXES["boxes"][1], position=TWO_BOXES["boxes"][0]["position"])])
# name -> file content (a string), folder content (a mapping of names to bytes), or None: not created
POOL = {
    "missing.yaml": None, "empty.yaml": "", "scalar.yaml": "hello\n", "junk.yaml": "\x01\x02: [unclosed\n", "x" * 300: None,
    "planner.yaml": "dt: 0.05\nrefine: false\n", "planner_negative.yaml": "dt: -1\n", "planner_unknown.yaml": "dtt: 1\n",
    "scene.yaml": yaml.safe_dump(ONE_BOX), "scene_overlap.yaml": yaml.safe_dump(OVERLAPPING),
    "scene_nan.yaml": yaml.safe_dump(ONE_BOX).replace("-0.2", ".nan", 1),
    "disturbance.yaml": "belt_delay: 0.1\n", "disturbance_bad.yaml": "box_mass_scale: 0\n",
    "empty_folder": {}, "junk_run": {"run.mcap": b"\x89MCAP0\r\n garbage"},
}
PARSER = build_parser()
COMMANDS = {action.dest: action for action in PARSER._actions if isinstance(action, argparse._SubParsersAction)}["command"].choices
NUMBERS = (st.integers(-(2**70), 2**70).map(str) | st.floats(allow_nan=True, allow_infinity=True).map(repr)
           | st.sampled_from(["0", "-1", "1e3", "abc", "", " 3"]))
WORDS = st.sampled_from(sorted(POOL)) | st.sampled_from(["clutter", "conveyor", "kitchen", ".", "/", "-", "--"]) | st.text(max_size=6)


def _value(action: argparse.Action) -> st.SearchStrategy:
    if action.choices:
        return st.sampled_from(sorted(action.choices)) | WORDS
    if action.type is not None:  # the numbers: int and the checked types
        return NUMBERS
    return WORDS


@st.composite
def argument_lists(draw) -> list[str]:
    name = draw(st.sampled_from(sorted(COMMANDS) + ["bogus"]))
    if name == "bogus":
        return [name, *draw(st.lists(WORDS, max_size=3))]
    actions = [a for a in COMMANDS[name]._actions if not isinstance(a, argparse._HelpAction)]
    argv = []
    for action in draw(st.lists(st.sampled_from(actions), max_size=5)):
        if action.option_strings:
            argv.append(draw(st.sampled_from(action.option_strings)))
        if action.nargs != 0:
            argv.append(draw(_value(action)))
    argv += draw(st.lists(st.sampled_from(["--bogus", "-x", "--seed=1", "--solutions"]), max_size=1))
    return [name, *draw(st.permutations(argv))]


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    """The pool's files and folders, in a folder of their own: the working directory of the examples."""
    folder = tmp_path_factory.mktemp("cli_pool")
    for name, content in POOL.items():
        if isinstance(content, str):
            (folder / name).write_text(content)
        elif isinstance(content, dict):
            (folder / name).mkdir()
            for file, data in content.items():
                (folder / name / file).write_bytes(data)
    previous = os.getcwd()
    os.chdir(folder)
    yield folder
    os.chdir(previous)


def _door(args: argparse.Namespace):
    """What the command reads before its work."""
    if args.command in ("plan", "demo"):
        scene, _ = plan_inputs(args)
        return problem_from_scene(scene).load()
    if args.command == "track":
        track_inputs(args)
        return load_rundata(args.run_dir, strict=not args.mcap_only, require_complete=True)
    return args


def _parse_and_dispatch(argv: list[str]):
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = PARSER.parse_args(argv)
        except SystemExit as exit:
            assert exit.code == 2 and len(stderr.getvalue().splitlines()) == 1, stderr.getvalue()
            return exit
    return _door(args)


@given(argument_lists())
@examples(500)
def test_argument_lists_parse_and_dispatch_or_say_why(pool, argv):
    outcome("cli", _parse_and_dispatch, argv)
