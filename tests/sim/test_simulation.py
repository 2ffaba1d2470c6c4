"""The plant driven step by step: the same execution as `track`, a reference changed mid-run, grasps
and releases by command, the observed state."""

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from sydebo import sim  # noqa: E402
from sydebo.kinematics import frame_pose  # noqa: E402
from sydebo.trajectory import RunData  # noqa: E402

from .helpers import (BELT_VELOCITY, Q_HOME, ROBOT_BASE, TABLE_TOP, belt_scene, planned_segment,  # noqa: E402
                      robot_and_tables, small_scene)


def test_stepping_a_plan_by_hand_is_track(robot, smooth_run):
    ref = sim.reference(smooth_run, 1e-3, robot)
    simulation = sim.Simulation(q0=ref.q[0], qd0=ref.qd[0], t0=ref.t[0])
    q = np.empty_like(ref.q)
    for i in range(ref.t.size):
        simulation.command(ref.q[i], ref.qd[i], ref.qdd_dynamics[i])
        q[i] = simulation.q
        simulation.step()
    np.testing.assert_array_equal(q, sim.track(smooth_run).q)  # the very same steps
    assert simulation.t == pytest.approx(ref.t[-1] + 1e-3)


def test_reference_changed_mid_run(robot, smooth_run):
    """Halfway along the smooth move, a new reference takes over from the commanded state: a cubic to
    Q_HOME in 1.5 s; the arm follows it and ends there at rest."""
    ref = sim.reference(smooth_run, 1e-3, robot)
    simulation = sim.Simulation(q0=ref.q[0], qd0=ref.qd[0])
    half = ref.t.size // 2
    for i in range(half):
        simulation.command(ref.q[i], ref.qd[i], ref.qdd_dynamics[i])
        simulation.step()
    q0, v0, duration = ref.q[half], ref.qd[half], 1.5
    s = np.arange(0.0, duration + 5e-4, 1e-3)[:, None] / duration
    delta = Q_HOME - q0
    a, b = 3 * delta - 2 * v0 * duration, -2 * delta + v0 * duration  # q = q0 + v0 T s + a s^2 + b s^3
    q = q0 + v0 * duration * s + a * s**2 + b * s**3
    qd = v0 + (2 * a * s + 3 * b * s**2) / duration
    qdd = (2 * a + 6 * b * s) / duration**2
    errors = []
    for k in range(s.size):
        simulation.command(q[k], qd[k], qdd[k])
        errors.append(np.abs(simulation.q - q[k]).max())
        simulation.step()
    simulation.command(Q_HOME, np.zeros(7))  # and stay there
    for _ in range(500):
        simulation.step()
    assert max(errors) <= 5e-3  # followed without a jump at the switch (the old plan's remainder dropped)
    np.testing.assert_allclose(simulation.q, Q_HOME, atol=1e-4)
    assert np.abs(simulation.qd).max() <= 1e-3


def test_grasp_and_release_by_command(robot):
    lift = planned_segment(robot, Q_HOME, Q_HOME + np.array([0.8, -0.3, 0, 0, 0, 0, 0]), 1.5)
    tcp = frame_pose(robot, torch.from_numpy(lift.q[0]), "wsg_tcp")[:3, 3].numpy()
    scene = small_scene(tuple(tcp + [0.0, 0.0, 0.7645]))  # the box between the fingers
    ref = sim.reference(RunData([lift]), 1e-3, robot)
    simulation = sim.Simulation(scene, q0=ref.q[0])
    attempt = simulation.command(ref.q[0], ref.qd[0], ref.qdd_dynamics[0], held="box_0")
    assert attempt.grasped and attempt.box == "box_0" and attempt.outside == 0.0 and simulation.grasps == [attempt]
    assert simulation.command(ref.q[0], ref.qd[0], ref.qdd_dynamics[0], held="box_0") is None  # already held
    for i in range(1, 1000):
        simulation.step()
        simulation.command(ref.q[i], ref.qd[i], ref.qdd_dynamics[i], held="box_0")
    state = simulation.state()
    assert state.held == "box_0" and state.t == pytest.approx(0.999)
    hand = simulation.fingertip_positions().mean(axis=0)
    assert np.linalg.norm(state.box_poses["box_0"][:3] - hand) <= 2e-3  # carried between the fingers
    lifted = state.box_poses["box_0"][2]
    simulation.command(ref.q[1000], ref.qd[1000], ref.qdd_dynamics[1000], held=None)  # let go
    for _ in range(200):
        simulation.step()
    state = simulation.state()
    assert state.held is None and state.box_poses["box_0"][2] < lifted - 0.1  # falling
    assert state.box_velocities["box_0"][2] < -1.0
    missed = sim.Simulation(small_scene(), q0=ref.q[0]).command(ref.q[0], ref.qd[0], held="box_0")
    assert not missed.grasped and missed.outside > 1.0 and missed.reason().startswith("box_0 not grasped")
    with pytest.raises(sim.SimError, match="cannot hold 'box_9'"):
        simulation.command(ref.q[0], ref.qd[0], held="box_9")


