"""Bending a plan to meet a box that is not where the plan expects it: a fast correction of a grasp.

Given the approach to a grasp, the grasp and the action after it (three action segments), and the
world shift ``d`` of the box, the grasp's joint pose moves to q_g' = IK(TCP(q_g) translated by d),
seeded at q_g, and the joint trajectory is bent by ``w(t) (q_g' - q_g)``:

* w rises from 0 to 1 over the approach, from the correction's start to the start of its final
  descent (a quintic in time: zero velocity and acceleration at both ends), so the descent is the
  planned one, shifted;
* w stays 1 through the descent, the grasp and the first half of the next action's first piece (the
  lift: the box leaves its neighbours straight up);
* w falls back to 0 over the lift's second half, so what follows (a wind-up, a transit) is the plan's.

The torques follow the bent motion through the model each piece was planned with (the held box merged
into the arm where it was): tau' = RNEA(q', q̇', q̈ + ẅ Δq) with q̈ = FD(q, q̇, tau) the planned
acceleration, so the bent segments are as dynamically consistent as the plan's. Recorded box poses move
with the TCP. A bend that leaves the robot's limits, or whose IK fails, is refused (None): the executor
replans instead. The limits are the robot's own (the URDF's joint range, velocity and effort limits, and
the contact torque box while a box is held), not the planner's boxes: the plan rides the edges of those
(stage 2's velocity box is 1 rad/s on the shoulder joints, the URDF's 1.71 rad/s), so any bend of a
fast motion would leave them, while what the correction must respect is what the arm can do.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ..dynamics import forward_dynamics, rnea
from ..kinematics import frame_pose, inverse_kinematics
from ..robot import RobotModel, with_payload
from ..scenes import Scene
from ..spatial import yaw_pose
from ..trajectory import Segment

MIN_RAMP = 0.3  # s: the shortest time a bend may take to reach the new grasp pose
IK_ITERATIONS = 400  # IK's default 100 left the conveyor's box_2 side grasp, moved 9 cm along the belt, 6.4 mm short


def _quintic(s: np.ndarray):
    """Smooth step 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] with its first and second derivatives."""
    s = np.clip(s, 0.0, 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4, 60 * s - 180 * s**2 + 120 * s**3)


def _piece_ends(segment: Segment) -> list[int]:
    """The knot index where each piece of ``segment`` ends."""
    ends, knot = [], 0
    for piece in segment.info.get("pieces", []):
        knot += piece["N"]
        ends.append(knot)
    return ends


class Deformer:
    """Bends grasps (module docstring) for ``robot`` in ``scene`` (its base pose)."""

    def __init__(self, robot: RobotModel, scene: Scene):
        self.robot = robot
        self.base = yaw_pose(scene.robot.position, scene.robot.yaw)
        self.free_tau = robot.effort_limit.numpy()
        contact = robot.contact_limits.tau_max.numpy() if robot.contact_limits is not None else self.free_tau
        self.carrying_tau = np.minimum(self.free_tau, contact)

    def bend(self, segments, start: float, shift: np.ndarray) -> list[Segment] | None:
        """``segments``: (approach, grasp, next action); ``start``: the earliest time the bend may begin
        (s); ``shift``: the box's world displacement [3] (m). The bent segments, or None."""
        approach, grasp, after = segments
        descent = _piece_ends(approach)[-2] if len(approach.info.get("pieces", [])) > 1 else 0
        ramp_start = max(start, approach.t_start)
        ramp_end = float(approach.t[descent])
        ends = _piece_ends(after)
        lift_end, back_end = (ends[0] // 2, ends[0]) if ends and ends[0] >= 2 else (None, None)
        if ramp_end - ramp_start < MIN_RAMP or lift_end is None:
            return None
        dq = self._grasp_shift(approach.q[-1], shift)
        if dq is None:
            return None

        def weight(t: np.ndarray):
            up = _quintic((t - ramp_start) / (ramp_end - ramp_start))
            span = float(after.t[back_end] - after.t[lift_end])
            down = _quintic((t - float(after.t[lift_end])) / span)
            scale_up, scale_down = 1.0 / (ramp_end - ramp_start), 1.0 / span
            return (up[0] - down[0], up[1] * scale_up - down[1] * scale_down,
                    up[2] * scale_up**2 - down[2] * scale_down**2)

        bent = [self._bent(segment, weight, dq) for segment in segments]
        return None if any(b is None for b in bent) else bent

    def _grasp_shift(self, q_grasp: np.ndarray, shift: np.ndarray) -> np.ndarray | None:
        robot = self.robot
        q = torch.as_tensor(q_grasp, dtype=robot.dtype)
        pose = frame_pose(robot, q, robot.tcp_frame)
        target = pose.clone()
        target[:3, 3] += torch.as_tensor(self.base[:3, :3].T @ shift, dtype=robot.dtype)
        # the robot's own joint range (module docstring); the projected rule slides along a face of it
        # where the descent rule stalls short of the tolerance within its default iteration count
        result = inverse_kinematics(robot, target, robot.tcp_frame, q_seed=q, n_seeds=1, position_tolerance=1e-4,
                                    rotation_tolerance=1e-3, limits="urdf", step_rule="projected",
                                    max_iterations=IK_ITERATIONS)
        if not bool(result.success):
            return None
        return (result.q - q).numpy()

    def _models(self, segment: Segment) -> list[tuple[RobotModel, bool]]:
        """Per interval: the model it was planned with, and whether it carries a box."""
        out = []
        for piece in segment.info.get("pieces", []):
            spec = piece.get("payload")
            model = self.robot if not spec else with_payload(self.robot, spec["frame"], np.array(spec["pose"]),
                                                             spec["mass"], spec["inertia"])
            out += [(model, bool(spec))] * piece["N"]
        return out

    def _bent(self, segment: Segment, weight, dq: np.ndarray) -> Segment | None:
        w, w_dot, w_ddot = weight(segment.t)
        if not np.any(w) and not np.any(w_dot):
            return segment
        q = segment.q + w[:, None] * dq
        qd = segment.qd + w_dot[:, None] * dq
        tau = segment.tau.copy()
        models = self._models(segment)
        for model, carrying in {id(m): (m, c) for m, c in models}.values():
            rows = np.array([k for k, (m, _) in enumerate(models) if m is model])
            planned = forward_dynamics(model, *(torch.from_numpy(a[rows]) for a in (segment.q, segment.qd, segment.tau)))
            accel = planned + torch.from_numpy(w_ddot[rows, None] * dq)
            tau[rows] = rnea(model, torch.from_numpy(q[rows]), torch.from_numpy(qd[rows]), accel).numpy()
            if np.any(np.abs(tau[rows]) > (self.carrying_tau if carrying else self.free_tau)):
                return None
        robot = self.robot
        if np.any(np.abs(qd) > robot.velocity_limit.numpy()) or np.any(q < robot.q_lower.numpy()) \
                or np.any(q > robot.q_upper.numpy()):
            return None
        poses = dict(segment.object_poses)
        if poses:
            moved = self._tcp(q) @ np.linalg.inv(self._tcp(segment.q))
            for name, pose in poses.items():
                poses[name] = _moved_poses(pose, moved)
        return dataclasses.replace(segment, q=q, qd=qd, tau=tau, object_poses=poses)

    def _tcp(self, q: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.base @ frame_pose(self.robot, torch.from_numpy(q), self.robot.tcp_frame).numpy()


def _moved_poses(pose7: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Poses (position, quaternion w, x, y, z) [K, 7] carried by the world transforms [K, 4, 4]."""
    from ..spatial import matrix_to_quaternion, quaternion_to_matrix

    matrices = np.tile(np.eye(4), (pose7.shape[0], 1, 1))
    matrices[:, :3, :3] = quaternion_to_matrix(torch.from_numpy(pose7[:, 3:])).numpy()
    matrices[:, :3, 3] = pose7[:, :3]
    moved = transform @ matrices
    quaternion = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(moved[:, :3, :3]))).numpy()
    return np.concatenate([moved[:, :3, 3], quaternion], 1)
