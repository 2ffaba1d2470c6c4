"""Collision model: URDF geometry and distances against Pinocchio + coal, covers, Jacobians, plans, errors."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
import torch

from sydebo import collision
from sydebo.collision import (FINGER_LINKS, CollisionError, ObstacleSet, base_pose, box_sphere_cover,
                              load_collision_model, min_clearance, scene_obstacles, signed_distances,
                              sphere_box_distance)
from sydebo.kinematics import body_poses, frame_pose, inverse_kinematics
from sydebo.records import load_rundata, write_run
from sydebo.scenes import SceneError, load_scene, save_scene, scene_from_dict, scene_to_dict
from sydebo.spatial import matrix_to_quaternion, quaternion_to_matrix
from sydebo.trajectory import RunData, Segment

coal = pytest.importorskip("coal")
pinocchio = pytest.importorskip("pinocchio")
import coal_oracle  # noqa: E402
from coal_oracle import coal_distance, coal_transform, pin_placements  # noqa: E402

CLUTTER, CONVEYOR = load_scene("clutter"), load_scene("conveyor")


# --------------------------------------------------------------------------------------------------
# Independent references: Pinocchio places the URDF's collision geometry, coal measures it


@pytest.fixture(scope="module")
def pin_geometry(robot):
    return coal_oracle.pin_geometry(robot)


def obstacle_poses(obstacles: ObstacleSet) -> list[tuple[object, object]]:
    """(coal.Box, its placement) of every obstacle of an unbatched set."""
    return [(coal.Box(*obstacles.size[o].tolist()),
             coal.Transform3s(obstacles.rotation[o].numpy(), obstacles.centre[o].numpy()))
            for o in range(len(obstacles.names))]


def random_q(robot, count: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return robot.q_lower + torch.rand(count, robot.nq, generator=generator, dtype=torch.float64) * (robot.q_upper - robot.q_lower)


def random_rotations(count: int, generator: torch.Generator) -> torch.Tensor:
    quat = torch.randn(count, 4, generator=generator, dtype=torch.float64)
    return quaternion_to_matrix(quat)


def random_boxes(points: torch.Tensor, seed: int) -> ObstacleSet:
    """Boxes of random size and orientation centred within 0.15 m of the given points: a mix of spheres
    inside, overlapping and clear of them."""
    generator = torch.Generator().manual_seed(seed)
    count = len(points)
    centre = points + 0.15 * (2 * torch.rand(count, 3, generator=generator, dtype=torch.float64) - 1)
    size = 0.02 + 0.38 * torch.rand(count, 3, generator=generator, dtype=torch.float64)
    return ObstacleSet(tuple(f"random_{i}" for i in range(count)), centre, random_rotations(count, generator), size)


def obstacle_sets(model, q: torch.Tensor) -> list[ObstacleSet]:
    """The clutter scene, the conveyor scene at 0 s and 30 s, and random boxes around the arm at q."""
    centres = model.sphere_centres(q)  # [S, 3]
    near = centres[torch.randint(len(centres), (12,), generator=torch.Generator().manual_seed(3))]
    return [scene_obstacles(CLUTTER), scene_obstacles(CONVEYOR), scene_obstacles(CONVEYOR, time=30.0),
            random_boxes(near, 7)]


# --------------------------------------------------------------------------------------------------
# Geometry


def test_urdf_shapes_are_pinocchios_collision_geometry(robot, pin_geometry):
    model = load_collision_model(robot)
    _, geometry = pin_geometry
    assert len(model.shapes) == geometry.ngeoms == 27
    q = random_q(robot, 5, 0)
    rotations, positions = body_poses(robot, q)
    for k in range(len(q)):
        placements = pin_placements(pin_geometry, q[k].numpy(), np.eye(4))
        for shape, reference, expected in zip(model.shapes, geometry.geometryObjects, placements):
            assert reference.name.rsplit("_", 1)[0] == shape.part
            if shape.kind == "sphere":
                assert isinstance(reference.geometry, coal.Sphere) and reference.geometry.radius == shape.size[0]
            else:
                assert isinstance(reference.geometry, coal.Box)
                assert np.allclose(2 * reference.geometry.halfSide, shape.size, atol=1e-15)
            if shape.body < 0:
                rotation, position = shape.rotation, shape.translation
            else:
                rotation = rotations[k, shape.body] @ shape.rotation
                position = rotations[k, shape.body] @ shape.translation + positions[k, shape.body]
            assert np.abs(rotation.numpy() - expected[:3, :3]).max() <= 1e-12
            assert np.abs(position.numpy() - expected[:3, 3]).max() <= 1e-12


def test_box_sphere_cover_contains_the_box_within_its_overshoot():
    for size, bound in (((0.05, 0.146, 0.072), 0.01), ((0.02, 0.02, 0.0685), 0.01), ((0.3, 0.01, 0.2), 0.004)):
        centres, radius, overshoot = box_sphere_cover(size, bound)
        half = np.array(size) / 2
        centres = centres.numpy()
        assert overshoot <= bound
        # every point of the box (a grid with its faces and corners) lies in some sphere
        grid = np.stack(np.meshgrid(*[np.linspace(-h, h, 15) for h in half], indexing="ij"), -1).reshape(-1, 3)
        reach = np.linalg.norm(grid[:, None] - centres[None], axis=-1).min(1)
        assert reach.max() <= radius * (1 + 1e-12)
        # every point of a sphere lies within the overshoot of the box, and the bound is reached
        directions = np.concatenate([np.eye(3), -np.eye(3), np.random.default_rng(0).normal(size=(500, 3))])
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        far = centres[:, None] + radius * directions[None]
        outside = np.linalg.norm(far - np.clip(far, -half, half), axis=-1)
        assert outside.max() <= overshoot + 1e-12
        assert outside.max() >= overshoot - 1e-12


def test_gripper_covers_and_their_overshoot(robot):
    model = load_collision_model(robot)
    spheres = {part: model.sphere_part.count(part) for part in model.parts}
    assert spheres == {**{f"iiwa_link_{i}": 3 for i in range(8)}, "wsg_50_base": 36,
                       "wsg_50_finger_left": 3, "wsg_50_finger_right": 3}
    assert model.overshoot("iiwa_link_3") == 0.0
    assert model.overshoot("wsg_50_base") == pytest.approx(0.009173, abs=1e-6)
    assert model.overshoot("wsg_50_finger_left") == pytest.approx(0.008175, abs=1e-6)


# --------------------------------------------------------------------------------------------------
# Distances against coal


def test_sphere_box_signed_distances_match_coal(robot, pin_geometry):
    """Every sphere (URDF spheres and the gripper covers, placed by Pinocchio) against every obstacle."""
    model = load_collision_model(robot)
    # each sphere's centre in its shape's frame, and its coal sphere
    offsets = [(model.shapes[i].rotation.T @ (c - model.shapes[i].translation)).numpy()
               for i, c in zip(model.sphere_shape, model.sphere_centre)]
    spheres = [coal.Sphere(float(r)) for r in model.sphere_radius]
    q = random_q(robot, 4, 1)
    ours, expected, inside = [], [], []
    for k in range(len(q)):
        placements = pin_placements(pin_geometry, q[k].numpy(), np.eye(4))
        centres = np.array([placements[i][:3, :3] @ offset + placements[i][:3, 3]
                            for i, offset in zip(model.sphere_shape, offsets)])
        at = [coal.Transform3s(np.eye(3), centre) for centre in centres]
        for obstacles in obstacle_sets(model, q[k]):
            pairs = model.pairs(obstacles, parts=model.parts)
            ours.append(signed_distances(model, obstacles, pairs, q[k]).numpy())
            boxes = obstacle_poses(obstacles)
            sphere, obstacle = pairs.sphere.tolist(), pairs.obstacle.tolist()
            expected.append([coal_distance(spheres[s], at[s], *boxes[o]) for s, o in zip(sphere, obstacle)])
            local = np.einsum("pki,pk->pi", obstacles.rotation[obstacle].numpy(),
                              centres[sphere] - obstacles.centre[obstacle].numpy())
            inside.append(np.all(np.abs(local) <= obstacles.size[obstacle].numpy() / 2, axis=1))
    ours, expected, inside = (np.concatenate(v) for v in (ours, expected, inside))
    assert np.abs(ours - expected).max() <= 1e-6
    # the three cases of the formula all occur: centre inside, sphere overlapping, clear
    assert inside.sum() >= 50 and (~inside & (expected < 0)).sum() >= 50 and (expected > 0).sum() >= 50


def test_covers_are_conservative_against_the_exact_urdf_geometry(robot, pin_geometry):
    """Per URDF collision element: the least distance of its spheres against coal's exact distance of the
    element (the gripper's boxes as boxes): d - delta <= ours, ours <= d when clear, ours <= 0 when not."""
    model = load_collision_model(robot)
    q = random_q(robot, 4, 2)
    tolerance = 1e-6
    worst_gap = {shape.part: 0.0 for shape in model.shapes if shape.kind == "box"}
    for k in range(len(q)):
        placements = pin_placements(pin_geometry, q[k].numpy(), np.eye(4))
        for obstacles in obstacle_sets(model, q[k]):
            pairs = model.pairs(obstacles)
            ours = signed_distances(model, obstacles, pairs, q[k])
            boxes = obstacle_poses(obstacles)
            for index, shape in enumerate(model.shapes):
                if shape.body < 0:
                    continue
                geometry = coal.Sphere(shape.size[0]) if shape.kind == "sphere" else coal.Box(*shape.size)
                placement = coal_transform(placements[index])
                of_shape = torch.tensor([model.sphere_shape[s] == index for s in pairs.sphere.tolist()])
                for o, (box, pose) in enumerate(boxes):
                    exact = coal_distance(geometry, placement, box, pose)
                    cover = float(ours[of_shape & (pairs.obstacle == o)].min())
                    delta = model.shape_overshoot[index]
                    assert cover >= exact - delta - tolerance
                    assert cover <= (exact if exact >= 0 else 0.0) + tolerance
                    if shape.kind == "box" and exact >= 0:
                        worst_gap[shape.part] = max(worst_gap[shape.part], exact - cover)
    # the covers' bound is close to what they really give away
    for part, gap in worst_gap.items():
        assert 0.5 * model.overshoot(part) <= gap <= model.overshoot(part) + tolerance, (part, gap)


def test_held_box_cover_follows_the_tcp_and_is_conservative(robot, pin_geometry):
    grasp = torch.eye(4, dtype=torch.float64)
    grasp[:3, :3] = quaternion_to_matrix(torch.tensor([0.9, 0.1, -0.3, 0.2], dtype=torch.float64))
    grasp[:3, 3] = torch.tensor([0.01, -0.02, 0.03])
    size = (0.06, 0.06, 0.17)
    model = load_collision_model(robot).with_held_box("box_0", size, grasp)
    pin_model, _ = pin_geometry
    data = pin_model.createData()
    tcp = pin_model.getFrameId(robot.tcp_frame)
    q = random_q(robot, 4, 4)
    for k in range(len(q)):
        pinocchio.framesForwardKinematics(pin_model, data, q[k].numpy())
        box_pose = coal_transform(data.oMf[tcp].homogeneous @ grasp.numpy())
        for obstacles in obstacle_sets(model, q[k]):
            pairs = model.pairs(obstacles, parts=["box_0"])
            ours = signed_distances(model, obstacles, pairs, q[k])
            for o, (box, pose) in enumerate(obstacle_poses(obstacles)):
                exact = coal_distance(coal.Box(*size), box_pose, box, pose)
                cover = float(ours[pairs.obstacle == o].min())
                assert exact - model.overshoot("box_0") - 1e-6 <= cover <= max(exact, 0.0) + 1e-6


# --------------------------------------------------------------------------------------------------
# Jacobians and batching


def jacobian_model(robot, device="cpu"):
    """The clutter robot holding box_0 2 cm ahead of the TCP."""
    grasp = torch.eye(4, dtype=torch.float64, device=device)
    grasp[0, 3] = 0.02
    robot = robot.to(device=device)
    return load_collision_model(robot, base_pose(CLUTTER, device=device)).with_held_box("box_0", (0.06, 0.06, 0.17), grasp)


def smooth_pairs(model, obstacles, pairs, q, clearance=1e-4) -> torch.Tensor:
    """[..., P] bool: pairs whose sphere centre is not within ``clearance`` of a point where the distance
    has a kink (inside a box, equally near two faces)."""
    centre = model.sphere_centres(q)[..., pairs.sphere, :]
    local = ((centre - obstacles.centre[..., pairs.obstacle, :])[..., None, :] @ obstacles.rotation[..., pairs.obstacle, :, :])[..., 0, :]
    gap = (obstacles.size[pairs.obstacle] / 2 - local.abs()).sort(-1).values
    return (gap[..., 0] < -clearance) | (gap[..., 1] - gap[..., 0] > clearance)


def test_jacobians_match_central_differences_and_autograd(robot):
    model = jacobian_model(robot)
    q = random_q(robot, 4, 5)
    points = model.sphere_centres(q).reshape(-1, 3)[::20]
    obstacles = random_boxes(points, 11)
    pairs = model.pairs(obstacles)
    distance, gradient = signed_distances(model, obstacles, pairs, q, jacobian=True)
    smooth = smooth_pairs(model, obstacles, pairs, q)
    assert smooth.float().mean() > 0.99 and (distance < 0).float().mean() > 0.05  # many penetrating pairs

    step = 1e-6
    eye = torch.eye(robot.nq, dtype=torch.float64)
    columns = [(signed_distances(model, obstacles, pairs, q + step * eye[j]) -
                signed_distances(model, obstacles, pairs, q - step * eye[j])) / (2 * step) for j in range(robot.nq)]
    differences = torch.stack(columns, -1)
    scale = gradient.abs().max()
    assert ((gradient - differences).abs()[smooth]).max() <= 1e-7 * scale

    for k in range(len(q)):
        automatic = torch.autograd.functional.jacobian(lambda x: signed_distances(model, obstacles, pairs, x), q[k],
                                                       vectorize=True, strategy="forward-mode")
        assert (gradient[k] - automatic).abs().max() <= 1e-7 * scale


def test_batched_distances_equal_per_sample_evaluation(robot, monkeypatch):
    model = jacobian_model(robot).placed(base_pose(CONVEYOR))
    B, N = 3, 5
    q = random_q(robot, B * N, 6).reshape(B, N, robot.nq)
    times = torch.linspace(0.0, 40.0, N, dtype=torch.float64)
    obstacles = scene_obstacles(CONVEYOR, time=times)  # belt boxes move: [N, O, 3]
    assert obstacles.centre.shape == (N, len(obstacles.names), 3)
    pairs = model.pairs(obstacles)
    active = torch.rand(B, N, len(pairs.part), generator=torch.Generator().manual_seed(0)) > 0.3
    pairs = pairs.with_active(active)
    margin = 0.02
    distance, gradient = signed_distances(model, obstacles, pairs, q, margin=margin, jacobian=True)
    assert distance.shape == (B, N, len(pairs.part)) and gradient.shape == (B, N, len(pairs.part), robot.nq)
    assert distance.dtype == gradient.dtype == torch.float64 and distance.device == q.device
    assert torch.isinf(distance[~active]).all() and (gradient[~active] == 0).all()
    for b in range(B):
        for n in range(N):
            at_knot = ObstacleSet(obstacles.names, obstacles.centre[n], obstacles.rotation[n], obstacles.size)
            single = pairs.with_active(active[b, n])
            d, j = signed_distances(model, at_knot, single, q[b, n], margin=margin, jacobian=True)
            assert torch.equal(torch.isinf(d), torch.isinf(distance[b, n]))
            assert (d - distance[b, n])[active[b, n]].abs().max() <= 1e-14
            assert (j - gradient[b, n]).abs().max() <= 1e-14
    unmasked = signed_distances(model, obstacles, pairs.with_active(torch.ones_like(active)), q)
    assert torch.equal(unmasked[active] - margin, distance[active])
    monkeypatch.setattr(collision, "CHUNK", 2 * len(pairs.part))  # two knots per chunk
    chunked, chunked_gradient = signed_distances(model, obstacles, pairs, q, margin=margin, jacobian=True)
    assert torch.equal(torch.isinf(chunked), torch.isinf(distance))
    assert (chunked - distance)[active].abs().max() <= 1e-14 and (chunked_gradient - gradient).abs().max() <= 1e-14


def test_sphere_box_distance_formula_by_hand():
    f64 = dict(dtype=torch.float64)
    box = dict(box_centre=torch.tensor([1.0, 2.0, 3.0], **f64), box_rotation=torch.eye(3, **f64),
               box_size=torch.tensor([0.4, 0.2, 0.1], **f64))  # x in [0.8, 1.2], y in [1.9, 2.1], z in [2.95, 3.05]
    cases = [([1.5, 2.0, 3.0], 0.3 - 0.05, [1, 0, 0]),  # 0.3 off the +x face
             ([1.0, 2.0, 2.96], -0.01 - 0.05, [0, 0, -1]),  # inside, 0.01 from the -z face
             ([1.3, 2.2, 3.0], math.hypot(0.1, 0.1) - 0.05, [0.5 ** 0.5, 0.5 ** 0.5, 0])]  # off the +x +y edge
    for centre, distance, normal in cases:
        d, n = sphere_box_distance(torch.tensor(centre, **f64), torch.tensor(0.05, **f64), **box)
        assert float(d) == pytest.approx(distance, abs=1e-12)
        assert n.tolist() == pytest.approx(normal, abs=1e-12)


# --------------------------------------------------------------------------------------------------
# Scene obstacles


def test_scene_obstacles_are_the_scenes_solids():
    obstacles = scene_obstacles(CONVEYOR, time=10.0)
    index = obstacles.index
    belt = CONVEYOR.belt
    assert obstacles.centre[index("belt")].tolist() == pytest.approx([*belt.centre, belt.top_z - belt.thickness / 2])
    assert obstacles.size[index("belt")].tolist() == pytest.approx([*belt.size, belt.thickness])
    # bin_0 is turned by pi/2: its depth (0.49, local x) lies along world y
    assert obstacles.centre[index("bin_0_bottom")].tolist() == pytest.approx([0.9, 0.55, 0.5045 + 0.005])
    assert obstacles.centre[index("bin_0_wall_x+")].tolist() == pytest.approx([0.9, 0.55 + 0.245 - 0.005, 0.5045 + 0.105])
    assert obstacles.size[index("bin_0_wall_x+")].tolist() == pytest.approx([0.01, 0.63, 0.21])
    assert obstacles.rotation[index("bin_0_wall_x+")] @ torch.tensor([1.0, 0, 0], dtype=torch.float64) == \
        pytest.approx(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), abs=1e-12)
    assert obstacles.centre[index("box_0")].tolist() == pytest.approx([0.585, -0.5 + 0.33, 0.831])
    pose = torch.tensor([0.1, 0.2, 0.3, math.cos(0.2), 0, 0, math.sin(0.2)], dtype=torch.float64)
    moved = scene_obstacles(CONVEYOR, {"box_0": pose}, exclude=("box_1",))
    assert "box_1" not in moved.names and moved.centre[moved.index("box_0")].tolist() == pytest.approx([0.1, 0.2, 0.3])
    assert moved.rotation[moved.index("box_0")][:2, 0].tolist() == pytest.approx([math.cos(0.4), math.sin(0.4)])
    tables = scene_obstacles(CLUTTER)  # a table is solid from the floor to its top
    assert tables.centre[tables.index("table_0")].tolist() == pytest.approx([0.7112, 0.0, 0.736 / 2])
    assert tables.size[tables.index("table_0")].tolist() == pytest.approx([0.7112, 0.762, 0.736])


