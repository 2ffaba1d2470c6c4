"""Stage 2 refines a push stroke in the push contact mode (docs/planner.md, "Contact modes in the planner").

The smallest scene with a push: the paper's conveyor cut down to the large box_4, placed on the belt at
y = 0.2 so that the arm waits 4 s, not 65 s, for it to reach the push lane (bin_0's release point);
quick config (dt 0.05). One plan (about 25 s on the 2-core machine) is shared by the tests.
"""

import dataclasses

import numpy as np
import pytest

from sydebo.planner import PlannerConfig, plan, resolve_to_modes
from sydebo.query.geometry import base_pose
from sydebo.scenes import box_body, load_scene
from sydebo.to.contact import ContactConfig

from .helpers import PUSH_TORQUE_TOLERANCE, QUICK_YAML, push_torque_residuals

BOX = "box_4"


@pytest.fixture(scope="module")
def scene():
    conveyor = load_scene("conveyor")
    box = next(b for b in conveyor.boxes if b.name == BOX)
    box = dataclasses.replace(box, position=(box.position[0], 0.2, box.position[2]))
    return dataclasses.replace(conveyor, name=f"conveyor[{BOX}]", boxes=(box,))


@pytest.fixture(scope="module")
def pushed(scene, robot):
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert result.actions == [f"(move-to-push iiwa {BOX} bin_0 belt)", f"(push iiwa {BOX} bin_0)"]
    return result


@pytest.fixture(scope="module")
def stroke(pushed):
    segment = pushed.segments[1]
    (piece,) = segment.info["pieces"]
    assert piece["name"] == "stroke" and piece["mode"] == "push"
    return segment, piece


@pytest.fixture(scope="module")
def frame(scene):
    """The push's contact frame in the world: n along the robot's forward axis (the query's push lane), t =
    z × n, z up; and the base pose."""
    base = base_pose(scene)
    n = np.array([base[0, 0], base[1, 0], 0.0])
    n /= np.linalg.norm(n)
    return n, np.cross([0.0, 0.0, 1.0], n), np.array([0.0, 0.0, 1.0]), base


def test_the_stroke_is_refined_in_the_push_mode(pushed, stroke, robot):
    segment, piece = stroke
    assert piece["to_mode"] == "push" and piece["status"] == "converged" and segment.status == "converged"
    assert piece["defect"] <= 1e-9 and piece["limit_excess"]["tau"] <= 1e-3
    assert set(segment.residuals) >= {"stroke/friction", "stroke/torque"}
    # stage 1 costs the stroke as free arm motion (the paper's plain DDP), stage 2 uses the push mode
    assert pushed.metadata["to_modes"] == {"stage1": resolve_to_modes(robot, 1), "stage2": resolve_to_modes(robot, 2)}
    assert pushed.metadata["to_modes"]["stage1"]["push"] == "free" and pushed.metadata["to_modes"]["stage2"]["push"] == "push"
    assert all(p["to_mode"] == "free" for p in pushed.segments[0].info["pieces"])
    assert pushed.continuity(atol=1e-9) == []


def test_contact_force_lies_in_the_friction_cone(stroke, frame):
    """λ (world wrench, per interval) in the contact frame: f_n ≥ 0 and |(f_t, f_z)| ≤ μ f_n (μ = 1, the
    gripper-box coefficient), to 1e-3 N (ADMM leaves the dynamics-consistent λ within its primal tolerance of
    the cone: observed 7e-7 N); the box is pushed (f_n about the table's μ m g = 2.9 N mid-stroke)."""
    segment, piece = stroke
    n, t, z, _ = frame
    force = segment.lam[:, :3]
    fn, ft, fz = force @ n, force @ t, force @ z
    mu = ContactConfig().gripper_friction
    assert fn.min() >= -1e-3
    assert (np.hypot(ft, fz) - mu * fn).max() <= 1e-3
    assert piece["friction_violation"] <= 1e-3 and piece["friction_residual"] is not None
    assert np.median(fn) >= 0.5 * ContactConfig().table_friction * 9.81 * box_body((0.18, 0.18, 0.2)).mass
    assert np.all(segment.lam[:, 3:] == 0.0)  # the contact point is the TCP: no torque about it


def test_torques_carry_the_pushed_box(stroke, frame, pin_model, pin_data):
    """τ = RNEA_arm(q, q̇, q̈) + J_pᵀ f (Pinocchio, base frame): the arm pushes with the recorded force, to the
    quadrature error of the interval-midpoint evaluation (`helpers.PUSH_TORQUE_TOLERANCE`, 0.1 N m;
    measured 0.04 N m here); without f the identity misses by the box's share (median over 1 N m)."""
    segment, _ = stroke
    with_force, without = push_torque_residuals(segment, range(segment.n_intervals), frame[3], pin_model, pin_data)
    assert with_force.max() <= PUSH_TORQUE_TOLERANCE
    assert np.median(without) >= 1.0


def test_the_box_is_recorded_from_the_box_state(scene, stroke, frame, pin_model, pin_data):
    """The pushed box starts where the belt has carried it, moves with the TCP (the sticking contact: its
    offset to the TCP changes by the Baumgarte drift only, observed 1.1 mm at dt 0.05), along the push
    direction (ends 0.15 mm aside, 1.7 mm at most during the stroke), and ends on the stroke's box target
    (the query's: over bin_0's release point; observed 0.7 mm)."""
    import pinocchio

    segment, piece = stroke
    n, t, _, base = frame
    box = segment.object_poses[BOX][:, :3]
    assert box.shape == (segment.n_intervals + 1, 3)
    start = next(b for b in scene.boxes if b.name == BOX).position
    belt = np.asarray(scene.belt.velocity)
    assert np.abs(box[0] - (np.asarray(start) + belt * segment.t[0])).max() <= 1e-9
    tcp = pin_model.getFrameId("wsg_tcp")
    positions = []
    for q in segment.q:
        pinocchio.framesForwardKinematics(pin_model, pin_data, q)
        positions.append((base @ pin_data.oMf[tcp].homogeneous)[:3, 3])
    offsets = box - np.array(positions)
    assert np.abs(offsets[:, :2] - offsets[0, :2]).max() <= 2e-3
    travel = box[-1] - box[0]
    assert travel @ n >= 0.15 and abs(travel @ t) <= 3e-3 and abs(travel[2]) <= 1e-12
    target = base @ np.array([*piece["contact"]["target"], 0.0, 1.0])
    assert np.linalg.norm(box[-1, :2] - target[:2]) <= 2e-3


def test_push_plan_round_trips_through_its_run_folder(pushed, tmp_path):
    from sydebo.records import load_plan, save_plan

    loaded = load_plan(save_plan(pushed, tmp_path / "run"))
    assert all(a.equals(b) for a, b in zip(loaded.segments, pushed.segments))
    assert loaded.segments[1].info["pieces"][0]["contact"] == pushed.segments[1].info["pieces"][0]["contact"]
    assert loaded.metadata["to_modes"] == pushed.metadata["to_modes"]
