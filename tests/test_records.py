"""Run records: MCAP + parquet round trip, two independent MCAP readers, crashes, bad folders."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sydebo import records
from sydebo.records import (IncompleteRunWarning, Interrupted, RecordConfig, RunRecordError, RunWriter, index,
                            latest_run, load_plan, load_run, load_rundata, save_plan, write_run)
from sydebo.trajectory import RunData, Segment

REPO = Path(__file__).resolve().parent.parent
NO_HTML = RecordConfig(replay_html=False)


def make_run(n_segments=3, seed=0) -> RunData:
    """Random but well-formed segments: continuous, one holding a box with contact forces and residuals."""
    rng = np.random.default_rng(seed)
    segments, q0, t0 = [], np.zeros(7), 0.0
    for i in range(n_segments):
        n = 15 + 5 * i
        t = t0 + np.cumsum(np.r_[0.0, rng.uniform(0.01, 0.05, n)])
        q = np.vstack([q0, q0 + np.cumsum(rng.normal(scale=0.01, size=(n, 7)), 0)])
        qd = rng.normal(size=(n + 1, 7)) / 3.0
        if segments:
            qd[0] = segments[-1].qd[-1]
        held = i == 1
        quat = rng.normal(size=(n + 1, 4))
        pose = np.hstack([rng.normal(size=(n + 1, 3)), quat / np.linalg.norm(quat, axis=1, keepdims=True)])
        segments.append(Segment(
            action=["(move iiwa home box_0)", "(grasp iiwa box_0)", "(place iiwa box_0 table_1)"][i % 3],
            t=t, q=q, qd=qd, tau=rng.normal(scale=20.0, size=(n, 7)),
            lam=rng.normal(size=(n, 3)) if held else None,
            gripper=np.full(n + 1, 0.02 if held else 0.1), held_object="box_0" if held else None,
            object_poses={"box_0": pose} if held else {}, cost=float(rng.uniform(1, 10)) if i != 2 else float("nan"),
            status="converged",
            residuals={"q": np.geomspace(296.0, 1.2, 30), "dual:tau": np.geomspace(9053.0, 0.06, 30)} if held else {},
            info={"iterations": 12 + i, "subtask": 0},
        ))
        q0, t0 = q[-1], t[-1]
    return RunData(segments, scene="clutter", config={"planner": {"alpha": 1.5}, "seed": 7}, seed=7,
                   metadata={"note": "test"}, search_events=[{"kind": "expand", "node": 0, "cost": 0.0},
                                                             {"kind": "goal", "node": 5, "cost": 12.5}],
                   timings={"search": 1.25, "refine": 0.5})


@pytest.fixture(scope="module")
def run_data():
    return make_run()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, run_data):
    directory = tmp_path_factory.mktemp("run") / "clutter"
    write_run(run_data, directory, record_config=NO_HTML)
    return directory


def test_round_trip_is_exact(run_dir, run_data):
    record = load_run(run_dir, strict=False)
    assert record.complete and record.problems == []
    assert {"actions", "joints", "residuals", "gripper", "object_poses", "contact_forces", "search_events",
            "timings", "summary"} <= set(record)
    back = load_rundata(run_dir, strict=False)
    assert back.actions == run_data.actions and back.scene == "clutter" and back.seed == 7
    for a, b in zip(run_data.segments, back.segments, strict=True):
        for name in ("t", "q", "qd", "tau", "gripper"):
            assert np.max(np.abs(getattr(a, name) - getattr(b, name))) <= 1e-12, name
        assert a.equals(b)  # exactly, every field
    assert back.search_events == run_data.search_events and back.timings == run_data.timings
    assert back.config == run_data.config and back.metadata == run_data.metadata
    joints = record["joints"]
    assert len(joints) == sum(s.t.size for s in run_data.segments)
    assert list(joints.columns[:4]) == ["segment", "knot", "t", "q1"]
    assert joints.groupby("segment")["tau1"].apply(lambda c: c.isna().sum()).tolist() == [1, 1, 1]
    residuals = record["residuals"]
    assert set(residuals["name"]) == {"q", "dual:tau"} and len(residuals) == 60
    assert residuals[residuals["name"] == "q"]["value"].iloc[-1] == pytest.approx(1.2, rel=1e-12)


def test_summary_tables(run_dir, run_data):
    summary = pd.read_parquet(run_dir / "summary.parquet")
    csv = pd.read_csv(run_dir / "summary.csv")
    assert summary["action"].tolist() == run_data.actions
    np.testing.assert_array_equal(summary["cost"].to_numpy(), [s.cost for s in run_data.segments])
    np.testing.assert_array_equal(csv["max_abs_tau"].to_numpy(), [np.abs(s.tau).max() for s in run_data.segments])
    assert summary.loc[1, "res_q"] == pytest.approx(1.2) and summary.loc[1, "admm_iterations"] == 30
    pd.testing.assert_frame_equal(load_run(run_dir, strict=False)["summary"], summary)


def test_provenance_metadata(run_dir):
    meta = load_run(run_dir, strict=False).metadata
    assert meta["sydebo.run"]["schema_version"] == str(records.SCHEMA_VERSION)
    assert meta["sydebo.run"]["seed"] == "7" and meta["sydebo.run"]["scene"] == "clutter"
    assert meta["config"] == {"planner": {"alpha": 1.5}, "seed": 7}
    assert meta["versions"]["numpy"] == np.__version__ and meta["versions"]["mcap"] != "not installed"
    revision = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert meta["git"]["revision"] == (revision or "unknown")
    assert meta["sydebo.run_end"]["complete"] == "true"


class JsonDecoderFactory:
    """What the `mcap` package leaves to its users: a decoder for the ``json`` message encoding."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json" and schema is not None and schema.encoding == "jsonschema":
            return lambda data: json.loads(data)
        return None


