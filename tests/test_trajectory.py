"""Shared trajectory types: validation, continuity, concatenation, duck-typed plans."""

import math
import types

import numpy as np
import pytest
import torch

from sydebo.trajectory import RunData, Segment, TrajectoryError, as_rundata


def make_segment(action="(move iiwa a b)", t0=0.0, n=10, q0=None, seed=0, **kwargs):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n + 1, 7))
    if q0 is not None:
        q[0] = q0
    return Segment(action, t0 + np.linspace(0.0, 1.0, n + 1), q, rng.normal(size=(n + 1, 7)),
                   rng.normal(size=(n, 7)), **kwargs)


def test_segment_converts_to_float64_copies():
    q = torch.zeros(3, 7, dtype=torch.float32)
    s = Segment("(move iiwa a b)", [0.0, 0.5, 1.0], q, np.zeros((3, 7)), np.zeros((2, 7)), gripper=[0.1, 0.1, 0.05])
    assert s.q.dtype == np.float64 and s.gripper.dtype == np.float64
    q[0, 0] = 5.0
    assert s.q[0, 0] == 0.0  # the segment owns its data
    assert s.n_intervals == 2 and s.duration == 1.0 and math.isnan(s.cost)
    np.testing.assert_allclose(s.dt, [0.5, 0.5])


@pytest.mark.parametrize("change, message", [
    (dict(tau=np.zeros((3, 7))), "tau has shape"),
    (dict(q=np.zeros((3, 6))), "q has shape"),
    (dict(t=[0.0, 1.0, 0.5]), "strictly increasing"),
    (dict(t=[0.0]), "at least 2 knots"),
    (dict(qd=np.full((3, 7), np.nan)), "non-finite"),
    (dict(gripper=[0.1, -0.1, 0.1]), ">= 0"),
    (dict(object_poses={"box_0": np.zeros((3, 7))}), "quaternions are not unit"),
    (dict(object_poses={"box_0": np.zeros((2, 7))}), "object_poses"),
    (dict(lam=np.zeros((3, 3))), "lam has shape"),
    (dict(residuals={"q": np.zeros((2, 2))}), "1-D"),
    (dict(action=""), "non-empty"),
    (dict(q="abc"), "not numeric"),
])
def test_segment_rejects_bad_input(change, message):
    fields = dict(action="(move iiwa a b)", t=[0.0, 0.5, 1.0], q=np.zeros((3, 7)), qd=np.zeros((3, 7)),
                  tau=np.zeros((2, 7)))
    fields.update(change)
    with pytest.raises(TrajectoryError, match=message):
        Segment(**fields)


def test_continuity_finds_each_jump():
    a = make_segment(n=5, gripper=np.full(6, 0.1), seed=1)
    b = Segment("(grasp iiwa box_0)", a.t[-1] + np.linspace(0, 1, 4), np.vstack([a.q[-1:], np.ones((3, 7))]),
                np.vstack([a.qd[-1:], np.ones((3, 7))]), np.zeros((3, 7)), gripper=np.full(4, 0.1))
    assert RunData([a, b]).continuity() == []
    RunData([a, b]).check_continuity()

    jumped = Segment(b.action, b.t + 0.5, b.q + 1e-6, b.qd, b.tau, gripper=np.full(4, 0.02))
    found = {d.quantity: d.jump for d in RunData([a, jumped]).continuity()}
    assert found.keys() == {"t", "q", "gripper"}
    assert found["t"] == pytest.approx(0.5) and found["q"] == pytest.approx(1e-6) and found["gripper"] == pytest.approx(0.08)
    # waiting between segments is allowed when asked; going back in time never is
    assert {d.quantity for d in RunData([a, jumped]).continuity(time_gaps=False)} == {"q", "gripper"}
    back = Segment(b.action, b.t - 0.5, b.q, b.qd, b.tau)
    assert "t" in {d.quantity for d in RunData([a, back]).continuity(time_gaps=False)}
    with pytest.raises(TrajectoryError, match="segment 1: q jumps"):
        RunData([a, jumped]).check_continuity()


def test_continuity_of_object_poses_ignores_quaternion_sign():
    pose = np.tile([0.5, 0.0, 0.8, 0.0, 1.0, 0.0, 0.0], (6, 1))
    a = make_segment(n=5, object_poses={"box_0": pose})
    b = make_segment("(place iiwa box_0 t)", t0=a.t[-1], n=5, q0=a.q[-1], object_poses={"box_0": -pose * [-1, -1, -1, 1, 1, 1, 1]})
    b.qd[0] = a.qd[-1]
    assert RunData([a, b]).continuity() == []
    moved = pose.copy()
    moved[:, 0] += 0.01
    c = make_segment("(place iiwa box_0 t)", t0=a.t[-1], n=5, q0=a.q[-1], object_poses={"box_0": moved})
    c.qd[0] = a.qd[-1]
    assert [d.quantity for d in RunData([a, c]).continuity()] == ["object:box_0"]


def test_concatenated_drops_shared_boundary_knots():
    a = make_segment(n=4, seed=1)
    b = make_segment("(grasp iiwa box_0)", t0=1.0, n=3, q0=a.q[-1], seed=2)
    c = make_segment("(lift iiwa box_0)", t0=3.0, n=2, seed=3)  # after a wait
    series = RunData([a, b, c]).concatenated()
    assert series["t"].shape == (5 + 3 + 3,)
    assert np.all(np.diff(series["t"]) > 0)
    np.testing.assert_array_equal(series["segment"], [0] * 5 + [1] * 3 + [2] * 3)
    np.testing.assert_array_equal(series["q"][4], a.q[-1])
    np.testing.assert_array_equal(series["q"][5], b.q[1])
    # torque at a knot is the one applied from it on
    np.testing.assert_array_equal(series["tau"][3], a.tau[3])
    np.testing.assert_array_equal(series["tau"][4], b.tau[0])
    np.testing.assert_array_equal(series["tau"][7], b.tau[-1])  # before the wait: held
    assert np.all(np.isnan(series["gripper"]))
    with pytest.raises(TrajectoryError, match="no segments"):
        RunData([]).concatenated()
    with pytest.raises(TrajectoryError, match="overlap"):
        RunData([a, make_segment(t0=0.5)]).concatenated()


def test_rundata_totals_and_duck_typed_plans():
    a = make_segment(cost=1.25)
    b = make_segment("(grasp iiwa box_0)", t0=1.0, cost=2.5)
    run = RunData([a, b], scene="clutter")
    assert run.actions == ["(move iiwa a b)", "(grasp iiwa box_0)"]
    assert run.total_cost == 3.75 and run.duration == 2.0
    assert as_rundata(run) is run
    plain = types.SimpleNamespace(action=a.action, t=a.t, q=a.q, qd=a.qd, tau=a.tau)
    plan = types.SimpleNamespace(segments=[plain], scene=types.SimpleNamespace(name="clutter"), timings={"x": 1.0})
    converted = as_rundata(plan)
    assert converted.scene == "clutter" and converted.segments[0].equals(Segment(a.action, a.t, a.q, a.qd, a.tau))
    with pytest.raises(TypeError, match="lacks"):
        as_rundata(types.SimpleNamespace(segments=[types.SimpleNamespace(action="x")]))
    with pytest.raises(TypeError, match="expected a RunData"):
        as_rundata(42)
    with pytest.raises(TrajectoryError, match="not a Segment"):
        RunData([plain])
