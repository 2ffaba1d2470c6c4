"""Every class of bad input, one example each, through the command line or the API as a user meets it:
the command exits 2 with one line on stderr (1 for an unsolved task), an API call raises a member of
`sydebo.errors.SydeboError`, never a traceback. The table of what the user sees is `docs/bad_input.md`:
this test writes it when ``SYDEBO_WRITE_DOCS=1`` and otherwise fails when the page and the behaviour differ.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import importlib.util
import io
import os
from pathlib import Path
from typing import Callable

import pytest

from sydebo import cli
from sydebo.errors import SydeboError
from sydebo.planner import plan
from sydebo.scenes import generate_clutter_scene, generate_conveyor_scene, load_scene
from sydebo.sim import Disturbance
from sydebo.symbolic import load_task

REPO = Path(__file__).resolve().parent.parent
PAGE = REPO / "docs" / "bad_input.md"
CLUTTER = (REPO / "data" / "scenes" / "clutter.yaml").read_text()
FIG4_DOMAIN = (REPO / "data" / "pddl" / "fig4" / "domain.pddl").read_text()
FIG4_PROBLEM = (REPO / "data" / "pddl" / "fig4" / "problem.pddl").read_text()
SWEEP = "name: bad\nscenario: generated_clutter\nout: out\nplanner: {refine: false}\ngrids:\n"


def clutter_with(old: str, new: str) -> str:
    assert CLUTTER.count(old) == 1, old
    return CLUTTER.replace(old, new)


def with_text(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


@dataclasses.dataclass(frozen=True)
class BadInput:
    """One class of bad input: ``what`` is wrong, ``given`` shows the input (a command or a call), ``files``
    are written to the working directory first, ``run`` gives what the user sees."""

    group: str
    what: str
    given: str
    run: Callable[[], str]
    files: dict[str, str] = dataclasses.field(default_factory=dict)
    exit_status: int = 2


def _first_line(text: str) -> str:
    return text.splitlines()[0] if text.strip() else ""


def command(group: str, what: str, argv: list[str], files: dict[str, str] | None = None, exit_status: int = 2,
            main: Callable[[list[str]], int] = cli.main, name: str = "python -m sydebo") -> BadInput:
    """A command line run in-process (argparse's exit included); what it prints first."""
    def run() -> str:
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                status = main(argv)
            except SystemExit as exit:
                status = exit.code
        errors = stderr.getvalue().splitlines()
        assert status == exit_status, (status, stderr.getvalue())
        if status == 2:
            assert len(errors) == 1, f"expected one line on stderr, got {errors}"
        seen = _first_line(stdout.getvalue()) if status == 0 else errors[-1]
        return f"exit {status}: `{seen.replace(str(Path.cwd()) + os.sep, '')}`"

    return BadInput(group, what, f"`{name} {' '.join(argv)}`", run, files or {}, exit_status)


def _sweep_main() -> Callable[[list[str]], int]:
    spec = importlib.util.spec_from_file_location("sweep_script", REPO / "experiments" / "sweep.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def sweep(what: str, argv: list[str], files: dict[str, str]) -> BadInput:
    return command("sweeps", what, argv, files, main=_sweep_main(), name="python experiments/sweep.py")


def call(group: str, what: str, given: str, function: Callable[[], object], files: dict[str, str] | None = None) -> BadInput:
    """An API call; the project error it raises."""
    def run() -> str:
        with pytest.raises(SydeboError) as raised:
            function()
        return f"`{type(raised.value).__name__}`: {raised.value}"

    return BadInput(group, what, f"`{given}`", run, files or {})


def plan_scene(what: str, scene_text: str, exit_status: int = 2) -> BadInput:
    return command("scenes", what, ["plan", "scene.yaml", "--out", "run"], {"scene.yaml": scene_text}, exit_status)


def plan_config(what: str, config_text: str) -> BadInput:
    return command("planner configs", what, ["plan", "clutter", "--config", "planner.yaml", "--out", "run"],
                   {"planner.yaml": config_text})


def track_with(what: str, disturbance_text: str) -> BadInput:
    return command("disturbances", what, ["track", "run", "--disturbance", "disturbance.yaml"],
                   {"disturbance.yaml": disturbance_text})


CASES = [
    plan_scene("YAML syntax error", clutter_with("robot: {name: iiwa,", "robot: {name: iiwa,,")),
    plan_scene("not a mapping", "just a sentence\n"),
    plan_scene("a key given twice", clutter_with("  black: []", "  black: []\n  black: []")),
    plan_scene("wrong type", clutter_with("size: [0.06, 0.06, 0.17], position: [0.66", "size: big, position: [0.66")),
    plan_scene("a list of the wrong length", clutter_with("position: [0.53, -0.15, 0.821]", "position: [0.53, -0.15]")),
    plan_scene("NaN in a pose", clutter_with("position: [0.53, -0.15, 0.821]", "position: [.nan, -0.15, 0.821]")),
    plan_scene("infinity in a size", clutter_with("size: [0.065, 0.055, 0.17], position: [0.53", "size: [.inf, 0.055, 0.17], position: [0.53")),
    plan_scene("a number out of any work cell", clutter_with("position: [0.53, -0.15, 0.821]", "position: [1.0e+9, -0.15, 0.821]")),
    plan_scene("unknown key", clutter_with("position: [0.52, -0.03, 0.821]}", "position: [0.52, -0.03, 0.821], weight: 2}")),
    plan_scene("required key missing", clutter_with("robot: {name: iiwa, model: iiwa7, position: [-0.2, 0.0, 0.7645], yaw: 0.0, reach: 0.8}\n", "")),
    plan_scene("unknown choice (colour)", clutter_with("{name: box_3, colour: black", "{name: box_3, colour: green")),
    plan_scene("a name PDDL cannot hold", clutter_with("{name: box_3, colour", "{name: Box 3, colour")),
    plan_scene("duplicate names", clutter_with("{name: table_2, role: free", "{name: table_1, role: free")),
    plan_scene("negative size", clutter_with("centre: [0.0, -0.762], size: [0.7112, 0.762]", "centre: [0.0, -0.762], size: [-0.7, 0.762]")),
    plan_scene("negative reach", clutter_with("reach: 0.8", "reach: -0.8")),
    plan_scene("unknown robot model", clutter_with("model: iiwa7", "model: iiwa14")),
    plan_scene("overlapping tables", clutter_with("centre: [0.0, -0.762]", "centre: [0.0, -0.5]")),
    plan_scene("an obstacle of negative size", clutter_with("# colour ->", "obstacles:\n- {name: post, centre: [0.4, 0.5, 0.5], size: [0.05, -0.05, 1.0]}\n# colour ->")),
    plan_scene("overlapping boxes", clutter_with("position: [0.53, -0.15, 0.821]", "position: [0.65, -0.098, 0.821]")),
    plan_scene("a box in mid-air", clutter_with("position: [0.52, -0.03, 0.821]", "position: [0.52, -0.03, 0.9]")),
    plan_scene("a box on the robot's own table", clutter_with("position: [0.38, -0.1, 0.821]", "position: [0.2, -0.1, 0.821]")),
    plan_scene("no boxes", CLUTTER[:CLUTTER.index("boxes:\n")] + "boxes: []\n" + CLUTTER[CLUTTER.index("# colour ->"):]),
    plan_scene("a destination that is not in the scene", clutter_with("  red: [table_1]", "  red: [table_9]")),
    plan_scene("nothing to do (valid: no box has a destination)", clutter_with("  red: [table_1]", "  red: []"), exit_status=0),
    command("scenes", "unknown built-in scene", ["plan", "kitchen"]),
    command("scenes", "a folder given as the scene", ["plan", "."]),
    plan_config("YAML syntax error", "dt: [0.05\n"),
    plan_config("unknown key", "dt: 0.05\nsearch:\n  node_budgt: 10\n"),
    plan_config("wrong type", "search:\n  node_budget: many\n"),
    plan_config("out of range", "dt: -1\n"),
    plan_config("a negative collision margin", "collision:\n  margin: -0.005\n"),
    command("planner configs", "file not found", ["plan", "clutter", "--config", "none.yaml"]),
    plan_config("unknown query config", "query: kitchen\n"),
    command("command-line arguments", "unknown command", ["paln", "clutter"]),
    command("command-line arguments", "missing argument", ["plan"]),
    command("command-line arguments", "unknown option", ["plan", "clutter", "--fast"]),
    command("command-line arguments", "not a number", ["plan", "clutter", "--seed", "abc"]),
    command("command-line arguments", "negative seed", ["plan", "clutter", "--seed", "-1"]),
    command("command-line arguments", "no solutions asked for", ["plan", "clutter", "--solutions", "0"]),
    command("command-line arguments", "unknown choice", ["track", "run", "--integrator", "leapfrog"]),
    command("command-line arguments", "an output folder that is a file", ["figures", "--out", "figures.txt"],
            {"figures.txt": "not a folder\n"}),
    command("run folders", "folder does not exist", ["track", "nowhere"]),
    command("run folders", "a folder that is not a run folder", ["track", "."]),
    command("run folders", "run.mcap that is not MCAP", ["track", "run"], {"run/run.mcap": "not an MCAP file\n"}),
    command("run folders", "execute: a folder without a plan", ["execute", "empty", "--out", "episodes"],
            {"empty/notes.txt": "no plan here\n"}),
    command("run folders", "execute: an output folder that holds files", ["execute", "clutter", "--out", "used"],
            {"used/episodes.csv": "episode\n0\n"}),
    command("executor settings", "unknown key", ["execute", "clutter", "--config", "execution.yaml"],
            {"execution.yaml": "observation_rate: 20\nreplan_everything: true\n"}),
    command("executor settings", "out of range", ["execute", "clutter", "--config", "execution.yaml"],
            {"execution.yaml": "event_tolerance: -0.01\n"}),
    command("executor settings", "negative disturbance magnitude", ["execute", "clutter", "--disturb", "-1"]),
    command("executor settings", "disturbance out of range", ["execute", "clutter", "--disturbance", "world.yaml"],
            {"world.yaml": "belt_delay: -1\n"}),
    track_with("unknown key", "belt_speed: 2.0\n"),
    track_with("out of range", "box_mass_scale: 0\n"),
    track_with("NaN", "belt_delay: .nan\n"),
    sweep("unknown key", ["sweep.yaml"], {"sweep.yaml": SWEEP + "  - {objects: [1], seeds: [0]}\n"}),
    sweep("axis out of range", ["sweep.yaml"], {"sweep.yaml": SWEEP + "  - {objects: [0, 2]}\n"}),
    sweep("negative seed", ["sweep.yaml"], {"sweep.yaml": SWEEP + "  - {objects: [1], seed: [-1]}\n"}),
    sweep("unknown scenario", ["sweep.yaml"], {"sweep.yaml": SWEEP.replace("generated_clutter", "kitchen") + "  - {}\n"}),
    sweep("no workers", ["sweep.yaml", "--workers", "0"], {"sweep.yaml": SWEEP + "  - {objects: [1]}\n"}),
    call("PDDL", "missing ')'", "load_task(domain, problem)",
         lambda: load_task(FIG4_DOMAIN, with_text(FIG4_PROBLEM, "(on c start)", "(on c start"))),
    call("PDDL", "unknown predicate", "load_task(domain, problem)",
         lambda: load_task(FIG4_DOMAIN, with_text(FIG4_PROBLEM, "(on b start)", "(under b start)"))),
    call("PDDL", "wrong arity", "load_task(domain, problem)",
         lambda: load_task(FIG4_DOMAIN, with_text(FIG4_PROBLEM, "(on b start)", "(on b start x)"))),
    call("PDDL", "unknown object", "load_task(domain, problem)",
         lambda: load_task(FIG4_DOMAIN, with_text(FIG4_PROBLEM, "(on b start)", "(on d start)"))),
    call("PDDL", "a cycle of types", "load_task(domain, problem)",
         lambda: load_task(with_text(FIG4_DOMAIN, "red_box black_box - box", "red_box black_box - box\n    box - red_box"),
                           FIG4_PROBLEM)),
    call("PDDL", "a goal no action achieves", "load_task(domain, problem)",
         lambda: load_task(FIG4_DOMAIN, with_text(FIG4_PROBLEM, "(on a goal)", "(on b goal)"))),
    call("PDDL", "file not found", "load_task('nowhere.pddl', problem)", lambda: load_task("nowhere.pddl", FIG4_PROBLEM)),
    call("API arguments", "no solutions asked for", "plan(scene, n_solutions=0)",
         lambda: plan(load_scene("clutter"), n_solutions=0)),
    call("API arguments", "negative seed", "plan(scene, seed=-1)", lambda: plan(load_scene("clutter"), seed=-1)),
    call("API arguments", "no boxes to generate", "generate_clutter_scene(0)", lambda: generate_clutter_scene(0)),
    call("API arguments", "three boxes side by side on the belt", "generate_conveyor_scene(6, group_size=3)",
         lambda: generate_conveyor_scene(6, group_size=3)),
    call("API arguments", "disturbance of boxes the scene lacks", "Disturbance(box_offsets={'box_99': ...}).check_scene(scene)",
         lambda: Disturbance(box_offsets={"box_99": (0.01, 0.0, 0.0)}).check_scene(load_scene("clutter"))),
]


def _row(case: BadInput) -> str:
    return f"| {case.group} | {case.what} | {case.given} | {case.run().replace('|', '&#124;')} |"


def _page(rows: list[str]) -> str:
    return "\n".join([
        "# What a bad input gives",
        "",
        "Every class of bad input, one example each, run through the command line or the API as a user meets it",
        "(generated by `tests/test_bad_input.py`, which fails when this page and the behaviour differ;",
        "`SYDEBO_WRITE_DOCS=1 python -m pytest tests/test_bad_input.py` rewrites it). The command line exits 2",
        "with one line on stderr, `COMMAND: message`, for every input error (1 for an unsolved task, 0 when",
        "there is nothing to do); the API raises a member of `sydebo.errors.SydeboError`. File names are",
        "relative to the working directory; scene files are `data/scenes/clutter.yaml` with one edit, PDDL",
        "texts `data/pddl/fig4/*` with one edit.",
        "",
        "| input | what is wrong | given | what the user sees |",
        "|---|---|---|---|",
        *rows,
        "",
    ])


def test_every_bad_input_class_gets_a_clear_error_and_the_table_says_so(tmp_path, monkeypatch):
    assert len(CASES) >= 25
    rows = []
    for index, case in enumerate(CASES):
        folder = tmp_path / f"case_{index}"
        folder.mkdir()
        for name, text in case.files.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_text(text)
        monkeypatch.chdir(folder)
        rows.append(_row(case))
    page = _page(rows)
    if os.environ.get("SYDEBO_WRITE_DOCS") == "1":
        PAGE.write_text(page)
    written = PAGE.read_text() if PAGE.is_file() else ""
    assert page == written, ("docs/bad_input.md differs from what the inputs give (SYDEBO_WRITE_DOCS=1 rewrites it):\n"
                             + "".join(difflib.unified_diff(written.splitlines(True), page.splitlines(True))))
