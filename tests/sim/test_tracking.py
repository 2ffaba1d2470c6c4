"""Tracking on MuJoCo: PD + feed-forward follows a plan; grasps, waits, over-torque and the run folder."""

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from sydebo import records, sim  # noqa: E402
from sydebo.errors import ConfigError  # noqa: E402
from sydebo.kinematics import frame_pose  # noqa: E402
from sydebo.trajectory import RunData, Segment  # noqa: E402

from .helpers import Q_HOME, planned_segment, small_scene  # noqa: E402


def test_tracking_with_and_without_feedforward(smooth_run):
    with_ff = sim.track(smooth_run, feedforward=True)
    pd_only = sim.track(smooth_run, feedforward=False)
    assert with_ff.t.size == 2001 and with_ff.q.shape == (2001, 7)
    assert with_ff.fingertip_error_mean <= 2e-4 and with_ff.fingertip_error_max <= 5e-4
    assert pd_only.fingertip_error_mean > 10 * with_ff.fingertip_error_mean  # feed-forward matters
    assert pd_only.fingertip_error_max <= 0.05  # PD alone still follows, loosely
    assert with_ff.followed and with_ff.segments.loc[0, "saturated_fraction"] == 0.0
    table = with_ff.segments
    assert list(table["action"]) == ["(move iiwa a b)"]
    assert table.loc[0, "fingertip_error_max"] == pytest.approx(with_ff.fingertip_error_max)
    spline = sim.track(smooth_run, config=sim.SimConfig(reference_acceleration="spline"))
    assert spline.fingertip_error_mean <= 5e-4
    # the plan was rolled out with RK4 on a model MuJoCo equals: with MuJoCo's RK4 what remains of
    # Euler's 0.05 mm is ~1e-9 m (so the error above is the integrator's, not the models')
    rk4 = sim.track(smooth_run, config=sim.SimConfig(integrator="rk4"))
    assert rk4.fingertip_error_max <= 1e-6 < with_ff.fingertip_error_mean


def test_damped_plant_with_compensation_tracks_too(smooth_run):
    """The controller's model inverts the plant's Euler step, whose joint damping is implicit: the
    damped plant then moves as the undamped one (without that, the wrist errs 4x more on a plan)."""
    report = sim.track(smooth_run, config=sim.SimConfig(joint_damping="urdf"))
    undamped = sim.track(smooth_run)
    assert report.fingertip_error_mean <= 2e-4
    assert np.abs(report.q - undamped.q).max() <= 1e-9


def test_over_torque_segment_is_reported(robot, smooth_run):
    first = smooth_run.segments[0]
    fast = planned_segment(robot, first.q[-1], Q_HOME, 0.15, t0=first.t_end, dt=0.005,
                           action="(move iiwa b a)", qd0=first.qd[-1])
    run = RunData([first, fast])
    run.check_continuity()
    report = sim.track(run)
    table = report.segments.set_index("segment")
    assert bool(table.loc[0, "followed"]) and table.loc[0, "saturated_fraction"] == 0.0
    assert not table.loc[1, "followed"]
    assert table.loc[1, "max_torque_ratio"] > 1.0 and table.loc[1, "saturated_fraction"] > 0.0
    assert "torque over the limit" in table.loc[1, "reason"]
    assert np.all(np.abs(report.tau) <= robot.effort_limit.numpy() + 1e-9)  # clipped at the limits