def test_bin_parts_are_the_simulators_geometry():
    mujoco = pytest.importorskip("mujoco")
    from sydebo.sim import build_model

    sim = build_model(CONVEYOR)
    data = mujoco.MjData(sim.model)
    mujoco.mj_forward(sim.model, data)
    obstacles = scene_obstacles(CONVEYOR)
    names = [name for name in obstacles.names if name.startswith("bin_")]
    assert len(names) == 20
    for name in names:
        geom = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        o = obstacles.index(name)
        assert np.abs(data.geom_xpos[geom] - obstacles.centre[o].numpy()).max() <= 1e-12
        assert np.abs(data.geom_xmat[geom].reshape(3, 3) - obstacles.rotation[o].numpy()).max() <= 1e-12
        assert np.abs(2 * sim.model.geom_size[geom] - obstacles.size[o].numpy()).max() <= 1e-12


def clutter_with(obstacles: list[dict]) -> dict:
    data = scene_to_dict(CLUTTER)
    data["obstacles"] = obstacles
    return data


def test_scene_obstacles_round_trip_and_enter_the_obstacle_set(tmp_path):
    pillar = {"name": "pillar", "centre": [0.3, 0.6, 0.9], "size": [0.1, 0.1, 0.3], "yaw": 0.3}
    scene = scene_from_dict(clutter_with([pillar]))
    assert scene.obstacles[0].centre == (0.3, 0.6, 0.9) and scene.obstacles[0].yaw == 0.3
    save_scene(scene, tmp_path / "scene.yaml")
    assert load_scene(tmp_path / "scene.yaml") == scene
    assert "obstacles" not in scene_to_dict(CLUTTER)
    obstacles = scene_obstacles(scene)
    assert obstacles.names[-1] == "pillar"
    assert obstacles.size[-1].tolist() == [0.1, 0.1, 0.3]
    # touching a table top is allowed
    scene_from_dict(clutter_with([{"name": "plinth", "centre": [0.0, 0.762, 0.786], "size": [0.1, 0.1, 0.1]}]))


