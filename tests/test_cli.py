"""The `python -m sydebo` entry points, run as a user runs them."""

import json
import os
import subprocess
import sys

import pytest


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


def test_plan_reports_an_unreachable_goal(tmp_path):
    import dataclasses

    from sydebo.scenes import generate_clutter_scene, save_scene

    scene = generate_clutter_scene(2, seed=0, group_size=2)
    far = dataclasses.replace(scene, robot=dataclasses.replace(scene.robot, position=(-1.5, 0.0, scene.robot.position[2])))
    scene_file = tmp_path / "far.yaml"
    save_scene(far, scene_file)
    config = tmp_path / "quick.yaml"
    config.write_text("dt: 0.05\nrefine: false\n")
    done = subprocess.run([sys.executable, "-m", "sydebo", "plan", str(scene_file), "--config", str(config),
                           "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert "no IK solution" in done.stderr and "(on box_0 table_1)" in done.stderr
    assert json.loads((tmp_path / "run" / "plan.json").read_text())["status"] == "exhausted"


@pytest.mark.parametrize("args", [["nowhere.yaml"], ["clutter", "--solutions", "0"]])
def test_plan_rejects_bad_arguments(args):
    done = subprocess.run([sys.executable, "-m", "sydebo", "plan", *args], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip()