def test_contacts_are_observed_as_they_happen(robot):
    """The hand held above a table is commanded a few cm into it: the state lists the fingers' contacts."""
    with torch.no_grad():
        tips = np.stack([frame_pose(robot, torch.from_numpy(Q_HOME), name)[:3, 3].numpy() for name in sim.FINGERTIPS])
    tips += ROBOT_BASE
    table = {"name": "table_9", "role": "free", "centre": tips[:, :2].mean(axis=0).tolist(), "size": [0.3, 0.3],
             "top_z": tips[:, 2].min() - 0.01}
    scene = robot_and_tables(
        {"name": "table_0", "role": "init", "centre": [0.0, -0.9], "size": [0.1, 0.1], "top_z": TABLE_TOP}, table,
        boxes=[{"name": "box_0", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [0.0, -0.9, TABLE_TOP + 0.085]}],
        sorting={"red": ["table_0"], "black": []})
    simulation = sim.Simulation(scene, q0=Q_HOME)
    assert simulation.state().contacts == []
    lowered = Q_HOME + np.array([0.0, 0.06, 0.0, 0.0, 0.0, 0.0, 0.0])  # the shoulder tips the hand down
    for _ in range(1000):
        simulation.command(lowered, np.zeros(7))
        simulation.step()
    contacts = simulation.state().contacts
    assert contacts and {c.geom_b for c in contacts} == {"table_9"}
    assert all(c.geom_a.startswith("wsg_50_") and "_collision_" in c.geom_a for c in contacts)
    assert all(c.t == pytest.approx(0.999) and c.depth > 0.0 for c in contacts)
    assert sum(c.force for c in contacts) > 10.0  # the PD presses the hand onto the table
    log = simulation.contact_log()
    assert list(log.columns) == ["t", "geom_a", "geom_b", "depth", "force"] and len(log) > len(contacts)
    assert log["t"].min() > 0.0 and set(log["geom_b"]) == {"table_9"}


def test_the_settled_state_gives_each_box_its_mean_velocity():
    """After the settling time a box riding the belt moves at the belt's speed and a box resting on another
    one rests: the velocities are the mean over the last `SETTLE_WINDOW` (a stacked box's contacts
    chatter at 1 kHz)."""
    riding = sim.Simulation(belt_scene(), q0=Q_HOME).settled_state(0.5)
    np.testing.assert_allclose(riding.box_velocities["box_0"][:3], BELT_VELOCITY, atol=1e-4)
    x, y, z = 0.0, -0.9, TABLE_TOP + 0.085
    stacked = robot_and_tables(
        {"name": "table_0", "role": "init", "centre": [x, y], "size": [0.3, 0.3], "top_z": TABLE_TOP},
        boxes=[{"name": "box_0", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [x, y, z]},
               {"name": "box_1", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [x + 0.1, y, z]}],
        sorting={"red": ["table_0"], "black": []}, name="two_boxes")
    simulation = sim.Simulation(stacked, q0=Q_HOME)
    start = simulation.plant.boxes["box_1"]["qpos"]
    simulation.data.qpos[start: start + 3] = (x, y, z + 0.17)  # put on top of box_0 (no scene file stacks boxes)
    state = simulation.settled_state(1.0)
    assert state.t == pytest.approx(1.0)
    for name in ("box_0", "box_1"):
        assert np.linalg.norm(state.box_velocities[name][:3]) < 1e-3
    assert state.box_poses["box_1"][2] == pytest.approx(z + 0.17, abs=2e-3)  # still on top of box_0