@pytest.mark.parametrize("obstacle, message", [
    ({"name": "flat", "centre": [0.3, 0.6, 0.9], "size": [0.1, 0.0, 0.3]}, "obstacles[0].size: expected a non-empty list of finite positive"),
    ({"name": "sunk", "centre": [0.3, 0.6, 0.9], "size": [0.1, -0.1, 0.3]}, "obstacles[0].size: expected a non-empty list of finite positive"),
    ({"name": "far", "centre": [0.3, math.inf, 0.9], "size": [0.1, 0.1, 0.3]}, "obstacles[0].centre[1]: expected a finite number"),
    ({"name": "box_3", "centre": [0.3, 0.6, 0.9], "size": [0.1, 0.1, 0.3]}, "obstacles[0].name: the name 'box_3' is taken by boxes[3]"),
    ({"name": "leg", "centre": [0.0, 0.762, 0.7], "size": [0.1, 0.1, 0.1]}, "obstacles[0]: leg overlaps table_1 (tables[2])"),
    ({"name": "crate", "centre": [0.66, -0.098, 0.85], "size": [0.1, 0.1, 0.1]}, "obstacles[0]: crate overlaps box_0 (boxes[0])"),
])
def test_bad_scene_obstacles_are_rejected(obstacle, message):
    with pytest.raises(SceneError, match=re.escape(message)):
        scene_from_dict(clutter_with([obstacle]))


