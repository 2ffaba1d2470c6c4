"""Forward kinematics, frame Jacobians and batched inverse kinematics.

Poses are homogeneous transforms ``[..., 4, 4]`` of a frame in the robot's base frame. Frame
Jacobians are ``[..., 6, n]`` with rows (linear; angular), the convention of Pinocchio's frame
Jacobians: ``reference="world"`` gives the velocity of the frame's origin and its angular velocity
in base axes (Pinocchio's LOCAL_WORLD_ALIGNED), ``reference="local"`` the same twist in the frame's
own axes (Pinocchio's LOCAL).
"""

from __future__ import annotations

import dataclasses
import math

import torch

from .dynamics import check_vector
from .errors import SydeboError
from .robot import RobotModel
from .spatial import angle_of_rotation, constants, rotation_log


def _rot_z(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack((torch.stack((c, -s, zero), -1), torch.stack((s, c, zero), -1),
                        torch.stack((zero, zero, one), -1)), -2)


def body_poses(robot: RobotModel, q) -> tuple[torch.Tensor, torch.Tensor]:
    """Base-frame rotation [..., n, 3, 3] and position [..., n, 3] of every body's URDF frame."""
    q = check_vector(robot, "q", q, robot.nq)
    k = constants(robot)
    joint_rot = _rot_z(q)
    rotations, positions = [], []
    for i, parent in enumerate(k.parents):
        local_rot = k.rotation[i] @ joint_rot[..., i, :, :]
        if parent < 0:
            rotations.append(local_rot)
            positions.append(k.translation[i].expand(*q.shape[:-1], 3))
        else:
            rotations.append(rotations[parent] @ local_rot)
            positions.append(positions[parent] + (rotations[parent] @ k.translation[i][:, None])[..., 0])
    aligned = torch.stack(rotations, -3)
    # aligned frame axes = URDF body axes @ align, so URDF body rotation = aligned @ align^T
    return aligned @ k.align.transpose(-1, -2), torch.stack(positions, -2)


def _frame_rotation_position(robot: RobotModel, q, frame: str):
    spec = robot.frame(frame)
    if spec.body < 0:
        batch = check_vector(robot, "q", q, robot.nq).shape[:-1]
        return spec.rotation.expand(*batch, 3, 3), spec.translation.expand(*batch, 3), None, None
    rotations, positions = body_poses(robot, q)
    body_rot, body_pos = rotations[..., spec.body, :, :], positions[..., spec.body, :]
    rotation = body_rot @ spec.rotation
    position = body_pos + (body_rot @ spec.translation[:, None])[..., 0]
    return rotation, position, rotations, positions


def frame_pose(robot: RobotModel, q, frame: str) -> torch.Tensor:
    """Pose of a named frame in the base frame, [..., n] -> [..., 4, 4]."""
    rotation, position, _, _ = _frame_rotation_position(robot, q, frame)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=robot.dtype, device=robot.device)
    top = torch.cat((rotation, position[..., None]), -1)
    return torch.cat((top, bottom.expand(*top.shape[:-2], 1, 4)), -2)


def frame_jacobian(robot: RobotModel, q, frame: str, reference: str = "world") -> torch.Tensor:
    """Frame Jacobian [..., 6, n], rows (linear; angular); see the module docstring for ``reference``."""
    if reference not in ("world", "local"):
        raise ValueError(f"reference must be 'world' or 'local', got {reference!r}")
    rotation, position, rotations, positions = _frame_rotation_position(robot, q, frame)
    spec = robot.frame(frame)
    batch = rotation.shape[:-2]
    jac = torch.zeros(*batch, 6, robot.nq, dtype=robot.dtype, device=robot.device)
    if spec.body < 0:
        return jac
    k = constants(robot)
    axes = (rotations @ (k.align[:, :, 2:3]))[..., 0]  # joint axes in the base frame [..., n, 3]
    columns = []
    for j in range(robot.nq):
        if j in k.ancestors[spec.body]:
            z = axes[..., j, :]
            columns.append(torch.cat((torch.linalg.cross(z, position - positions[..., j, :]), z), -1))
        else:
            columns.append(torch.zeros(*batch, 6, dtype=robot.dtype, device=robot.device))
    jac = torch.stack(columns, -1)
    if reference == "local":
        rt = rotation.transpose(-1, -2)
        jac = torch.cat((rt @ jac[..., :3, :], rt @ jac[..., 3:, :]), -2)
    return jac


