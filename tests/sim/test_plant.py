"""The MuJoCo plant: its free dynamics are the planning model's, its sites the planning kinematics',
the controller's model carries the payload; names, the floor, the belt and the obstacles."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from sydebo import sim  # noqa: E402
from sydebo.dynamics import forward_dynamics  # noqa: E402
from sydebo.kinematics import frame_jacobian, frame_pose  # noqa: E402
from sydebo.scenes import load_scene  # noqa: E402

from .helpers import Q_HOME  # noqa: E402

def test_free_dynamics_match_planning_model(robot, random_states):
    q, qd, _, tau = random_states
    plant = sim.build_model(None, sim.SimConfig(contacts=False))
    mujoco_acc = sim.free_acceleration(plant, q.numpy(), qd.numpy(), tau.numpy())
    ours = forward_dynamics(robot, q, qd, tau).numpy()
    relative = np.linalg.norm(mujoco_acc - ours, axis=1) / np.linalg.norm(ours, axis=1)
    assert relative.max() <= 1e-6, relative.max()


def test_urdf_damping_is_the_only_difference(robot, random_states):
    q, qd, _, tau = (x[:32] for x in random_states)
    damped = sim.build_model(None, sim.SimConfig(contacts=False, joint_damping="urdf"))
    mujoco_acc = sim.free_acceleration(damped, q.numpy(), qd.numpy(), tau.numpy())
    undamped = forward_dynamics(robot, q, qd, tau).numpy()
    assert np.abs(mujoco_acc - undamped).max() > 1e-2  # the damping is really there ...
    with_damping = forward_dynamics(robot, q, qd, tau - robot.damping * qd).numpy()
    relative = np.linalg.norm(mujoco_acc - with_damping, axis=1) / np.linalg.norm(with_damping, axis=1)
    assert relative.max() <= 1e-6  # ... and it is exactly the URDF's 0.5 N m s/rad


def test_fingertip_sites_match_planning_kinematics(robot):
    import mujoco

    scene = load_scene("clutter")
    plant = sim.build_model(scene)
    data = mujoco.MjData(plant.model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-1.5, 1.5, 7)
        data.qpos[plant.qpos] = q
        mujoco.mj_kinematics(plant.model, data)
        for site, name in zip(plant.fingertip_sites, sim.FINGERTIPS):
            ours = frame_pose(robot, torch.from_numpy(q), name)[:3, 3].numpy()
            world = sim.tracking._world_from_base(plant, ours[None])[0]
            np.testing.assert_allclose(data.site_xpos[site], world, atol=1e-9)
    assert np.allclose(world[:2], scene.robot.position[:2], atol=1.0)  # placed at the scene's base


def test_controller_model_carries_the_payload(robot):
    """Static check against our own kinematics: a payload of mass m at point c of the last link adds
    J_c(q)^T m g to the joint torques at rest (J_c: the point's linear Jacobian)."""
    controller = sim.ControllerModel()
    rng = np.random.default_rng(5)
    q, zero = rng.uniform(-1.5, 1.5, 7), np.zeros(7)
    empty = controller.inverse_dynamics(q, zero, zero)
    mass, point = 0.7, np.array([0.02, -0.01, 0.15])
    controller.hold(mass, [1e-3, 2e-3, 3e-3], [0.0, 0.0, 0.03], [1.0, 0.0, 0.0, 0.0], point - [0.0, 0.0, 0.03],
                    [0.0, 1.0, 0.0, 0.0])  # the inertial frame 3 cm along the body's z, the body flipped
    loaded = controller.inverse_dynamics(q, zero, zero)
    qt = torch.from_numpy(q)
    pose = frame_pose(robot, qt, sim.HAND).numpy()
    jac = frame_jacobian(robot, qt, sim.HAND).numpy()
    offset = pose[:3, :3] @ (point - [0.0, 0.0, 0.06])  # the flipped body puts its inertial frame at z - 0.03
    linear = jac[:3] - np.cross(offset, jac[3:].T).T  # v_c = v + w x r
    expected = linear.T @ (-mass * robot.gravity.numpy())
    np.testing.assert_allclose(loaded - empty, expected, atol=1e-10)
    controller.release()
    np.testing.assert_allclose(controller.inverse_dynamics(q, zero, zero), empty, atol=1e-12)



def test_every_geom_has_a_readable_name():
    plant = sim.build_model(load_scene("conveyor"))
    names = [plant.geom_name(g) for g in range(plant.model.ngeom)]
    assert None not in names and len(set(names)) == len(names)
    robot = {name for name, is_robot in zip(names, plant.robot_geoms) if is_robot}
    assert {"iiwa_link_0_collision_0", "iiwa_link_7_collision_2", "wsg_50_base_collision_0",
            "wsg_50_finger_left_collision_0", "wsg_50_finger_right_collision_0"} <= robot
    assert all("_collision_" in name for name in robot) and len(robot) == 27  # the URDF's collision geoms
    assert {"floor", "belt_surface", "bin_0_bottom", "bin_3_wall_y+", "box_4_geom"} <= set(names) - robot


def test_belt_carries_its_boxes():
    """Every box resting on the belt moves with it: after 10 s within 1 mm of the scene's prediction
    (measured 0.11 mm: the contact's settling into the belt), at the belt's velocity."""
    scene = load_scene("conveyor")
    simulation = sim.Simulation(scene, q0=Q_HOME)
    for _ in range(10_000):
        simulation.step()
    state = simulation.state()
    assert state.t == pytest.approx(10.0)
    for box in scene.boxes:
        drift = np.linalg.norm(state.box_poses[box.name][:3] - scene.box_position_at(box.name, state.t))
        assert drift <= 1e-3, (box.name, drift)
        np.testing.assert_allclose(state.box_velocities[box.name][:3], scene.belt.velocity, atol=1e-4)
    assert state.box_poses["box_0"][1] - scene.box("box_0").position[1] == pytest.approx(0.33, abs=1e-3)
    assert simulation.contact_log().empty  # the arm, held at Q_HOME, touched nothing


def test_an_obstacle_is_a_static_box_nothing_may_touch(pillar_scene, smooth_run):
    """A scene obstacle is a static box at its pose and size; a box dropped onto it is an unintended
    contact of the box with the obstacle."""
    (pillar,) = pillar_scene.obstacles
    simulation = sim.Simulation(pillar_scene, q0=Q_HOME)
    plant, data = simulation.plant, simulation.data
    (geom,) = np.flatnonzero(plant.obstacle_geoms)
    assert plant.geom_name(geom) == "pillar"
    np.testing.assert_allclose(plant.model.geom_size[geom], [0.1, 0.06, 0.1], atol=1e-12)  # MuJoCo's half sizes
    np.testing.assert_allclose(data.geom_xpos[geom], pillar.centre, atol=1e-12)
    c, s = math.cos(pillar.yaw), math.sin(pillar.yaw)
    np.testing.assert_allclose(data.geom_xmat[geom].reshape(3, 3), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    start, half_height = plant.boxes["box_1"]["qpos"], pillar_scene.box("box_1").size[2] / 2
    data.qpos[start: start + 3] = (*pillar.centre[:2], pillar.solid().z_range()[1] + half_height + 0.01)  # 1 cm above
    for _ in range(300):
        simulation.step()
    contacts = sim.evaluate_outcome(smooth_run, pillar_scene, simulation.state(), simulation.contact_log()).contacts
    assert contacts[["geom_a", "geom_b"]].values.tolist() == [["box_1_geom", "pillar"]]
    assert contacts["force"].iloc[0] > 0.5  # box_1's weight, 1.2 N, rests on it


def test_the_simulator_loads_no_planning_layer():
    """The judge is independent of what it judges: importing and running sydebo.sim loads neither the
    optimiser, the query, the planner nor the search."""
    code = ("import sys, sydebo.sim, sydebo.sim.tracking; "
            "print(sorted(m for m in sys.modules if m.split('.')[:2] in "
            "(['sydebo', 'to'], ['sydebo', 'query'], ['sydebo', 'planner'], ['sydebo', 'search'])))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[2])  # this checkout's sydebo
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