def test_duplicate_scene_obstacles_are_rejected():
    pillar = {"name": "pillar", "centre": [0.3, 0.6, 0.9], "size": [0.1, 0.1, 0.3]}
    moved = dict(pillar, centre=[0.1, 0.6, 0.9])
    with pytest.raises(SceneError, match=re.escape("obstacles[1].name: the name 'pillar' is taken by obstacles[0]")):
        scene_from_dict(clutter_with([pillar, moved]))


# --------------------------------------------------------------------------------------------------
# Bad input


COLLISION = r"(<collision>\s*<origin[^>]*/>\s*<geometry>)"  # the start of a <collision> element, as group 1


def edited_urdf(robot, tmp_path, pattern: str, replacement: str):
    """The robot with its URDF edited: the first match of ``pattern`` replaced."""
    text = open(robot.urdf_path).read()
    edited, count = re.subn(pattern, replacement, text, count=1, flags=re.S)
    assert count == 1
    path = tmp_path / "edited.urdf"
    path.write_text(edited)
    return dataclasses.replace(robot, urdf_path=str(path))


def test_bad_robot_geometry_is_reported(robot, tmp_path):
    bare = edited_urdf(robot, tmp_path, r'(<link name="iiwa_link_4">.*?</inertial>).*?(</link>)', r"\1\2")
    with pytest.raises(CollisionError, match="link 'iiwa_link_4' .* has no <collision> geometry"):
        load_collision_model(bare)
    with pytest.raises(CollisionError, match="link 'wsg_50_connector' .* has no <collision> geometry"):
        load_collision_model(robot, required=["wsg_50_connector"])
    zero = edited_urdf(robot, tmp_path, COLLISION + r'<sphere radius="0.06"/>', r'\1<sphere radius="0"/>')
    with pytest.raises(CollisionError, match=r"link 'iiwa_link_3' collision <sphere> must be finite and > 0"):
        load_collision_model(zero)
    negative = edited_urdf(robot, tmp_path, COLLISION + r'<box size="0.02 0.02 0.0685"/>', r'\1<box size="0.02 -0.02 0.0685"/>')
    with pytest.raises(CollisionError, match=r"link 'wsg_50_finger_left' collision <box> must be finite and > 0"):
        load_collision_model(negative)
    cylinder = edited_urdf(robot, tmp_path, COLLISION + r'<sphere radius="0.055"/>', r'\1<cylinder radius="0.05" length="0.1"/>')
    with pytest.raises(CollisionError, match="link 'iiwa_link_5' collision <cylinder>: supported are <sphere radius> and <box size>"):
        load_collision_model(cylinder)
    with pytest.raises(CollisionError, match="max_overshoot must be > 0"):
        load_collision_model(robot, max_overshoot=0.0)
    with pytest.raises(CollisionError, match="held box 'box_0' size must be finite and > 0"):
        load_collision_model(robot).with_held_box("box_0", (0.06, 0.0, 0.17), torch.eye(4, dtype=torch.float64))