def test_mcap_package_reads_with_its_decoders(run_dir, run_data):
    from mcap.decoder import DecoderFactory
    from mcap.reader import make_reader

    factory = type("Json", (DecoderFactory,), {"decoder_for": JsonDecoderFactory.decoder_for})()
    with open(run_dir / "run.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[factory])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.chunk_count >= len(run_data.segments)
        assert {c.topic for c in summary.channels.values()} == set(records.TOPICS)
        for schema in summary.schemas.values():
            parsed = json.loads(schema.data)
            assert schema.encoding == "jsonschema" and parsed["type"] == "object" and parsed["properties"]
        joints = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/plan/joints"], log_time_order=False)]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    expected = np.vstack([s.q for s in run_data.segments])
    np.testing.assert_array_equal(np.array([m["q"] for m in joints]), expected)
    # every joint message carries the fields its schema requires
    required = json.loads(summary.schemas[next(c.schema_id for c in summary.channels.values()
                                               if c.topic == "/plan/joints")].data)["required"]
    assert all(set(required) <= set(m) for m in joints)
    assert metadata["sydebo.run_end"]["complete"] == "true"


def test_every_message_matches_its_json_schema(run_dir):
    """What Foxglove relies on: each message valid under the JSON schema its channel names."""
    import jsonschema
    from mcap.reader import make_reader

    with open(run_dir / "run.mcap", "rb") as stream:
        reader = make_reader(stream)
        validators = {}
        counts = Counter()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic not in validators:
                validators[channel.topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[channel.topic].validate(json.loads(message.data))
            counts[channel.topic] += 1
    assert set(counts) == {topic for topic in records.TOPICS if not topic.startswith("/sim/")}  # a plan's run
    with pytest.raises(jsonschema.ValidationError):  # the schemas do constrain the messages
        validators["/tf"].validate({"transforms": [{"parent_frame_id": "world", "child_frame_id": "box_0"}]})


def test_foxglove_frame_transforms(run_dir, run_data):
    """``/tf`` is Foxglove's ``foxglove.FrameTransforms`` (its field names) holding the replay's frames."""
    from mcap.reader import make_reader
    from scipy.spatial.transform import Rotation  # an independent quaternion convention check

    from sydebo import playback
    from sydebo.scenes import load_scene

    with open(run_dir / "run.mcap", "rb") as stream:
        reader = make_reader(stream)
        messages = [(schema, channel, message.log_time, json.loads(message.data))
                    for schema, channel, message in reader.iter_messages(topics=["/tf"])]
    schema, channel = messages[0][:2]
    assert (schema.name, schema.encoding, channel.message_encoding) == ("foxglove.FrameTransforms", "jsonschema", "json")
    item = json.loads(schema.data)["properties"]["transforms"]["items"]
    assert set(item["required"]) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    times, links, boxes = playback.frames(run_data, load_scene("clutter"))
    frames = {**links, **boxes}
    assert len(messages) == times.size and "box_0" in frames and "iiwa_link_7" in frames
    worst = 0.0
    for f, (_, _, log_time, message) in enumerate(messages):
        assert len(message["transforms"]) == len(frames)
        for tf in message["transforms"]:
            assert tf["parent_frame_id"] == "world"
            stamp = tf["timestamp"]
            assert stamp["sec"] * 10**9 + stamp["nsec"] == log_time == round(times[f] * 1e9)
            pose = frames[tf["child_frame_id"]][f]
            p, r = tf["translation"], tf["rotation"]
            worst = max(worst, np.abs(np.array([p["x"], p["y"], p["z"]]) - pose[:3, 3]).max(),
                        np.abs(Rotation.from_quat([r["x"], r["y"], r["z"], r["w"]]).as_matrix() - pose[:3, :3]).max())
    assert worst <= 1e-12
    # the held box moves with the hand in segment 1, as in the replay
    box = np.array([[tf["translation"][k] for k in "xyz"] for *_, m in messages for tf in m["transforms"]
                    if tf["child_frame_id"] == "box_0"])
    assert np.ptp(box, axis=0).max() > 0.01


def test_independent_reader_small_mcap(run_dir, run_data):
    """small-mcap is a separate implementation of the format (it does not use the `mcap` package)."""
    import small_mcap

    with open(run_dir / "run.mcap", "rb") as stream:
        decoded = list(small_mcap.read_message_decoded(stream, decoder_factories=[small_mcap.JSONDecoderFactory()]))
    counts = Counter(m.channel.topic for m in decoded)
    n_knots = sum(s.t.size for s in run_data.segments)
    assert counts["/plan/actions"] == 3 and counts["/plan/joints"] == n_knots and counts["/plan/gripper"] == n_knots
    assert counts["/plan/object_poses"] == run_data.segments[1].t.size
    assert counts["/plan/contact_forces"] == run_data.segments[1].n_intervals
    assert counts["/solver/residuals"] == 30 and counts["/search/events"] == 2 and counts["/timings"] == 2
    assert counts["/tf"] == int(run_data.duration * 25) + 1  # the replay's 25 frames per second
    taus = np.array([m.decoded_message["tau"] for m in decoded
                     if m.channel.topic == "/plan/joints" and m.decoded_message["tau"] is not None])
    np.testing.assert_array_equal(np.sort(taus.ravel()), np.sort(np.vstack([s.tau for s in run_data.segments]).ravel()))
    with open(run_dir / "run.mcap", "rb") as stream:
        summary = small_mcap.get_summary(stream)
    assert summary.statistics.message_count == sum(counts.values())
    assert any(m.channel.message_encoding == "json" and m.schema.encoding == "jsonschema" for m in decoded)


CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_records import make_run
    from sydebo.records import RecordConfig, RunWriter
    run = make_run(3)
    writer = RunWriter({directory!r}, scene="clutter", config=run.config, seed=run.seed,
                       record_config=RecordConfig(flush_interval=0.05, replay_html=False))
    writer.add_segment(run.segments[0])
    writer.add_segment(run.segments[1])
    print("READY", flush=True)
    i = 0
    while True:  # keep streaming search events until killed
        writer.add_event("expand", node=i, cost=float(i))
        i += 1
        time.sleep(0.001)
""")


def test_killed_run_reads_back_incomplete(tmp_path):
    directory = tmp_path / "killed"
    code = CHILD.format(tests=str(Path(__file__).parent), directory=str(directory))
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, cwd=REPO)
    try:
        assert child.stdout.readline().strip() == b"READY"
        time.sleep(0.4)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL
    with pytest.warns(IncompleteRunWarning, match="incomplete"):
        record = load_run(directory)
    assert not record.complete and record.reason == "cut off"
    assert any("footer" in p for p in record.problems) and any("did not finish" in p for p in record.problems)
    assert record["actions"]["segment"].tolist() == [0, 1]
    assert len(record["search_events"]) > 10  # events flushed while it ran
    back = load_rundata(directory)
    expected = make_run(3)
    assert len(back.segments) == 2 and all(a.equals(b) for a, b in zip(expected.segments, back.segments))
    assert len(record["summary"]) == 2  # rebuilt from the MCAP: the run never wrote its tables


def test_truncated_files_read_up_to_the_cut(tmp_path, run_dir):
    data = (run_dir / "run.mcap").read_bytes()
    seen = []
    for fraction in (0.02, 0.2, 0.45, 0.7, 0.9, 0.99):
        directory = tmp_path / f"cut{fraction}"
        directory.mkdir()
        (directory / "run.mcap").write_bytes(data[: int(len(data) * fraction)])
        with pytest.warns(IncompleteRunWarning):
            record = load_run(directory)
        assert not record.complete
        seen.append(len(load_rundata(directory).segments))
    assert seen == sorted(seen) and seen[-1] == 3 and seen[0] == 0


def test_exception_inside_writer_marks_run_incomplete(tmp_path, run_data):
    directory = tmp_path / "failed"
    with pytest.raises(RuntimeError, match="solver blew up"):
        with RunWriter(directory, scene="clutter", record_config=NO_HTML) as writer:
            writer.add_segment(run_data.segments[0])
            raise RuntimeError("solver blew up")
    with pytest.warns(IncompleteRunWarning, match="solver blew up"):
        record = load_run(directory)
    assert not record.complete and record.reason == "error" and len(record["actions"]) == 1
    assert record.metadata["sydebo.run_end"]["error"] == "RuntimeError: solver blew up"
    with pytest.raises(RunRecordError, match="closed"):
        writer.add_event("late")


def test_bad_folders_give_clear_errors(tmp_path, run_dir, run_data):
    with pytest.raises(RunRecordError, match="does not exist"):
        load_run(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunRecordError, match="has no run.mcap"):
        load_run(tmp_path / "empty")
    with pytest.raises(RunRecordError, match="is missing replay.html"):
        load_run(run_dir)  # written without its replay page
    import shutil

    shutil.copytree(run_dir, tmp_path / "copy")
    (tmp_path / "copy" / "summary.parquet").unlink()
    with pytest.raises(RunRecordError, match="is missing summary.parquet, replay.html"):
        load_run(tmp_path / "copy")
    (tmp_path / "garbage").mkdir()
    (tmp_path / "garbage" / "run.mcap").write_bytes(b"this is not an mcap file at all")
    with pytest.raises(RunRecordError, match="not a readable MCAP"):
        load_run(tmp_path / "garbage")
    with pytest.raises(RunRecordError, match=r"already holds a run \(run.mcap, summary.parquet, summary.csv\); "
                                             "replace it with overwrite"):
        RunWriter(run_dir)


@pytest.mark.parametrize("where", ["a file", "below a file", "/proc"])
def test_unusable_folders_fail_when_the_writer_opens(tmp_path, where):
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    folder = {"a file": taken, "below a file": taken / "run", "/proc": Path("/proc/sydebo-run")}[where]
    message = {"a file": "is a file, not a folder", "below a file": "cannot create run folder .*: Not a directory",
               "/proc": "cannot create run folder /proc/sydebo-run: No such file or directory"}[where]
    with pytest.raises(RunRecordError, match=message):
        RunWriter(folder)
    assert taken.read_text() == "not a folder" and sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_interrupted_run_says_what_it_holds(tmp_path, run_data):
    directory = tmp_path / "interrupted"
    with pytest.raises(Interrupted):
        with RunWriter(directory, scene="clutter", record_config=NO_HTML) as writer:
            writer.add_segment(run_data.segments[0])
            for i in range(5):
                writer.add_event("expand", node=i)
            raise Interrupted(signal.SIGTERM)
    with pytest.warns(IncompleteRunWarning, match=r"incomplete run \(interrupted\): 1 segment\(s\), 5 search event\(s\); "
                                                  "the run stopped early: interrupted by SIGTERM"):
        record = load_run(directory)
    assert not record.complete and record.reason == "interrupted"
    assert record.metadata["sydebo.run_end"]["search_events"] == "5"
    assert Interrupted(signal.SIGINT).exit_status == 130 and Interrupted(signal.SIGTERM).exit_status == 143


def test_a_signal_while_the_run_file_opens_closes_it_as_an_interrupted_run(tmp_path, monkeypatch):
    """SIGTERM arriving after the file is created and before its header is on disk (here: while the
    package versions for the header are looked up) is held until the header is written, then closes the run
    as interrupted: the file is a readable run, not an empty one."""
    version = records._version

    def signalled_while_looking_up(name):
        os.kill(os.getpid(), signal.SIGTERM)
        return version(name)

    monkeypatch.setattr(records, "_version", signalled_while_looking_up)
    directory = tmp_path / "opened"
    with records.stop_on_signals(), pytest.raises(Interrupted, match="SIGTERM"):
        RunWriter(directory, scene="clutter", record_config=NO_HTML)
    with pytest.warns(IncompleteRunWarning, match="interrupted"):
        record = load_run(directory)
    assert not record.complete and record.reason == "interrupted"
    assert record.metadata["sydebo.run"]["scene"] == "clutter"
    assert records._held_signals is None  # nothing is held any more: a later signal interrupts at once
    with records.stop_on_signals(), pytest.raises(Interrupted):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)


def test_overwrite_replaces_the_whole_run(tmp_path, run_data):
    """The new run is written beside the old one and takes its place whole when it closes, also when it is
    interrupted: no file of the old run is left."""
    directory = tmp_path / "run"
    write_run(run_data, directory, record_config=NO_HTML)
    (directory / "tracking.json").write_text("{}")  # files of the old run the new one does not write
    (directory / "notes.txt").write_text("old")
    old_files = sorted(p.name for p in directory.iterdir())
    with RunWriter(directory, scene="clutter", overwrite=True, record_config=NO_HTML) as writer:
        assert writer.write_dir.parent == directory.resolve().parent and writer.write_dir.name.startswith(".run.new-")
        writer.add_segment(run_data.segments[0])
        assert sorted(p.name for p in directory.iterdir()) == old_files  # the old run, untouched meanwhile
        writer.finish()
        (writer.write_dir / "actions.txt").write_text("new")  # files added before the block ends move with it
    assert sorted(p.name for p in directory.iterdir()) == ["actions.txt", "run.mcap", "summary.csv", "summary.parquet"]
    assert len(load_run(directory, strict=False)["actions"]) == 1 and [p.name for p in tmp_path.iterdir()] == ["run"]
    with pytest.raises(Interrupted):
        with RunWriter(directory, scene="clutter", overwrite=True, record_config=NO_HTML) as writer:
            raise Interrupted(signal.SIGINT)
    assert sorted(p.name for p in directory.iterdir()) == ["run.mcap"]
    with pytest.warns(IncompleteRunWarning, match="interrupted by SIGINT"):
        assert load_run(directory).reason == "interrupted"
    # a folder without a run is written into, its other files left alone
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "point.json").write_text("{}")
    write_run(run_data, tmp_path / "mine", record_config=NO_HTML)
    assert (tmp_path / "mine" / "point.json").read_text() == "{}" and load_run(tmp_path / "mine", strict=False).complete


def test_foreign_mcap_and_other_schema_version(tmp_path, run_data, monkeypatch):
    from mcap.writer import Writer

    (tmp_path / "foreign").mkdir()
    with open(tmp_path / "foreign" / "run.mcap", "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.finish()
    with pytest.raises(RunRecordError, match="not a sydebo run record"):
        load_run(tmp_path / "foreign")

    monkeypatch.setattr(records, "SCHEMA_VERSION", 99)
    write_run(run_data, tmp_path / "future", record_config=NO_HTML)
    monkeypatch.undo()
    with pytest.raises(RunRecordError, match="schema version 99; this sydebo reads version 1"):
        load_run(tmp_path / "future")


def test_tables_of_another_version_are_refused(tmp_path, run_dir):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    summary = pd.read_parquet(copy / "summary.parquet")
    summary.attrs["schema_version"] = 2
    summary.to_parquet(copy / "summary.parquet")
    with pytest.raises(RunRecordError, match="summary.parquet has run-record schema version 2"):
        load_run(copy, strict=False)


def test_complete_run_folder_with_replay_page(tmp_path, run_data):
    """write_run writes the three files every run folder holds; load_run then reads it strictly."""
    from sydebo.scenes import load_scene, scene_to_dict

    run = RunData(run_data.segments, scene="clutter", scene_data=scene_to_dict(load_scene("clutter")), seed=1)
    directory = write_run(run, tmp_path / "full")
    assert {"run.mcap", "summary.parquet", "summary.csv", "replay.html"} <= {p.name for p in directory.iterdir()}
    record = load_run(directory)
    assert record.complete and record.metadata["scene"]["name"] == "clutter"
    assert "MeshCat.Viewer" in (directory / "replay.html").read_text()


def test_plan_round_trip(two_box_plan, tmp_path):
    """`save_plan` writes a plan's run folder, `load_plan` reads back an equal plan; the search events are
    stamped with the times they happened."""
    refined = two_box_plan
    folder = save_plan(refined, tmp_path / "run")
    for name in ("run.mcap", "summary.parquet", "replay.html", "plan.json"):
        assert (folder / name).is_file()
    events = load_run(folder)["search_events"]
    assert events["wall_time"].tolist() == [e["time"] for e in refined.search_events]
    assert events["wall_time"].is_monotonic_increasing and events["wall_time"].iloc[-1] > events["wall_time"].iloc[0]
    assert json.loads((folder / "plan.json").read_text())["actions"] == refined.actions
    loaded = load_plan(folder)
    assert loaded.actions == refined.actions and loaded.status == "solved"
    assert loaded.total_cost == refined.total_cost and loaded.search_cost == refined.search_cost
    assert loaded.stats == refined.stats and loaded.subtasks == refined.subtasks
    assert all(a.equals(b) for a, b in zip(loaded.segments, refined.segments))
    assert loaded.metadata["to_modes"] == refined.metadata["to_modes"]


# ------------------------------------------------------------------------------------------------
# a plan streamed while it is planned
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_subtasks():
    """Two decoupled boxes (two causal-graph subtasks), stage 1 only: about 5 s to plan on 2 cores."""
    import dataclasses

    from sydebo.planner import PlannerConfig
    from sydebo.scenes import generate_clutter_scene

    config = PlannerConfig.load(REPO / "experiments" / "configs" / "planner_quick.yaml")
    return generate_clutter_scene(2, seed=0, group_size=1), dataclasses.replace(config, refine=False)


def _plan_into(writer, scene, config, stop_after: str | None = None):
    """Plan ``scene`` streaming into ``writer``; ``stop_after``: an event kind after which the run is
    interrupted (as a signal would, `Interrupted` raised where the planner is)."""
    from sydebo.planner import plan

    def progress(kind, data):
        writer.add_planner_event(kind, data)
        if kind == stop_after:
            raise Interrupted(signal.SIGINT)

    return plan(scene, config=config, progress=progress)


def _writer_for(directory, scene, config):
    from sydebo.scenes import scene_to_dict

    return RunWriter(directory, scene=scene.name, scene_data=scene_to_dict(scene), config=config.to_dict(), seed=0)


def test_a_plan_is_streamed_as_it_is_planned(two_subtasks, tmp_path):
    """Search events are written as they happen and each subtask's segments as soon as it is solved
    (before the next subtask's search starts); the finished record is the plan."""
    from mcap.reader import make_reader

    scene, config = two_subtasks
    with _writer_for(tmp_path / "run", scene, config) as writer:
        result = _plan_into(writer, scene, config)
        assert len(writer.segments) == len(result.segments) == 8  # all streamed before the plan returned
        writer.finish_plan(result)
    loaded = load_plan(tmp_path / "run")
    assert loaded.status == "solved" and all(a.equals(b) for a, b in zip(loaded.segments, result.segments, strict=True))
    with open(tmp_path / "run" / "run.mcap", "rb") as stream:
        messages = [(channel.topic, message.publish_time, json.loads(message.data))
                    for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)]
    events = [(time, m) for topic, time, m in messages if topic == "/search/events"]
    starts = [time for time, m in events if m["kind"] == "search_start"]
    first_subtask = [time for topic, time, m in messages if topic == "/plan/actions" and m["segment"] < 4]
    assert len(starts) == 2 and max(first_subtask) < starts[1]  # subtask 1 recorded before subtask 2 was searched
    solved = [m["data"] for _, m in events if m["kind"] == "subtask_solved"]
    assert [(s["subtask"], len(s["actions"])) for s in solved] == [(0, 4), (1, 4)]
    walls = [m["wall_time"] for _, m in events]
    assert walls == sorted(walls) and walls[-1] - walls[0] > 1.0  # each stamped when it happened


def test_an_interrupted_plan_keeps_its_solved_subtasks(two_subtasks, tmp_path):
    scene, config = two_subtasks
    with pytest.raises(Interrupted):
        with _writer_for(tmp_path / "run", scene, config) as writer:
            _plan_into(writer, scene, config, stop_after="subtask_solved")
    with pytest.warns(IncompleteRunWarning, match=r"\(interrupted\): 4 segment\(s\)"):
        record = load_run(tmp_path / "run")
    assert record.reason == "interrupted" and record["search_events"]["kind"].tolist()[-1] == "subtask_solved"
    assert len(load_rundata(tmp_path / "run").segments) == 4
    with pytest.raises(RunRecordError, match="is incomplete .*interrupted by SIGINT"):
        load_plan(tmp_path / "run")


def test_an_unsolved_plan_is_recorded_with_its_report(tmp_path, run_data):
    from sydebo.planner import Plan, PlannerConfig

    unsolved = Plan(segments=[], scene="clutter", config=PlannerConfig().to_dict(), status="node_budget",
                    report="node budget spent", search_events=[{"kind": "expand", "time": 0.5, "depth": 0}])
    folder = save_plan(unsolved, tmp_path / "unsolved")
    assert sorted(p.name for p in folder.iterdir()) == ["plan.json", "run.mcap", "summary.csv", "summary.parquet"]
    record = load_run(folder)  # complete: strict needs no replay page for a run without segments
    assert record.complete and len(record["search_events"]) == 1
    back = load_plan(folder)
    assert (back.status, back.report, back.segments) == ("node_budget", "node budget spent", [])


# ------------------------------------------------------------------------------------------------
# the index of run folders
# ------------------------------------------------------------------------------------------------
def _indexed_tree(root: Path, run_data) -> None:
    """A complete plan (quick settings, tracked), an interrupted run, a plain run, a folder that is not a
    run, a run's own subfolder and a hidden folder."""
    import dataclasses

    from sydebo.planner import Plan, PlannerConfig

    quick = dataclasses.replace(PlannerConfig(), dt=0.05, refine=False)
    plan = Plan(segments=run_data.segments, scene="clutter", config=quick.to_dict(), seed=3, cost=12.5,
                timings={"query": 1.0, "total": 4.0}, metadata={"decompose": True, "n_solutions": 1})
    save_plan(plan, root / "plans" / "quick", record_config=NO_HTML)
    (root / "plans" / "quick" / "tracking.json").write_text(json.dumps({
        "format": records.FORMAT_NAME, "schema_version": records.SCHEMA_VERSION, "reports": [
            {"feedforward": True, "fingertip_error_max": 0.001, "segments_not_followed": 0, "config": {"kp": 100.0}},
            {"feedforward": False, "fingertip_error_max": 0.02, "segments_not_followed": 2, "config": {"kp": 100.0}}]}))
    write_run(run_data, root / "plans" / "quick" / "solution_1", record_config=NO_HTML)  # part of the run above
    with pytest.raises(Interrupted):
        with RunWriter(root / "stopped", scene="conveyor", seed=1) as writer:
            writer.add_event("expand", depth=0)
            raise Interrupted(signal.SIGINT)
    write_run(run_data, root / "plain", record_config=NO_HTML)
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a run")
    write_run(run_data, root / ".hidden", record_config=NO_HTML)


def test_index_lists_every_run_folder(tmp_path, run_data):
    _indexed_tree(tmp_path, run_data)
    table = index(tmp_path)
    assert table["run"].tolist() == ["plain", "plans/quick", "stopped"]
    rows = table.set_index("run")
    quick, stopped, plain = rows.loc["plans/quick"], rows.loc["stopped"], rows.loc["plain"]
    assert (quick["scene"], quick["status"], quick["complete"], quick["reason"]) == ("clutter", "solved", True, "finished")
    assert (quick["actions"], quick["cost"], quick["seed"], quick["time_total"]) == (3, 12.5, 3, 4.0)
    assert quick["tracking.ff.fingertip_error_max"] == 0.001 and quick["tracking.pd.segments_not_followed"] == 2
    assert (stopped["complete"], stopped["reason"], stopped["actions"], stopped["search_events"]) == (False, "interrupted", 0, 1)
    assert "interrupted by SIGINT" in stopped["problems"] and stopped["scene"] == "conveyor"
    # the settings that differ from the planner's defaults: those of the quick plan, and the plain run's own
    assert (quick["config.dt"], quick["config.refine"]) == (0.05, False)
    assert plain["config.planner.alpha"] == 1.5 and pd.isna(quick["config.planner.alpha"])
    assert quick["config_hash"] != plain["config_hash"] and len(quick["config_hash"]) == 12
    revision = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    assert set(table["git_revision"]) == {revision or "unknown"}
    assert latest_run(tmp_path, "scene == 'clutter' and status == 'solved'") == tmp_path / "plans" / "quick"
    with pytest.raises(RunRecordError, match="no complete run below .* matches \"scene == 'kitchen'\""):
        latest_run(tmp_path, "scene == 'kitchen'")
    empty = index(tmp_path / "notes")
    assert empty.empty and list(empty.columns) == list(records.INDEX_COLUMNS)
    with pytest.raises(RunRecordError, match="is not a folder"):
        index(tmp_path / "nowhere")


def test_runs_command_prints_sorts_and_writes_csv(tmp_path, run_data, capsys):
    import io

    from sydebo import cli

    _indexed_tree(tmp_path, run_data)
    assert cli.main(["runs", str(tmp_path), "--sort", "search_events"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:4] == ["run", "started", "scene", "status"] and "config.dt" in lines[0]
    assert [line.split()[0] for line in lines[1:]] == ["plans/quick", "stopped", "plain"]  # 0, 1, 2 events
    assert cli.main(["runs", str(tmp_path), "--csv", "--sort", "cost"]) == 0
    table = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert table["run"].tolist()[0] == "plans/quick" and "tracking.ff.fingertip_error_max" in table
    assert cli.main(["runs", str(tmp_path), "--sort", "speed"]) == 2
    assert capsys.readouterr().err.startswith("runs: no column 'speed' to sort by; the columns: run, started")
    assert cli.main(["runs", str(tmp_path / "notes")]) == 0
    assert capsys.readouterr().out.startswith("no run folders below")
