"""Contact segments for the trajectory optimiser: hold, push and throw problems, and which cannot succeed.

`hold_problem`, `push_problem`, `throw_problem` turn the query's segments (arm start/goal states,
the box and its grasp or placement, the throw target) into `OCProblem` batches of the contact modes
(`.models`: arm + box + contact force lambda in the state). `diagnose` names the problems that cannot
succeed (box too heavy, throw target out of range, push target behind the box); `.solve.solve_contact`
gives those that status instead of a NaN. See docs/contact.md.
"""

from __future__ import annotations

import numpy as np
import torch

from ...kinematics import frame_pose
from ...robot import STANDARD_GRAVITY
from ...scenes import LARGE_BOX, RED_BLOCK
from ...spatial import matrix_to_quaternion
from ..problem import OCProblem
from .models import ContactConfig, HoldModel, PushModel, ThrowModel, gripper_point
from .modes import hold_weights, push_weights, throw_weights

BOX_TOO_HEAVY = "box_too_heavy"
TARGET_OUT_OF_RANGE = "throw_target_out_of_range"
TARGET_BEHIND_BOX = "push_target_behind_box"


def _rows(value, B, dtype, device, width=None) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(value, dtype=float), dtype=dtype, device=device)
    if width is not None and t.shape[-1] != width:
        raise ValueError(f"expected entries of size {width}, got shape {tuple(t.shape)}")
    t = t.reshape(-1, t.shape[-1] if t.ndim else 1)
    if t.shape[0] not in (1, B):
        raise ValueError(f"expected 1 or {B} rows, got {t.shape[0]}")
    return t.expand(B, t.shape[-1]).contiguous()


def _arm_states(robot, arm_x0, arm_x_goal):
    x0 = torch.as_tensor(arm_x0, dtype=robot.dtype, device=robot.device)
    x0 = x0[None] if x0.ndim == 1 else x0
    goal = torch.as_tensor(x0 if arm_x_goal is None else arm_x_goal, dtype=robot.dtype, device=robot.device)
    goal = goal[None] if goal.ndim == 1 else goal
    if x0.shape[-1] != robot.nx or goal.shape[-1] != robot.nx:
        raise ValueError(f"arm states must have {robot.nx} entries (q, qd), got {tuple(x0.shape)} and {tuple(goal.shape)}")
    B = max(x0.shape[0], goal.shape[0])
    return x0.expand(B, -1).contiguous(), goal.expand(B, -1).contiguous(), B


def _boxes(box, B):
    boxes = list(box) if isinstance(box, (list, tuple)) else [box]
    if len(boxes) not in (1, B):
        raise ValueError(f"give one box or {B}, got {len(boxes)}")
    return boxes


def _grasp_parameters(robot, boxes, B, grasp_position, grasp_rotation):
    dtype, device = robot.dtype, robot.device
    eye = np.eye(3).reshape(1, 9)
    return {"mass": _rows([[b.mass] for b in boxes], B, dtype, device),
            "inertia": _rows([b.inertia for b in boxes], B, dtype, device),
            "grasp_position": _rows(np.zeros(3) if grasp_position is None else grasp_position, B, dtype, device, 3),
            "grasp_rotation": _rows(eye if grasp_rotation is None else np.asarray(grasp_rotation, dtype=float).reshape(-1, 9),
                                    B, dtype, device, 9)}


def _held_state(model, arm_x):
    """Full hold/throw state of an arm state with the box exactly at its grasp and moving with it."""
    robot, n = model.robot, model.robot.nq
    params = model._flat_params(arm_x.shape[:1])
    q, qd = arm_x[:, :n], arm_x[:, n:]
    point, rotation, point_jacobian, angular_jacobian, _, _ = gripper_point(robot, q, qd, params["grasp_position"])
    box_rotation = rotation @ params["grasp_rotation"].reshape(-1, 3, 3)
    velocity = (point_jacobian @ qd[..., None])[..., 0]
    omega = (angular_jacobian @ qd[..., None])[..., 0]
    extra = torch.zeros(arm_x.shape[0], model.nx - model.physical_size, dtype=arm_x.dtype, device=arm_x.device)
    return torch.cat((arm_x, point, matrix_to_quaternion(box_rotation), velocity, omega, extra), -1)


def _with_contact_force(model, x):
    lam = model.layout()["lambda"]
    x = x.clone()
    x[:, lam] = model.contact_force(x, model.quasi_static_control(x))
    return x