def test_bad_obstacles_pairs_and_margins_are_reported(robot):
    centre, rotation = torch.zeros(2, 3, dtype=torch.float64), torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    for size in ([[0.1, 0.1, 0.1], [0.1, 0.0, 0.1]], [[0.1, 0.1, 0.1], [0.1, -0.2, 0.1]]):
        with pytest.raises(CollisionError, match="obstacle 'shelf' has size .*finite and > 0"):
            ObstacleSet(("wall", "shelf"), centre, rotation, torch.tensor(size, dtype=torch.float64))
    with pytest.raises(CollisionError, match="unique"):
        ObstacleSet(("wall", "wall"), centre, rotation, torch.ones(2, 3, dtype=torch.float64))
    model = load_collision_model(robot)
    obstacles = scene_obstacles(CLUTTER)
    pairs = model.pairs(obstacles)
    q = torch.zeros(robot.nq, dtype=torch.float64)
    with pytest.raises(CollisionError, match=r"margin must be finite and >= 0 m, got -0.01"):
        signed_distances(model, obstacles, pairs, q, margin=-0.01)
    with pytest.raises(CollisionError, match=r"no parts \['iiwa_link_9'\]"):
        model.pairs(obstacles, parts=["iiwa_link_9"])
    with pytest.raises(CollisionError, match="no obstacle 'table_7'"):
        model.pairs(obstacles, obstacle_names=["table_7"])
    with pytest.raises(CollisionError, match=r"active must be \[..., 945\]"):
        pairs.with_active(torch.ones(3, dtype=torch.bool))
    with pytest.raises(CollisionError, match="contact_tolerance must be >= 0 m"):
        min_clearance(RunData([]), CLUTTER, robot, contact_tolerance=-0.001)


