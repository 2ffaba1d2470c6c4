"""The throw's release, once IK has solved the release pose: the release joint velocity, and the wind-up
and follow-through placed in joint space around it (docs/query.md, "Throw").

``query`` below is the `GeometricQuery` whose robot, base pose and config apply.
"""

from __future__ import annotations

import numpy as np
import torch

from sydebo.ballistics import fall_time
from sydebo.kinematics import frame_jacobian
from sydebo.robot import STANDARD_GRAVITY

from .draft import Draft, timed_step
from .geometry import ballistic_launch, min_max_solution


def throw_releases(query, drafts: list[Draft]) -> None:
    """Each throw's release joint velocity and its wind-up and follow-through in joint space.

    The release velocity is the qd of least *largest* limit-scaled speed, min_qd max_j |qd_j| / qd_max,j
    subject to J_box qd = v_launch (a linear programme): the velocity box bounds each joint
    separately, so this is the release the limits allow most easily. A release above
    ``throw.max_speed_ratio`` of the limits is pruned. The swing accelerates uniformly from rest at
    the wind-up, q_w = q_r - qd_r T_swing / 2, and the follow-through decelerates uniformly to rest at
    q_s = q_r + qd_r T_follow / 2; both must lie inside the joint box. The clearance check then covers
    lift -> wind-up, the swing (with the held box) and the follow-through (`sydebo.query.clearance`)."""
    if not drafts:
        return
    q = torch.stack([d.steps[d.throw.swing].q for d in drafts])
    jacobian = frame_jacobian(query.robot, q, query.robot.tcp_frame).detach().cpu().numpy()  # base axes
    tcp = query.tcp_pose(q)
    limits = query.robot.planning_limits
    qd_max, q_max = limits.qd_max.detach().cpu().numpy(), limits.q_max.detach().cpu().numpy()
    for draft, jac, pose in zip(drafts, jacobian, tcp):
        qd = _release_velocity(query, draft, jac, pose, qd_max)
        if qd is None:
            continue
        _place_around_release(query, draft, qd, q_max)
        if draft.failure is None:
            draft.throw.qd = torch.as_tensor(qd, dtype=query.robot.dtype, device=query.robot.device)
            _wait_for_landing(query, draft)


def _release_velocity(query, draft: Draft, jac: np.ndarray, pose: np.ndarray, qd_max: np.ndarray) -> np.ndarray | None:
    """The release joint velocity [n] that launches the box from the reached release ``pose`` (TCP, world;
    ``jac`` [6, n] its Jacobian in base axes), and the launch in ``draft.throw``; None when the draft fails."""
    config, throw = query.config.throw, draft.throw
    # Launch from where the IK solution holds the box (within the IK tolerance of the nominal pose).
    position = (pose @ throw.grasp)[:3, 3]
    launch = ballistic_launch(position, throw.target, config.launch_angle, STANDARD_GRAVITY)
    if launch is None:
        draft.fail(f"{draft.action.place}'s opening lies above the launch line from the reached release point")
        return None
    throw.tcp_pose, throw.position, throw.velocity, throw.flight_time = pose, position, launch[0], launch[1]
    lever = query.base_inverse[:3, :3] @ (position - pose[:3, 3])
    box_jacobian = jac[:3] - np.cross(lever, jac[3:].T).T  # v_box = v_tcp + w x r = (J_v - [r]x J_w) qd
    scaled = min_max_solution(box_jacobian * qd_max, query.base_inverse[:3, :3] @ launch[0])
    if scaled is None:
        draft.fail("no joint velocity at the release point gives the box its launch velocity (singular arm)")
        return None
    throw.speed_ratio = ratio = float(np.abs(scaled).max())
    if ratio > config.max_speed_ratio:
        draft.fail(f"the throw into {draft.action.place} needs {ratio:.2f}x the joint velocity limits at the "
                   f"release (at most {config.max_speed_ratio:.2f}x allowed): launch speed "
                   f"{np.linalg.norm(launch[0]):.2f} m/s")
        return None
    return qd_max * scaled


def _place_around_release(query, draft: Draft, qd: np.ndarray, q_max: np.ndarray) -> None:
    """Set the wind-up and follow-through goals from the release state (uniform acceleration over the swing,
    uniform deceleration after it); the draft fails if either leaves the joint box."""
    swing_index = draft.throw.swing
    windup, swing, follow = draft.steps[swing_index - 1], draft.steps[swing_index], draft.steps[swing_index + 1]
    q_release = swing.q.detach().cpu().numpy()
    for step, q_step in ((windup, q_release - qd * swing.duration / 2), (follow, q_release + qd * follow.duration / 2)):
        outside = np.flatnonzero(np.abs(q_step) > q_max)
        if outside.size:
            j = int(outside[0])
            draft.fail(f"the throw's {step.name} would put joint {j + 1} at {q_step[j]:.3f} rad, outside its "
                       f"limit {q_max[j]:.2f} rad")
            return
        step.q = torch.as_tensor(q_step, dtype=query.robot.dtype, device=query.robot.device)
        step.target = query.tcp_pose(step.q)  # the pose it reaches, as for IK waypoints


def _wait_for_landing(query, draft: Draft) -> None:
    """The action ends when the box rests in the bin: the arm waits (still) for the rest of the flight."""
    throw = draft.throw
    follow = draft.steps[throw.swing + 1]
    landing = fall_time(float(throw.velocity[2]), float(throw.position[2] - throw.rest_z), STANDARD_GRAVITY)
    if landing > follow.duration:
        draft.steps.append(timed_step(query.config.timing, "landing", landing - follow.duration, "free",
                                      follow.gripper_width, wait=True))