def pose_error(current: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(position error [...] in metres, rotation error [...] in radians) between [..., 4, 4] poses."""
    position = (target[..., :3, 3] - current[..., :3, 3]).norm(dim=-1)
    rotation = angle_of_rotation(target[..., :3, :3] @ current[..., :3, :3].transpose(-1, -2))
    return position, rotation


@dataclasses.dataclass
class IKResult:
    """Batched IK outcome. ``q`` is the best joint vector found for each target, ``success`` whether
    it meets both tolerances; failures keep their best ``q`` and report their residual."""

    q: torch.Tensor  # [..., n]
    success: torch.Tensor  # [...] bool
    position_error: torch.Tensor  # [...] metres
    rotation_error: torch.Tensor  # [...] radians
    iterations: int


STALL_WINDOW = 10  # IK iterations between progress checks
STEP_RULES = ("descent", "projected")


class IKInputError(SydeboError):
    """Malformed IK request (target shape, seeds, tolerances)."""


def inverse_kinematics(
    robot: RobotModel,
    target: torch.Tensor,
    frame: str = "iiwa_link_ee",
    q_seed: torch.Tensor | None = None,
    n_seeds: int = 8,
    position_tolerance: float = 5e-3,
    rotation_tolerance: float = 0.05,
    orientation: bool = True,
    max_iterations: int = 100,
    limits: str = "planning",
    seed: int = 0,
    step_rule: str = "descent",
) -> IKResult:
    """Solve frame pose = target for a batch of targets [..., 4, 4] under joint limits.

    Damped least squares on the 6-D error e (position, so(3) log of the rotation error), run for
    every target from ``n_seeds`` starts at once: ``q_seed`` (when given, broadcast to the targets)
    and uniform random joint vectors within the limits from a generator seeded with ``seed``. Each
    step is projected onto the joint box: ``limits="planning"`` (the optimiser's box,
    ``robot.planning_limits.q_max``) or ``"urdf"``. ``step_rule``: ``"descent"`` (Levenberg-Marquardt:
    a projected step is taken only when it lowers ‖e‖, the damping per start halved after a taken
    step and quadrupled after a refused one) or ``"projected"`` (every projected step is taken, the
    damping 1e-9 + 0.1 ‖e‖²: a start pressed against a face of the box slides along it instead of
    stopping there). Among the starts that meet the tolerances the one closest to ``q_seed`` (or
    with the smallest error) is returned. ``orientation=False`` solves for the position alone.
    """
    if target.shape[-2:] != (4, 4):
        raise IKInputError(f"target must have shape [..., 4, 4], got {list(target.shape)}")
    if target.dtype != robot.dtype or target.device != robot.device:
        raise IKInputError(f"target must be {robot.dtype} on {robot.device}, got {target.dtype} on {target.device}")
    if not bool(torch.isfinite(target).all()):
        raise IKInputError("target contains NaN or infinite entries")
    if n_seeds < 1 or position_tolerance <= 0 or rotation_tolerance <= 0 or max_iterations < 1:
        raise IKInputError("n_seeds and max_iterations must be >= 1 and tolerances positive")
    if limits == "planning":
        upper = robot.planning_limits.q_max
        lower = -upper
    elif limits == "urdf":
        lower, upper = robot.q_lower, robot.q_upper
    else:
        raise IKInputError(f"limits must be 'planning' or 'urdf', got {limits!r}")
    if step_rule not in STEP_RULES:
        raise IKInputError(f"step_rule must be one of {list(STEP_RULES)}, got {step_rule!r}")
    descent = step_rule == "descent"
    robot.frame(frame)  # unknown frame -> KeyError naming the known ones
    batch = target.shape[:-2]
    n = robot.nq
    generator = torch.Generator(device="cpu").manual_seed(seed)
    finite_lower = torch.where(torch.isfinite(lower), lower, torch.full_like(lower, -math.pi))
    finite_upper = torch.where(torch.isfinite(upper), upper, torch.full_like(upper, math.pi))
    random = torch.rand(n_seeds, *batch, n, generator=generator, dtype=robot.dtype).to(robot.device)
    starts = finite_lower + random * (finite_upper - finite_lower)
    if q_seed is not None:
        q_seed = check_vector(robot, "q_seed", q_seed, n).expand(*batch, n)
        starts[0] = torch.clamp(q_seed, lower, upper)
    q = starts  # [S, ..., n]
    goal = target.expand(n_seeds, *batch, 4, 4)
    rows = 6 if orientation else 3
    damping = torch.full((n_seeds, *batch), 1e-2, dtype=robot.dtype, device=robot.device)
    eye = torch.eye(rows, dtype=robot.dtype, device=robot.device)

    def error_of(q):
        pose = frame_pose(robot, q, frame)
        err = goal[..., :3, 3] - pose[..., :3, 3]
        if orientation:
            err = torch.cat((err, rotation_log(goal[..., :3, :3] @ pose[..., :3, :3].transpose(-1, -2))), -1)
        return err, pose

    err, pose = error_of(q)
    iterations = 0
    stalled = torch.zeros_like(damping, dtype=torch.bool)
    snapshot = err.norm(dim=-1)
    for iterations in range(1, max_iterations + 1):
        pos_err, rot_err = pose_error(pose, goal)
        # Polish to a tenth of the tolerance so that returned solutions are not on its edge.
        done = (pos_err <= 0.1 * position_tolerance) & ((rot_err <= 0.1 * rotation_tolerance) | (not orientation))
        if iterations % STALL_WINDOW == 0:
            # A start that gained less than 1 % over the window is stuck (e.g. an unreachable target).
            residual = err.norm(dim=-1)
            stalled = residual > 0.99 * snapshot
            snapshot = residual
        finished = done.any(0) | (stalled | done).all(0)
        if q_seed is not None:
            # The seed's own start usually converges to the nearby solution: let it finish (or stall)
            # before a random start that converged first is taken.
            finished = finished & (done[0] | stalled[0])
        if bool(finished.all()):
            break
        if not descent:
            damping = 1e-9 + 0.1 * err.square().sum(-1)
        jac = frame_jacobian(robot, q, frame)[..., :rows, :]
        jjt = jac @ jac.transpose(-1, -2) + damping[..., None, None] * eye
        step = (jac.transpose(-1, -2) @ torch.linalg.solve(jjt, err[..., None]))[..., 0]
        candidate = torch.clamp(q + step, lower, upper)
        new_err, new_pose = error_of(candidate)
        taken = ~done & ((new_err.norm(dim=-1) < err.norm(dim=-1)) if descent else True)
        q = torch.where(taken[..., None], candidate, q)
        err = torch.where(taken[..., None], new_err, err)
        pose = torch.where(taken[..., None, None], new_pose, pose)
        if descent:
            damping = torch.where(taken, damping * 0.5, damping * 4.0).clamp(1e-6, 1e3)
    pos_err, rot_err = pose_error(pose, goal)
    ok = (pos_err <= position_tolerance) & ((rot_err <= rotation_tolerance) | (not orientation))
    # Rank starts: successes first, then by distance to the seed (or by error when no seed is given).
    if q_seed is not None:
        preference = (q - q_seed).norm(dim=-1)
    else:
        preference = pos_err + rot_err * (1.0 if orientation else 0.0)
    score = torch.where(ok, preference, preference + 1e6 + pos_err * 1e3 + rot_err)
    best = score.argmin(0)
    pick = lambda t: torch.take_along_dim(t, best[None, ..., None] if t.ndim > best.ndim + 1 else best[None], 0)[0]  # noqa: E731
    rot_best = pick(rot_err)
    return IKResult(q=pick(q), success=pick(ok), position_error=pick(pos_err),
                    rotation_error=rot_best if orientation else torch.zeros_like(rot_best), iterations=iterations)