# --------------------------------------------------------------------------------------------------
# The clearance of a plan


DOWN = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)  # TCP x down


def tcp_path(robot, scene, points) -> torch.Tensor:
    """Joint positions [K, 7] that put a downward-pointing TCP at the world points, each IK seeded with the
    previous solution."""
    base = base_pose(scene)
    q, out = torch.tensor([0.0, 0.6, 0.0, -1.2, 0.0, 1.2, 0.0], dtype=torch.float64), []  # elbow up, away from q = 0
    for point in points:
        target = torch.eye(4, dtype=torch.float64)
        target[:3, :3], target[:3, 3] = DOWN, torch.tensor(point, dtype=torch.float64)
        result = inverse_kinematics(robot, torch.linalg.inv(base) @ target, robot.tcp_frame, q_seed=q, position_tolerance=1e-4,
                                    rotation_tolerance=1e-3, max_iterations=300)
        assert bool(result.success)
        q = result.q
        out.append(q)
    return torch.stack(out)


def segment(action, q, t0=0.0, dt=0.25, **fields) -> Segment:
    knots = len(q)
    return Segment(action=action, t=t0 + dt * np.arange(knots), q=np.asarray(q), qd=np.zeros((knots, 7)),
                   tau=np.zeros((knots - 1, 7)), **fields)