def hold_problem(robot, arm_x0, arm_x_goal, N: int, dt, box=RED_BLOCK, grasp_position=None, grasp_rotation=None,
                 config: ContactConfig = ContactConfig(), **weights) -> OCProblem:
    """A batch of held-box segments (mode "hold"): arm states (q, qd) ``[B, 14]`` from start to goal.

    ``box``: a `sydebo.scenes.BoxBody` or one per problem; ``grasp_position`` ``[B or 1, 3]`` / ``grasp_rotation``
    ``[B or 1, 3, 3]``: the box centre and axes in the TCP frame (the query's ``HeldBox`` pose; default
    at the TCP, aligned). The box starts exactly at its grasp; x0's lambda is the contact force there
    under the quasi-static torque. ``weights``: Q, R, Qf, u_ref overrides (default: `hold_weights`).
    """
    x0, goal, B = _arm_states(robot, arm_x0, arm_x_goal)
    params = _grasp_parameters(robot, _boxes(box, B), B, grasp_position, grasp_rotation)
    model = HoldModel(robot, params, config)
    return _problem(robot, model, _with_contact_force(model, _held_state(model, x0)), _held_state(model, goal),
                    N, dt, "hold", hold_weights, weights, config)


def throw_problem(robot, arm_x0, target, N: int, dt, box=RED_BLOCK, grasp_position=None, grasp_rotation=None,
                  release_q=None, config: ContactConfig = ContactConfig(), **weights) -> OCProblem:
    """A batch of throw swings (mode "throw"): from arm state ``arm_x0`` the box is swung and released
    at the last knot; it should land on ``target`` ``[B, 3]`` (base frame; the landing is measured on
    the plane z = target z, the bin opening). ``release_q`` ``[B, 7]``: the nominal release pose (the
    query's ``ThrowRelease.q``), a weak running-cost reference; default the start pose.
    """
    x0, _, B = _arm_states(robot, arm_x0, None)
    target = _rows(target, B, robot.dtype, robot.device, 3)
    params = dict(_grasp_parameters(robot, _boxes(box, B), B, grasp_position, grasp_rotation), target_height=target[:, 2:])
    model = ThrowModel(robot, params, config)
    n = robot.nq
    q_ref = x0[:, :n] if release_q is None else _rows(release_q, B, robot.dtype, robot.device, n)
    start = _with_contact_force(model, _held_state(model, x0))
    goal = torch.zeros_like(start)
    goal[:, :n] = q_ref
    goal[:, model.layout()["landing"]] = target[:, :2]
    return _problem(robot, model, start, goal, N, dt, "throw", throw_weights, weights, config)


def push_problem(robot, arm_x0, box_position, box_target, N: int, dt, box=LARGE_BOX, arm_q_goal=None,
                 config: ContactConfig = ContactConfig(), direction=None, support_velocity=None, start_force=None,
                 **weights) -> OCProblem:
    """A batch of push strokes (mode "push"): the TCP starts at rest against the box's rear face and
    pushes the box (centre ``box_position`` ``[B, 2]``, base frame, at rest) to ``box_target`` ``[B, 2]``.

    The push direction is ``direction`` ``[B or 1, 2]`` (base frame, normalised here; default the TCP's
    approach axis, its x axis, projected on the table); the contact point and height are where the
    TCP is at the start. ``support_velocity`` ``[B or 1, 2]``: the velocity of what the box slides on
    (base frame; a conveyor belt), default 0. ``arm_q_goal`` ``[B, 7]``: the stroke's end pose (the
    query's), the goal's q (weighted only through a ``Qf`` override: `push_weights` put none on q);
    default the start pose. ``start_force`` ``[B or 1, 3]``: x0's lambda (n, t, z), which no interval
    precedes, so only the solvers' start value; default the force that holds the box still at x0 (zero
    on a static table; against a moving support it is the support's drag, which may lie outside the
    friction cone).
    """
    x0, _, B = _arm_states(robot, arm_x0, None)
    dtype, device, n = robot.dtype, robot.device, robot.nq
    box_position = _rows(box_position, B, dtype, device, 2)
    box_target = _rows(box_target, B, dtype, device, 2)
    pose = frame_pose(robot, x0[:, :n], robot.tcp_frame)
    heading = pose[:, :2, 0] if direction is None else _rows(direction, B, dtype, device, 2)
    params = {"mass": _rows([[b.mass] for b in _boxes(box, B)], B, dtype, device),
              "table_friction": _rows([[config.table_friction]], B, dtype, device),
              "pusher_offset": torch.zeros(B, 3, dtype=dtype, device=device),
              "contact_offset": pose[:, :2, 3] - box_position, "contact_height": pose[:, 2:3, 3],
              "push_direction": heading / heading.norm(dim=-1, keepdim=True).clamp_min(1e-12),
              "support_velocity": _rows(np.zeros(2) if support_velocity is None else support_velocity, B, dtype, device, 2)}
    model = PushModel(robot, params, config)
    layout = model.layout()
    start = torch.zeros(B, model.nx, dtype=dtype, device=device)
    start[:, :2 * n] = x0
    start[:, layout["box_position"]] = box_position
    if start_force is None:
        start = _with_contact_force(model, start)
    else:
        start[:, layout["lambda"]] = _rows(start_force, B, dtype, device, 3)
    goal = torch.zeros_like(start)
    goal[:, :n] = x0[:, :n] if arm_q_goal is None else _rows(arm_q_goal, B, dtype, device, n)
    goal[:, layout["box_position"]] = box_target
    return _problem(robot, model, start, goal, N, dt, "push", push_weights, weights, config)


