"""Reactive execution (sydebo.sim.execute): open loop against reactive on a belt that runs faster than
planned, boxes knocked off their surfaces (the symbolic search again), the schedule edits it makes, its
records, and its bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sydebo.config import load
from sydebo.errors import ConfigError
from sydebo.sim import Disturbance, ExecutionConfig, SimError, execute
from sydebo.sim.episodes import Episode, episode_grid, run_episode

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments" / "configs"


@pytest.fixture(scope="module")
def fast_belt_runs(upstream_plan, upstream_scene):
    fast = Disturbance(belt_speed_scale=1.2)
    return {replan: execute(upstream_plan, upstream_scene, fast, replan=replan) for replan in (False, True)}


def test_a_fast_belt_fails_open_loop_and_the_reactive_executor_recovers(fast_belt_runs):
    open_loop, reactive = fast_belt_runs[False], fast_belt_runs[True]
    assert not open_loop.success
    assert not open_loop.goals["satisfied"].all()  # its goal, not only a contact: the box is missed
    assert open_loop.replans.empty
    assert reactive.success, reactive.outcome.failures()
    assert reactive.goals["satisfied"].all()
    ran = reactive.replans[reactive.replans["status"] != "skipped"]
    assert len(ran) >= 1
    assert list(reactive.replans.columns) == ["t", "reason", "latency", "actions_replaced", "status"]
    assert (ran["latency"] >= 0).all() and (ran["latency"] < 30).all()


def test_the_reactive_grasp_meets_the_box_where_it_is(fast_belt_runs, upstream_plan):
    """The executed plan (the schedule after its edits) grasps when the box, early by the belt's 20 %,
    is under the gripper: the grasp starts earlier than planned."""
    planned = {s.action: s for s in upstream_plan.segments}
    executed = {s.action: s for s in fast_belt_runs[True].run.segments}
    grasp = next(a for a in planned if a.startswith("(grasp"))
    assert executed[grasp].t_start < planned[grasp].t_start - 1.0
    report = fast_belt_runs[True]
    assert report.boxes.loc[0, "sim_z"] < 0.72  # below the bin's rim: it went in
    assert report.fingertip_error_max < 0.05


def test_the_execution_record_round_trips(fast_belt_runs, upstream_scene, tmp_path):
    from sydebo.records import load_run, write_execution

    report = fast_belt_runs[True]
    folder = write_execution(report, tmp_path / "episode", upstream_scene)
    record = load_run(folder)
    execution = record["execution"]
    assert execution["summary"]["success"] is True
    assert execution["replans"]["status"].tolist() == report.replans["status"].tolist()
    assert execution["goals"]["satisfied"].all()
    joints = execution["joints"]
    np.testing.assert_array_equal(joints[[f"q{i + 1}" for i in range(7)]].to_numpy(), report.frame_q)
    poses = execution["box_poses"]
    assert set(poses["object"]) == {"box_0"} and len(poses) == len(report.frame_t)
    assert execution["disturbance"]["belt_speed_scale"] == 1.2
    assert len(record["actions"]) == len(report.run.segments)  # the plan as executed
    html = (folder / "replay.html").read_text()
    assert "MeshCat.Viewer" in html and "ghost" in html
    import json

    import jsonschema
    from mcap.reader import make_reader

    with open(folder / "run.mcap", "rb") as stream:  # the /sim messages are valid under their channels' schemas
        sim_topics = set()
        for schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            if channel.topic.startswith("/sim/"):
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
                sim_topics.add(channel.topic)
    assert {"/sim/joints", "/sim/boxes", "/sim/replans"} <= sim_topics


def test_the_execution_replay_shows_the_simulated_arm_and_the_ghost(fast_belt_runs, upstream_scene, tmp_path):
    from browser import colour_pixels, screenshot
    from sydebo import viz

    page = viz.write_execution_html(fast_belt_runs[True], upstream_scene, tmp_path / "replay.html",
                                    viz.ReplayConfig(play=False))
    counts = colour_pixels(screenshot(page, tmp_path / "replay.png"))
    assert counts["orange"] > 500 and counts["red"] > 20, counts


def test_open_loop_and_undisturbed_executions_need_no_replan(upstream_plan, upstream_scene):
    report = execute(upstream_plan, upstream_scene, Disturbance(), replan=True)
    assert report.success, report.outcome.failures()
    assert report.replans.empty


def _grasped(report):
    return [s.action for s in report.run.segments if s.action.startswith("(grasp")]


def test_a_box_knocked_off_the_table_leaves_the_plan_and_the_box_behind_it_is_still_sorted(two_box_plan):
    """The black box_1 stands in front of the red box_0; it starts off the table's edge and falls to the
    floor. The symbolic search from the observed state drops box_1's four actions (no goal is left for
    it and it no longer blocks box_0) and the approach to box_0 is planned from where the arm is."""
    world = load(Disturbance, EXPERIMENTS / "clutter_box_1_off_the_table.yaml")
    assert world.box_offsets == {"box_1": (0.0, -0.2, 0.0)}
    report = execute(two_box_plan, disturbance=world)
    (row,) = report.replans[report.replans["status"] == "resequenced"].itertuples()
    assert "box_1 expected on table_0, seen on no surface or bin" in row.reason
    assert "4 planned actions of box_1 dropped" in row.reason
    assert row.actions_replaced == 8  # box_1's four, and box_0's four planned again from elsewhere
    assert _grasped(report) == ["(grasp-side iiwa box_0)"]
    assert report.goals["satisfied"].all(), report.goals
    # what fails is box_1 itself: the plan no longer moves it, and it fell
    assert report.outcome.failures() and all(line.startswith("box_1 moved") for line in report.outcome.failures())


def test_a_box_knocked_off_the_belt_makes_its_goal_unreachable(upstream_plan, upstream_scene):
    report = execute(upstream_plan, upstream_scene, Disturbance(box_offsets={"box_0": (0.3, 0.0, 0.0)}))
    (row,) = report.replans.itertuples()
    assert row.status == "resequenced"
    assert "goal (in box_0 bin_3) unreachable: no action moves box_0 from no surface or bin" in row.reason
    assert _grasped(report) == []  # no grasp is tried where the box is not
    assert report.run.duration < 5.0  # the plan waited 14 s for the box: that is gone too
    assert not report.goals["satisfied"].any()


def test_episodes_share_their_worlds_across_modes(upstream_scene):
    grid = episode_grid([0.0, 1.0], ["open loop", "reactive"], 2, seed=5)
    assert [(e.magnitude, e.mode, e.seed) for e in grid[:4]] == [
        (0.0, "open loop", 5), (0.0, "open loop", 6), (0.0, "reactive", 5), (0.0, "reactive", 6)]
    with pytest.raises(ValueError, match="mode must be one of"):
        Episode(0, 0, 1.0, "closed loop")


def test_an_episode_is_reproduced_by_its_seed(upstream_plan, upstream_scene):
    episode = Episode(0, 3, 1.0, "open loop")
    first, second = (run_episode(upstream_plan, upstream_scene, episode) for _ in range(2))
    assert first.disturbance == second.disturbance
    np.testing.assert_array_equal(first.q, second.q)


def test_bad_input_is_a_clear_error(upstream_plan, upstream_scene, two_box_plan, tmp_path):
    with pytest.raises(ConfigError, match="observation_rate"):
        ExecutionConfig(observation_rate=-1.0)
    bad = tmp_path / "execution.yaml"
    bad.write_text("observation_rate: 20\nreplan_everything: true\n")
    with pytest.raises(ConfigError, match="replan_everything"):
        load(ExecutionConfig, bad)
    with pytest.raises(ConfigError, match="box_9"):
        execute(upstream_plan, upstream_scene, Disturbance(box_offsets={"box_9": (0.0, 0.0, 0.0)}))
    with pytest.raises(SimError, match="made for"):
        execute(two_box_plan, upstream_scene)  # a plan from another scene
    with pytest.raises(SimError, match="no segments"):
        execute(dataclasses.replace(upstream_plan, segments=[]), upstream_scene)


def test_the_execute_command_writes_its_episodes_refuses_a_used_folder_and_resumes(upstream_plan, tmp_path, capsys):
    import pandas as pd

    from sydebo.cli import main
    from sydebo.records import index, load_run, save_plan

    plan_dir, out = tmp_path / "plan", tmp_path / "episodes"
    save_plan(upstream_plan, plan_dir)
    command = ["execute", str(plan_dir), "--open-loop", "--out", str(out)]
    assert main(command) == 0
    first = pd.read_parquet(out / "episodes.parquet")
    assert first["episode"].tolist() == [0] and first["success"].all()
    assert load_run(out / "episode_000")["execution"]["summary"]["success"]
    runs = index(out).set_index("run")  # the experiment index lists the episode with its outcome
    assert runs.loc["episode_000", "execution.success"] and runs.loc["episode_000", "execution.replans"] == 0
    capsys.readouterr()
    assert main(command) == 2  # a folder with episodes in it: refused, nothing touched
    assert "not empty" in capsys.readouterr().err
    assert main(command + ["--episodes", "2", "--resume"]) == 0  # episode 0 kept, episode 1 run
    both = pd.read_parquet(out / "episodes.parquet")
    assert both["episode"].tolist() == [0, 1]
    pd.testing.assert_frame_equal(both.iloc[:1], first)
    empty = tmp_path / "no_plan"
    empty.mkdir()
    assert main(["execute", str(empty), "--out", str(tmp_path / "other")]) == 2
    assert "no_plan" in capsys.readouterr().err


def test_a_wait_stretches_and_shrinks_only_ahead_and_at_most_to_its_shortest(robot):
    """`_retimed` against the arithmetic: knots of the wait ahead of now spread evenly over the new span, the
    knots after it moved by the change; a shortening stops at MIN_WAIT_KNOT per knot ahead."""
    from sydebo.sim.executor import MIN_RETIME, MIN_WAIT_KNOT, _retimed

    from .helpers import Q_GOAL, Q_HOME, planned_segment

    move = planned_segment(robot, Q_HOME, Q_GOAL, 2.0)  # 200 knot intervals of 10 ms
    segment = dataclasses.replace(move, info={"pieces": [{"name": "transit", "N": 100}, {"name": "wait", "N": 100}]})
    longer, applied = _retimed(segment, "wait", 0.5, now=1.5)
    assert applied == 0.5
    np.testing.assert_array_equal(longer.t[:151], segment.t[:151])  # what is behind now stays
    np.testing.assert_allclose(longer.t[150:], np.linspace(segment.t[150], 2.5, 51), rtol=0, atol=1e-12)
    shorter, applied = _retimed(segment, "wait", -5.0, now=0.5)  # more than the wait has
    np.testing.assert_allclose(applied, 1.0 + MIN_WAIT_KNOT * 100 - 2.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.diff(shorter.t[100:]), MIN_WAIT_KNOT, rtol=0, atol=1e-12)
    assert _retimed(segment, "wait", 0.5, now=2.5) is None  # the wait is over
    assert _retimed(segment, "wait", MIN_RETIME / 2, now=0.5) is None  # too small to be worth it
    assert _retimed(segment, "hold", 0.5, now=0.5) is None  # no such piece