def exact_least_distance(robot, pin_geometry, scene, q, obstacles_at):
    """(distance, link, obstacle, knot) of coal's least distance between the URDF's exact collision
    geometry on moving links and the scene's obstacles over the knots q [K, 7]."""
    base = base_pose(scene).numpy()
    model = load_collision_model(robot)
    best = (math.inf, "", "", -1)
    for k in range(len(q)):
        boxes = obstacle_poses(obstacles_at(k))
        names = obstacles_at(k).names
        for shape, pose in zip(model.shapes, pin_placements(pin_geometry, q[k].numpy(), base)):
            if shape.body < 0:
                continue
            geometry = coal.Sphere(shape.size[0]) if shape.kind == "sphere" else coal.Box(*shape.size)
            for name, (box, box_pose) in zip(names, boxes):
                d = coal_distance(geometry, coal_transform(pose), box, box_pose)
                if d < best[0]:
                    best = (d, shape.part, name, k)
    return best


def test_min_clearance_reports_the_fingers_in_the_table(robot, pin_geometry, tmp_path):
    heights = [0.15, 0.10, 0.05, 0.02, -0.02, 0.02, 0.05, 0.10, 0.15]  # TCP above table_1's top (m)
    top = CLUTTER.tables[2].top_z
    q = tcp_path(robot, CLUTTER, [(0.0, 0.6, top + h) for h in heights])
    run = RunData([segment("(move iiwa)", q[:5]), segment("(move iiwa)", q[4:], t0=1.0)], scene="clutter")
    clearance = min_clearance(run, CLUTTER, robot)
    # the same from a run folder
    write_run(run, tmp_path / "run", replay_html=False)
    assert min_clearance(load_rundata(tmp_path / "run", strict=False), CLUTTER, robot) == clearance
    exact, link, obstacle, knot = exact_least_distance(robot, pin_geometry, CLUTTER, q, lambda k: scene_obstacles(CLUTTER))
    assert (obstacle, knot) == ("table_1", 4) and link in FINGER_LINKS
    assert clearance.obstacle == "table_1" and clearance.link in FINGER_LINKS and clearance.t == 1.0
    assert exact - load_collision_model(robot).overshoot(link) - 1e-9 <= clearance.distance <= exact + 1e-9
    assert -0.035 < clearance.distance < -0.0235  # the fingertips 3.5 mm past the TCP, 2 cm under the top


def test_min_clearance_leaves_the_grasped_box_to_the_fingers(robot):
    box = CLUTTER.box("box_3")
    top = box.position[2] + box.size[2] / 2
    # the right finger (at y - 0.06) right over the box, 2 cm into it
    q = tcp_path(robot, CLUTTER, [(box.position[0], box.position[1] + 0.06, top + h) for h in (0.1, -0.02)])
    pose = np.broadcast_to([*box.position, 1.0, 0.0, 0.0, 0.0], (2, 7))
    unrelated = min_clearance(RunData([segment("(move iiwa)", q, object_poses={"box_3": pose})]), CLUTTER, robot)
    assert (unrelated.link, unrelated.obstacle, unrelated.t) == ("wsg_50_finger_right", "box_3", 0.25)
    assert unrelated.distance < -0.02
    grasping = min_clearance(RunData([segment("(grasp-top iiwa box_3)", q, object_poses={"box_3": pose})]), CLUTTER, robot)
    assert not (grasping.link in FINGER_LINKS and grasping.obstacle == "box_3")
    assert grasping.distance > 0


