"""Forward kinematics and Jacobians against Pinocchio; batched IK success and failure reporting, for
each step rule."""

import dataclasses

import numpy as np
import pytest
import torch

from sydebo import kinematics

pinocchio = pytest.importorskip("pinocchio")

FRAMES = ("iiwa_link_ee", "wsg_tcp", "wsg_fingertip_left", "wsg_fingertip_right", "iiwa_link_4", "iiwa_link_0")


@pytest.mark.parametrize("frame", FRAMES)
def test_frame_pose_and_jacobians_match_pinocchio(robot, pin_model, pin_data, random_states, frame):
    q = random_states[0]
    pose = kinematics.frame_pose(robot, q, frame)
    world = kinematics.frame_jacobian(robot, q, frame)
    local = kinematics.frame_jacobian(robot, q, frame, reference="local")
    frame_id = pin_model.getFrameId(frame)
    worst_pose = worst_jac = 0.0
    for k in range(len(q)):
        qk = q[k].numpy()
        pinocchio.framesForwardKinematics(pin_model, pin_data, qk)
        pinocchio.computeJointJacobians(pin_model, pin_data, qk)
        worst_pose = max(worst_pose, np.abs(pin_data.oMf[frame_id].homogeneous - pose[k].numpy()).max())
        for reference, ours in ((pinocchio.LOCAL_WORLD_ALIGNED, world), (pinocchio.LOCAL, local)):
            expected = pinocchio.getFrameJacobian(pin_model, pin_data, frame_id, reference)
            worst_jac = max(worst_jac, np.abs(expected - ours[k].numpy()).max())
    assert worst_pose <= 1e-10
    assert worst_jac <= 1e-10


@pytest.mark.parametrize("step_rule", kinematics.STEP_RULES)
def test_ik_solves_random_reachable_poses(robot, step_rule):
    generator = torch.Generator().manual_seed(42)
    q_true = (2 * torch.rand(200, 7, generator=generator, dtype=torch.float64) - 1) * robot.planning_limits.q_max * 0.95
    target = kinematics.frame_pose(robot, q_true, "iiwa_link_ee")
    result = kinematics.inverse_kinematics(robot, target, seed=3, step_rule=step_rule)
    assert result.success.float().mean().item() >= 0.99
    # Every reported success really is inside the tolerance (checked by independent FK) and inside the box.
    reached = kinematics.frame_pose(robot, result.q, "iiwa_link_ee")
    position, rotation = kinematics.pose_error(reached, target)
    ok = result.success
    assert bool((position[ok] <= 5e-3).all()) and bool((rotation[ok] <= 0.05).all())
    assert bool((result.q.abs() <= robot.planning_limits.q_max + 1e-12).all())
    torch.testing.assert_close(result.position_error, position)


@pytest.mark.parametrize("step_rule", kinematics.STEP_RULES)
def test_ik_prefers_the_solution_near_the_seed(robot, step_rule):
    q_true = torch.tensor([0.3, 0.5, -0.2, -1.2, 0.4, 0.9, 0.1], dtype=torch.float64)
    target = kinematics.frame_pose(robot, q_true, "wsg_tcp")
    result = kinematics.inverse_kinematics(robot, target, frame="wsg_tcp", q_seed=q_true + 0.05, step_rule=step_rule)
    assert bool(result.success)
    assert (result.q - q_true).norm().item() < 0.2


@pytest.mark.parametrize("step_rule", kinematics.STEP_RULES)
def test_ik_failures_are_flagged_with_their_residual(robot, step_rule):
    reachable = kinematics.frame_pose(robot, torch.zeros(7, dtype=torch.float64), "iiwa_link_ee")
    far = reachable.clone()
    far[:3, 3] = torch.tensor([2.5, 0.0, 0.5], dtype=torch.float64)  # 2.5 m away: out of reach (about 0.8 m)
    result = kinematics.inverse_kinematics(robot, torch.stack([reachable, far]), max_iterations=200, step_rule=step_rule)
    assert result.success.tolist() == [True, False]
    assert result.iterations < 200  # the stuck starts are detected, not iterated to the cap
    assert result.position_error[1].item() > 1.0
    reached = kinematics.frame_pose(robot, result.q[1], "iiwa_link_ee")
    assert kinematics.pose_error(reached, far)[0].item() == pytest.approx(result.position_error[1].item())


@pytest.mark.parametrize("step_rule", kinematics.STEP_RULES)
def test_position_only_ik(robot, step_rule):
    q_true = torch.tensor([-0.4, 0.7, 0.0, -1.0, 0.0, 0.6, 0.0], dtype=torch.float64)
    target = kinematics.frame_pose(robot, q_true, "wsg_tcp")
    target[:3, :3] = torch.eye(3, dtype=torch.float64)  # orientation ignored
    result = kinematics.inverse_kinematics(robot, target, frame="wsg_tcp", orientation=False, step_rule=step_rule)
    assert bool(result.success) and result.position_error.item() <= 5e-3


def test_projected_steps_slide_along_the_joint_box(robot):
    """From the seed alone (32 reachable TCP targets, random seeds, the query's box: planning limits less
    0.05 rad), "projected" solves more targets than "descent" (22 against 18), and each target that only
    "projected" solves (7; 3 go the other way) has "descent"'s answer on a face of the box."""
    q_max = robot.planning_limits.q_max - 0.05
    ik_robot = dataclasses.replace(robot, planning_limits=dataclasses.replace(robot.planning_limits, q_max=q_max))
    generator = torch.Generator().manual_seed(3)
    q_true, q_seed = (2 * torch.rand(2, 32, 7, generator=generator, dtype=torch.float64) - 1) * q_max
    target = kinematics.frame_pose(robot, q_true, "wsg_tcp")
    descent, projected = (kinematics.inverse_kinematics(ik_robot, target, frame="wsg_tcp", q_seed=q_seed, n_seeds=1,
                                                        max_iterations=200, step_rule=rule)
                          for rule in kinematics.STEP_RULES)
    assert int(projected.success.sum()) >= int(descent.success.sum()) + 2
    on_face = ((descent.q.abs() - q_max).abs() <= 1e-9).any(-1)
    gained = projected.success & ~descent.success
    assert int(gained.sum()) >= 4 and bool(on_face[gained].all())
    reached = kinematics.frame_pose(robot, projected.q, "wsg_tcp")
    assert bool((kinematics.pose_error(reached, target)[0][projected.success] <= 5e-3).all())


def test_bad_ik_input(robot):
    pose = torch.eye(4, dtype=torch.float64)
    with pytest.raises(kinematics.IKInputError, match=r"\[\.\.\., 4, 4\]"):
        kinematics.inverse_kinematics(robot, pose[:3])
    with pytest.raises(kinematics.IKInputError, match="NaN"):
        kinematics.inverse_kinematics(robot, pose * float("nan"))
    with pytest.raises(KeyError, match="no frame 'hand'"):
        kinematics.inverse_kinematics(robot, pose, frame="hand")
    with pytest.raises(kinematics.IKInputError, match=r"step_rule must be one of \['descent', 'projected'\]"):
        kinematics.inverse_kinematics(robot, pose, step_rule="newton")
    with pytest.raises(KeyError, match="no frame 'hand'"):
        kinematics.frame_pose(robot, torch.zeros(7, dtype=torch.float64), "hand")