def _problem(robot, model, x0, x_goal, N, dt, mode, default_weights, overrides, config):
    unknown = set(overrides) - {"Q", "R", "Qf", "u_ref"}
    if unknown:
        raise ValueError(f"unknown weight arguments {sorted(unknown)}; allowed: Q, R, Qf, u_ref")
    Q, R, Qf = default_weights(model, robot)
    return OCProblem(robot, x0, x_goal, N, dt, Q=overrides.get("Q", Q), R=overrides.get("R", R),
                     Qf=overrides.get("Qf", Qf), u_ref=overrides.get("u_ref"), integrator=config.integrator,
                     mode=mode, model=model, state_layout=model.layout(), control_layout={"tau": slice(0, robot.nu)})


# -- feasibility ---------------------------------------------------------------------------------


def _reach_bounds(robot, grasp_offset: torch.Tensor) -> torch.Tensor:
    """Upper bounds [B, n] on the distance from each joint's axis to the held box centre (triangle
    inequality over the link offsets, the TCP frame offset and the grasp offset)."""
    links = robot.joint_translation.norm(dim=-1)  # offset of joint i from joint i-1 (body i-1 frame)
    tcp = robot.frame(robot.tcp_frame)
    tail = tcp.translation.norm() + grasp_offset.norm(dim=-1)  # [B]
    outward = torch.flip(torch.cumsum(torch.flip(links[1:], (0,)), 0), (0,))  # sum_{j>i} |t_j|, i = 0..n-2
    outward = torch.cat((outward, outward.new_zeros(1)))
    return outward[None] + tail[:, None]


def throw_range_bound(robot, problem: OCProblem) -> torch.Tensor:
    """A necessary condition of a throw, ``[B]`` metres: the farthest horizontal distance from the base
    axis that any release within the velocity limits can reach on the target plane (release speed
    <= sum_i qd_max,i r_i, release height <= the base height + the arm's reach, then the optimal angle)."""
    params = problem.model.params
    limits = (robot.contact_limits or robot.planning_limits).qd_max
    radii = _reach_bounds(robot, params["grasp_position"].expand(problem.B, 3))
    speed = (radii * limits[None]).sum(-1)
    reach = radii[:, 0] + robot.joint_translation[0].norm()
    height = (reach - params["target_height"].expand(problem.B, 1)[:, 0]).clamp_min(0.0)
    flight = speed / STANDARD_GRAVITY * torch.sqrt(speed * speed + 2 * STANDARD_GRAVITY * height)
    return reach + flight


def diagnose(problem: OCProblem) -> tuple[str | None, ...]:
    """Per problem, why it cannot succeed (`BOX_TOO_HEAVY`, `TARGET_OUT_OF_RANGE`,
    `TARGET_BEHIND_BOX`), or None. Box too heavy: holding it still at the start or goal needs a
    torque beyond the robot's contact torque limits."""
    model, robot = problem.model, problem.robot
    reasons: list[str | None] = [None] * problem.B
    limits = robot.contact_limits or robot.planning_limits

    def flag(mask, reason):
        for b in mask.nonzero().flatten().tolist():
            reasons[b] = reasons[b] or reason

    if isinstance(model, HoldModel):
        n = robot.nq
        for state in (problem.x0, problem.x_goal):
            rest = state.clone()
            rest[:, n:2 * n] = 0.0
            if not isinstance(model, ThrowModel) or state is problem.x0:
                torque = model.quasi_static_control(_held_state(model, rest[:, :2 * n]))
                flag((torque.abs() > limits.tau_max).any(-1), BOX_TOO_HEAVY)
    if isinstance(model, ThrowModel):
        target = problem.x_goal[:, model.layout()["landing"]]
        flag(target.norm(dim=-1) > throw_range_bound(robot, problem), TARGET_OUT_OF_RANGE)
    if isinstance(model, PushModel):
        layout = model.layout()
        travel = problem.x_goal[:, layout["box_position"]] - problem.x0[:, layout["box_position"]]
        direction = model.params["push_direction"].expand(problem.B, 2)
        flag((travel * direction).sum(-1) <= 0, TARGET_BEHIND_BOX)
    return tuple(reasons)