def held_segment(path_xyz, **fields) -> Segment:
    """A segment holding box_4 along the world centre positions ``path_xyz`` (the arm stands upright)."""
    poses = np.array([[*p, 1.0, 0.0, 0.0, 0.0] for p in path_xyz])
    return segment("(move-to-table iiwa box_4 table_1)", np.zeros((len(poses), 7)), held_object="box_4",
                   object_poses={"box_4": poses}, **fields)


def test_min_clearance_checks_the_held_box_but_not_where_it_rests(robot):
    x, y, z = CLUTTER.box("box_4").position
    box_5 = CLUTTER.box("box_5")
    top_5 = box_5.position[2] + box_5.size[2] / 2
    half = CLUTTER.box("box_4").size[2] / 2
    overshoot = box_sphere_cover(CLUTTER.box("box_4").size, collision.DEFAULT_MAX_OVERSHOOT)[2]
    up = [(x, y, z), (x, y, z + 0.001), (x, y, z + 0.1), (x, y, z + 0.25)]
    down = up[::-1]
    clear = min_clearance(RunData([held_segment(up + down)]), CLUTTER, robot)
    assert clear.distance > 0.05  # lift-off and set-down are not collisions
    over_box_5 = (box_5.position[0], box_5.position[1], top_5 + half - 0.03)  # 3 cm into box_5
    dragged = min_clearance(RunData([held_segment(up + [over_box_5] + down)]), CLUTTER, robot)
    assert (dragged.link, dragged.obstacle, dragged.t) == ("box_4", "box_5", 1.0)
    assert -0.03 - overshoot <= dragged.distance <= -0.03 + 1e-9
    dipped = min_clearance(RunData([held_segment(up + [(x, y, z - 0.02)] + down)]), CLUTTER, robot)
    assert (dipped.link, dipped.obstacle, dipped.t) == ("box_4", "table_0", 1.0)  # back into the table mid-air
    assert -0.02 - overshoot <= dipped.distance <= -0.02 + 1e-9


def test_min_clearance_holds_a_box_without_recorded_poses_at_the_tcp(robot):
    """A held box without ``object_poses`` keeps its pose in the TCP frame: the same clearance as the box
    recorded at TCP(q_k) o grasp."""
    box_3 = CLUTTER.box("box_3")
    top = box_3.position[2] + box_3.size[2] / 2
    q = tcp_path(robot, CLUTTER, [(box_3.position[0], box_3.position[1], top + h) for h in (0.4, 0.3, 0.1, 0.3)])
    tcp = (base_pose(CLUTTER) @ frame_pose(robot, q, robot.tcp_frame)).numpy()
    grasp = np.eye(4)
    grasp[:3, :3] = DOWN.numpy().T  # box axes = world axes
    grasp[0, 3] = 0.04  # the box centre 4 cm below the TCP: its bottom 2.5 cm into box_3 at the lowest knot
    boxes = tcp @ grasp
    quat = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(boxes[:, :3, :3]))).numpy()
    recorded = np.concatenate([boxes[:, :3, 3], quat], 1)
    grasped = segment("(grasp-top iiwa box_4)", q[[0, 0]], object_poses={"box_4": recorded[[0, 0]]})
    runs = [RunData([grasped, segment("(move-to-table iiwa box_4 table_1)", q, t0=0.25, held_object="box_4",
                                      object_poses=poses)]) for poses in ({"box_4": recorded}, {})]
    a, b = (min_clearance(run, CLUTTER, robot) for run in runs)
    assert (a.link, a.obstacle, a.t) == ("box_4", "box_3", 0.75) and a.distance < -0.02
    assert (b.link, b.obstacle, b.t) == (a.link, a.obstacle, a.t) and b.distance == pytest.approx(a.distance, abs=1e-9)


@pytest.mark.gpu
def test_cuda_distances_and_jacobians_equal_the_cpu_ones(robot):
    q = random_q(robot, 64, 8).reshape(4, 16, robot.nq)
    results = []
    for device in ("cpu", "cuda"):
        model, obstacles = jacobian_model(robot, device), scene_obstacles(CLUTTER, device=device)
        results.append(signed_distances(model, obstacles, model.pairs(obstacles), q.to(device), jacobian=True))
    (distance, gradient), (gpu_distance, gpu_gradient) = results
    assert gpu_distance.device.type == "cuda" and gpu_distance.dtype == torch.float64
    assert (gpu_distance.cpu() - distance).abs().max() <= 1e-12
    assert (gpu_gradient.cpu() - gradient).abs().max() <= 1e-12