def test_held_box_moves_with_the_hand_and_is_released(robot, smooth_run):
    lift = planned_segment(robot, Q_HOME, Q_HOME + np.array([0.8, -0.3, 0, 0, 0, 0, 0]), 1.5,
                           action="(lift iiwa box_0)", held_object="box_0")
    tcp = frame_pose(robot, torch.from_numpy(lift.q), "wsg_tcp")[:, :3, 3].numpy()
    assert np.all(np.diff(tcp[:, 2]) >= 0)  # the hand only rises: the box leaves its table at once
    scene = small_scene(tuple(tcp[0] + [0.0, 0.0, 0.7645]))  # the box between the fingers at the start
    report = sim.track(RunData([lift]), scene=scene)
    box = report.box_positions["box_0"]
    hand = report.fingertip.mean(axis=1)
    assert np.linalg.norm(box[-1] - box[0]) > 0.3  # the box travelled with the hand
    distance = np.linalg.norm(box - hand, axis=1)
    assert distance[0] <= 1e-6 and distance.max() <= 1e-3  # rigidly attached
    # the controller's model carries the box (mass, inertia, pose in the hand): no sag
    assert report.fingertip_error_max <= 5e-4 and bool(report.segments.loc[0, "followed"])
    # a hold whose box is not in the gripper welds nothing: reported, the box left where it is
    missed = sim.track(RunData([lift]), scene=small_scene())
    assert not missed.segments.loc[0, "followed"]
    assert missed.segments.loc[0, "reason"].startswith("box_0 not grasped: the gripper's centre is 1.1")  # m outside
    np.testing.assert_allclose(missed.box_positions["box_0"][-1], small_scene().boxes[0].position, atol=2e-3)
    assert missed.fingertip_error_max <= 5e-4  # and the arm is not dragged towards it
    # without the grasp, the same motion leaves a box out of its way where it was
    free = Segment(lift.action, lift.t, lift.q, lift.qd, lift.tau)
    away = small_scene()
    unloaded = sim.track(RunData([free]), scene=away)
    np.testing.assert_allclose(unloaded.box_positions["box_0"][-1], away.boxes[0].position, atol=2e-3)
    assert unloaded.fingertip_error_max <= 5e-4
    # left out of the controller's model, the box's weight (in neither the plan's torques nor the
    # controller) is a disturbance the PD only partly rejects: the hand sags by about a centimetre
    sagging = sim.track(RunData([lift]), scene=scene, config=sim.SimConfig(payload_model=False))
    assert 20 * report.fingertip_error_mean < sagging.fingertip_error_mean <= 0.02
    assert sagging.box_positions["box_0"][-1, 2] < box[-1, 2] - 2e-3


def test_bad_input(smooth_run):
    with pytest.raises(sim.SimError, match="no segments"):
        sim.track(RunData([]))
    with pytest.raises(ConfigError, match="joint_damping: expected one of \\['zero', 'urdf'\\], got 'some'"):
        sim.SimConfig(joint_damping="some")
    with pytest.raises(ConfigError, match="integrator"):
        sim.SimConfig(integrator="leapfrog")
    seg = smooth_run.segments[0]
    ghost = Segment(seg.action, seg.t, seg.q, seg.qd, seg.tau, held_object="box_99")
    with pytest.raises(sim.SimError, match="box_99"):
        sim.track(RunData([ghost]), scene=small_scene())
    with pytest.raises(sim.SimError, match="torque_limits"):
        sim.build_model(None, sim.SimConfig(torque_limits=[1.0, 2.0]))


def test_track_run_adds_results_to_the_folder(tmp_path, smooth_run):
    import json

    directory = tmp_path / "run"
    records.write_run(smooth_run, directory, record_config=records.RecordConfig(replay_html=False))
    with pytest.raises(records.RunRecordError, match="missing replay.html"):
        sim.track_run(directory)  # a complete run folder has its replay page
    reports = sim.track_run(directory, strict=False)
    assert reports[True].fingertip_error_mean < reports[False].fingertip_error_mean
    record = records.load_run(directory, strict=False)
    table = record["tracking"]
    assert sorted(table["feedforward"].tolist()) == [False, True]
    assert table.set_index("feedforward").loc[True, "fingertip_error_max"] == pytest.approx(
        reports[True].fingertip_error_max)
    summary = record["tracking_summary"].set_index("feedforward")
    assert summary.loc[True, "fingertip_error_mean"] == reports[True].fingertip_error_mean  # exact through JSON
    assert summary.loc[False, "config.kp"] == 100.0 and summary.loc[True, "segments_not_followed"] == 0
    # tracking again replaces the results (PD only now)
    sim.track_run(directory, feedforward=[False], strict=False, config=sim.SimConfig(joint_damping="urdf"))
    record = records.load_run(directory, strict=False)
    assert record["tracking"]["feedforward"].tolist() == [False]
    assert record["tracking_summary"]["config.joint_damping"].tolist() == ["urdf"]
    # tables of another version are refused
    document = json.loads((directory / "tracking.json").read_text())
    (directory / "tracking.json").write_text(json.dumps({**document, "schema_version": 2}))
    with pytest.raises(records.RunRecordError, match="tracking.json has run-record schema version 2"):
        records.load_run(directory, strict=False)
    (directory / "tracking.json").unlink()
    with pytest.raises(records.RunRecordError, match="has tracking.parquet but not tracking.json"):
        records.load_run(directory, strict=False)
    with pytest.raises(sim.SimError, match="at least one"):
        sim.track_run(directory, feedforward=[], strict=False)


