"""`python -m sydebo track RUN_DIR` on a real refined plan (two boxes, the quick planner config):
what it writes and measures, the boxes really carried, segments it cannot follow, bad folders.

The plan is the session's two-box plan (tests/conftest.py: planned and saved once per test session).
"""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from sydebo import cli, records, sim  # noqa: E402
from sydebo.records import load_plan  # noqa: E402
from sydebo.scenes import scene_from_dict  # noqa: E402
from sydebo.trajectory import RunData, Segment  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def plan_dir(two_box_run):
    return two_box_run  # the session's two-box plan (tests/conftest.py), read-only: tests copy it to add files


def copy_of(plan_dir, tmp_path) -> Path:
    return Path(shutil.copytree(plan_dir, tmp_path / "run"))


def run_track(*args):
    """As a user runs it: a new process."""
    return subprocess.run([sys.executable, "-m", "sydebo", "track", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=REPO)


def main_track(capsys, *args) -> tuple[int, str, str]:
    """The same command in this process (no second start-up of torch and MuJoCo): status, stdout, stderr."""
    status = cli.main(["track", *map(str, args)])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_track_adds_both_controllers_to_the_run(plan_dir, tmp_path):
    folder = copy_of(plan_dir, tmp_path)
    done = run_track(folder)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "PD + feed-forward" in done.stdout and "PD only" in done.stdout and str(folder.resolve()) in done.stdout
    assert {"tracking.parquet", "tracking.csv", "tracking.json"} <= {p.name for p in folder.iterdir()}
    record = records.load_run(folder)  # strict: the whole folder is still a valid run
    n = len(record["actions"])
    table = record["tracking"]
    assert len(table) == 2 * n and table.groupby("feedforward")["action"].apply(list).loc[True] == list(
        record["actions"]["action"])
    summary = record["tracking_summary"].set_index("feedforward")
    ff, pd_only = summary.loc[True], summary.loc[False]
    # measured 0.10 mm mean, 1.2 mm max (docs/sim.md); issue 7's target for the clutter plan: 2 mm, 1 cm
    assert ff["fingertip_error_mean"] <= 5e-4 and ff["fingertip_error_max"] <= 5e-3
    assert ff["segments_not_followed"] == 0 and bool(table[table["feedforward"]]["followed"].all())
    assert pd_only["fingertip_error_mean"] > 10 * ff["fingertip_error_mean"]  # measured 8 mm
    # every segment that moves a box holds it: the hold segments are tracked as well as the free ones
    held = record["summary"]["held_object"].to_numpy() != ""
    assert held.any()
    per_segment = table[table["feedforward"]].set_index("segment")["fingertip_error_max"].to_numpy()
    assert per_segment[held].max() <= 5e-3


def test_boxes_are_carried_to_their_tables(plan_dir):
    loaded = load_plan(plan_dir)
    scene = scene_from_dict(loaded.scene_data)
    report = sim.track(loaded)
    goals = {"box_1": "table_2", "box_0": "table_1"}  # the plan's moves
    assert {s.held_object for s in loaded.segments} - {None} == set(goals)
    last_held = loaded.segments[-1].held_object  # the release segment holds its box to its end
    for name, table_name in goals.items():
        box = next(b for b in scene.boxes if b.name == name)
        table = next(t for t in scene.tables if t.name == table_name)
        end = report.box_positions[name][-1]
        assert np.all(np.abs(end[:2] - table.centre) <= np.array(table.size) / 2)  # over the table ...
        height = end[2] - (table.top_z + box.size[2] / 2)
        if name == last_held:  # ... placed just above its top (the place pose's clearance)
            assert 0.0 < height <= 0.01
        else:  # ... released: resting on its top
            assert abs(height) <= 2e-3
        assert np.linalg.norm(end[:2] - box.position[:2]) > 0.3


def test_held_box_out_of_the_controllers_model_is_a_disturbance(plan_dir, tmp_path, capsys):
    folder = copy_of(plan_dir, tmp_path)
    status, out, err = main_track(capsys, folder, "--no-pd", "--no-payload-model")
    assert status == 1, out + err  # the hold segments sag beyond the tolerance
    assert "PD only" not in out and "not followed (PD + feed-forward)" in out
    table = records.load_run(folder)["tracking"]
    assert table["feedforward"].all()  # PD only was skipped, earlier results replaced
    held = records.load_run(folder)["summary"]["held_object"].to_numpy() != ""
    errors = table.set_index("segment")["fingertip_error_max"].to_numpy()
    assert errors[held].min() > 5e-3 and errors[~held].max() < errors[held].min()


def test_segment_too_fast_to_follow_is_reported(plan_dir, tmp_path, capsys):
    """The first segment played 3x faster than planned (same torques): over torque, reported per segment."""
    run = records.load_rundata(plan_dir)
    first, second = run.segments[:2]
    fast = Segment(first.action, first.t / 3, first.q, first.qd * 3, first.tau)
    shift = first.t_end - fast.t_end
    later = Segment(second.action, second.t - shift, second.q, second.qd, second.tau, gripper=second.gripper,
                    held_object=second.held_object)
    folder = records.write_run(RunData([fast, later], scene=run.scene, scene_data=run.scene_data), tmp_path / "fast",
                               record_config=records.RecordConfig(replay_html=False))
    status, _, err = main_track(capsys, folder, "--no-pd")
    assert status == 2 and "missing replay.html" in err  # strict by default
    status, out, err = main_track(capsys, folder, "--no-pd", "--mcap-only")
    assert status == 1, out + err
    lines = [line for line in out.splitlines() if line.startswith("not followed")]
    assert len(lines) >= 1 and f"segment 0 {first.action}: torque over the limit" in lines[0]
    table = records.load_run(folder, strict=False)["tracking"].set_index("segment")
    assert table.loc[0, "max_torque_ratio"] > 1.0 and not table.loc[0, "followed"]


def test_bad_run_folders_give_clear_errors(plan_dir, tmp_path, capsys, monkeypatch):
    done = run_track(tmp_path / "nowhere")
    assert done.returncode == 2 and "does not exist" in done.stderr and "Traceback" not in done.stderr

    def error_of(folder, *args) -> str:
        status, _, err = main_track(capsys, folder, *args)
        assert status == 2
        return err

    (tmp_path / "empty").mkdir()
    assert "has no run.mcap" in error_of(tmp_path / "empty")
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (plan_dir / "run.mcap").read_bytes()
    (cut / "run.mcap").write_bytes(data[: len(data) // 2])
    assert "is incomplete" in error_of(cut)  # half a plan is not tracked
    missing = copy_of(plan_dir, tmp_path)
    (missing / "summary.parquet").unlink()
    assert "is missing summary.parquet" in error_of(missing)
    run = records.load_rundata(plan_dir)
    monkeypatch.setattr(records, "SCHEMA_VERSION", 99)
    future = records.write_run(run, tmp_path / "future",
                               record_config=records.RecordConfig(replay_html=False))
    monkeypatch.undo()
    assert "schema version 99; this sydebo reads version 1" in error_of(future, "--mcap-only")
    with pytest.raises(SystemExit):
        cli.main(["track", str(plan_dir), "--no-pd", "--no-feedforward"])
    assert "not allowed with" in capsys.readouterr().err
