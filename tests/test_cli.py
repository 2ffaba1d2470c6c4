"""The `python -m sydebo` entry points, run as a user runs them."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
QUICK_CONFIG = REPO / "experiments" / "configs" / "planner_quick.yaml"


def run_demo(args, timeout):
    return subprocess.run([sys.executable, "-m", "sydebo", "demo", *args], capture_output=True, text=True, timeout=timeout)


def test_demo_plans_tracks_and_says_where(tmp_path):
    """The demo's wiring on a generated one-box scene (the real one, the embedded clutter scene, is the
    slow test below): plan with refinement, the run folder, then the tracking results added to it."""
    from sydebo.records import load_run
    from sydebo.scenes import generate_clutter_scene, save_scene

    scene_file = tmp_path / "one_box.yaml"
    save_scene(generate_clutter_scene(1, seed=0), scene_file)
    out = tmp_path / "demo"
    done = run_demo(["--scene", str(scene_file), "--out", str(out)], timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"demo output in {out.resolve()}" in done.stdout
    for name in ("run.mcap", "replay.html", "summary.parquet", "plan.json", "actions.txt", "tracking.parquet"):
        assert (out / name).is_file(), name
    assert "PD + feed-forward" in done.stdout and "(release iiwa box_0 table_1)" in done.stdout
    record = load_run(out)
    assert len(record["actions"]) == 4 and not record["tracking"].empty


@pytest.mark.slow
def test_demo_on_the_embedded_clutter_scene(tmp_path):
    out = tmp_path / "demo"
    done = run_demo(["--out", str(out)], timeout=1200)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "plan.json").read_text())
    assert summary["status"] == "solved" and len(summary["actions"]) == 24
    assert (out / "tracking.json").is_file()


def test_demo_rejects_bad_arguments(tmp_path):
    done = run_demo(["--scene", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "x")], timeout=60)
    assert done.returncode == 2 and "missing.yaml" in done.stderr


def test_plan_writes_the_run_folder_and_an_action_table(tmp_path):
    """`plan` on a generated two-box scene (stage 1 only, coarse knots: a few seconds)."""
    import yaml

    from sydebo.records import load_plan
    from sydebo.scenes import generate_clutter_scene, save_scene

    scene_file = tmp_path / "two_boxes.yaml"
    save_scene(generate_clutter_scene(2, seed=0, group_size=2), scene_file)
    config = tmp_path / "quick.yaml"
    config.write_text(yaml.safe_dump({"dt": 0.05, "refine": False, "ddp": {"max_iterations": 30}}))
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "sydebo", "plan", str(scene_file), "--config", str(config), "--seed", "1",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "expansions" in done.stderr  # the progress bar
    assert "(release iiwa box_0 table_1)" in done.stdout and str(out.resolve()) in done.stdout
    summary = json.loads((out / "plan.json").read_text())
    assert summary["status"] == "solved" and len(summary["actions"]) == 8
    assert (out / "actions.txt").read_text().splitlines()[0].split()[:3] == ["#", "subtask", "action"]
    loaded = load_plan(out)
    assert loaded.actions == summary["actions"] and loaded.seed == 1


def _unreachable_scene(tmp_path) -> tuple[Path, Path]:
    """The two-box scene with the robot 1.5 m away (no IK solution: unsolved at once) and quick settings."""
    import dataclasses

    from sydebo.scenes import generate_clutter_scene, save_scene

    scene = generate_clutter_scene(2, seed=0, group_size=2)
    far = dataclasses.replace(scene, robot=dataclasses.replace(scene.robot, position=(-1.5, 0.0, scene.robot.position[2])))
    scene_file = tmp_path / "far.yaml"
    save_scene(far, scene_file)
    config = tmp_path / "quick.yaml"
    config.write_text("dt: 0.05\nrefine: false\n")
    return scene_file, config


def run_plan(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "sydebo", "plan", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_plan_reports_an_unreachable_goal(tmp_path):
    from sydebo.records import load_plan, load_run

    scene_file, config = _unreachable_scene(tmp_path)
    done = run_plan(scene_file, "--config", config, "--out", tmp_path / "run")
    assert done.returncode == 1
    assert "no IK solution" in done.stderr and "(on box_0 table_1)" in done.stderr
    assert json.loads((tmp_path / "run" / "plan.json").read_text())["status"] == "exhausted"
    record = load_run(tmp_path / "run")  # the search is recorded too: its events, no trajectories
    assert record.complete and len(record["actions"]) == 0 and len(record["search_events"]) > 0
    assert load_plan(tmp_path / "run").status == "exhausted"


def test_a_run_folder_is_refused_or_replaced_whole(two_box_run, tmp_path):
    """Without --overwrite a folder holding a run is refused before planning; with it, the new run
    (here unsolved) replaces the old one entirely: none of its files stay beside the new plan.json."""
    from sydebo.records import load_plan, load_run

    folder = Path(shutil.copytree(two_box_run, tmp_path / "run"))
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    scene_file, config = _unreachable_scene(tmp_path)
    refused = run_plan(scene_file, "--config", config, "--out", folder)
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1
    assert refused.stderr.startswith(f"plan: run folder {folder} already holds a run (run.mcap, summary.parquet")
    assert "--overwrite" in refused.stderr and "planning" not in refused.stderr
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    replaced = run_plan(scene_file, "--config", config, "--out", folder, "--overwrite")
    assert replaced.returncode == 1, replaced.stderr
    assert sorted(p.name for p in folder.iterdir()) == ["plan.json", "run.mcap", "summary.csv", "summary.parquet"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["far.yaml", "quick.yaml", "run"]  # nothing left aside
    record = load_run(folder)
    assert record.complete and len(record["actions"]) == 0 and load_plan(folder).status == "exhausted"


@pytest.mark.parametrize("where", ["a file", "below a file", "/proc"])
def test_plan_refuses_an_unusable_out_before_planning(tmp_path, where, capsys):
    """The run folder is opened before planning: an unusable --out is one line and exit 2, and no
    search starts (the default settings on the 11-box clutter scene would plan for many minutes)."""
    from sydebo import cli

    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    out = {"a file": taken, "below a file": taken / "run", "/proc": Path("/proc/sydebo-run")}[where]
    assert cli.main(["plan", "clutter", "--out", str(out)]) == 2
    done = capsys.readouterr()
    assert done.out == "" and done.err.startswith("plan: ") and done.err.count("\n") == 1
    assert "planning" not in done.err  # no progress bar: the search never started
    assert taken.read_text() == "not a folder"


def _wait_for_events(folder: Path, process, count: int, timeout: float = 240.0):
    """Poll the run file being written until it holds ``count`` search events."""
    from sydebo.records import IncompleteRunWarning, RunRecordError, load_run

    deadline = time.monotonic() + timeout
    while True:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no search events streamed"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", IncompleteRunWarning)
                if len(load_run(folder)["search_events"]) >= count:
                    return
        except RunRecordError:  # the file is not there yet, or its first records are not written yet
            pass
        time.sleep(0.2)


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupted_plan_keeps_the_run_so_far(tmp_path, signum, status):
    """`plan` on the 11-box clutter scene, signalled mid-search: exit 130 / 143, one line on stderr besides
    the progress bar, and a run folder that reads as interrupted with the events streamed so far."""
    from sydebo.records import IncompleteRunWarning, load_run

    out = tmp_path / "run"
    process = subprocess.Popen([sys.executable, "-m", "sydebo", "plan", "clutter", "--config", str(QUICK_CONFIG),
                                "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_events(out, process, count=2)
        process.send_signal(signum)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == status, stderr
    lines = [line for line in stderr.split("\n") if line.strip() and "planning clutter" not in line]  # not the bar
    name = signal.Signals(signum).name
    assert lines == [f"plan: interrupted by {name}; the run so far is in {out.resolve()} (incomplete)"]
    assert stdout == ""
    with pytest.warns(IncompleteRunWarning, match=f"interrupted by {name}"):
        record = load_run(out)
    assert not record.complete and record.reason == "interrupted"
    events = record["search_events"]
    assert len(events) >= 2 and events["kind"].iloc[0] == "search_start" and "expand" in set(events["kind"])
    assert events["wall_time"].is_monotonic_increasing and events["wall_time"].iloc[-1] > events["wall_time"].iloc[0]
    assert events["time"].is_monotonic_increasing  # the planner's own clock, in each event
    assert sorted(p.name for p in out.iterdir()) == ["run.mcap"]


@pytest.mark.parametrize("args", [["nowhere.yaml"], ["clutter", "--solutions", "0"]])
def test_plan_rejects_bad_arguments(args):
    done = subprocess.run([sys.executable, "-m", "sydebo", "plan", *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip()