def test_box_stays_held_through_a_wait_between_two_holds(robot, smooth_run):
    first = smooth_run.segments[0]

    def later(t0, held):
        return Segment("(next)", first.t - first.t[0] + t0, first.q[::-1], -first.qd[::-1], first.tau[::-1],
                       held_object=held)

    a = Segment(first.action, first.t, first.q, first.qd, first.tau, held_object="box_0")
    run = RunData([a, later(a.t_end + 0.1, "box_0"), later(a.t_end + 2.2, None)])  # 0.1 s waits between
    ref = sim.reference(run, 1e-3, robot)
    held = np.array(sim.tracking._held_objects(run, ref), dtype=object)
    assert ref.waiting.sum() == 2 * 100
    first_wait, second_wait = np.flatnonzero(ref.waiting)[:100], np.flatnonzero(ref.waiting)[100:]
    assert set(held[first_wait]) == {"box_0"} and set(held[second_wait]) == {None}
    assert set(held[ref.segment == 0]) == {"box_0"} and set(held[(ref.segment == 2) & ~ref.waiting]) == {None}


def test_a_throw_lets_its_box_go_after_the_swing(robot):
    """A segment holding its box through hold and throw pieces, then free ones (a throw's
    follow-through), lets the box go where the free pieces start: it flies on with the hand's velocity."""
    lift = planned_segment(robot, Q_HOME, Q_HOME + np.array([0.8, -0.3, 0, 0, 0, 0, 0]), 1.5,
                           action="(throw iiwa box_0 bin_0)", held_object="box_0",
                           info={"pieces": [{"mode": "hold", "N": 70}, {"mode": "throw", "N": 30},
                                            {"mode": "free", "N": 50}]})
    assert sim.tracking.hold_end(lift) == pytest.approx(1.0)
    tcp = frame_pose(robot, torch.from_numpy(lift.q[0]), "wsg_tcp")[:3, 3].numpy()
    # the box's centre 4.5 cm under the TCP, as in the planner's top grasps (centred on the TCP, the
    # 17 cm block would reach 1.1 cm into the gripper's palm, and be pushed out of it when let go)
    report = sim.track(RunData([lift]), scene=small_scene(tuple(tcp + [0.0, 0.0, 0.7645 - 0.045])))
    distance = np.linalg.norm(report.box_positions["box_0"] - report.fingertip.mean(axis=1), axis=1)
    released = np.searchsorted(report.t, 1.0)
    assert np.ptp(distance[:released]) <= 1e-3  # carried through the swing ...
    assert distance[-1] > distance[0] + 0.05  # ... then free
    box = report.box_positions["box_0"]
    carried, flying = (box[released] - box[released - 5]) / 5e-3, (box[released + 5] - box[released]) / 5e-3
    assert np.linalg.norm(carried[:2]) > 0.3
    np.testing.assert_allclose(flying[:2], carried[:2], rtol=0.02)  # flies on with the velocity it was carried at
    assert bool(report.segments.loc[0, "followed"])
