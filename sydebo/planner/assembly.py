"""Assembly: an edge's optimised pieces joined into one `sydebo.trajectory.Segment` per action, with the
poses of the boxes it moves and the gripper's wrench on the box it holds or pushes (λ).

Boxes: the box in the gripper during the action (held after it, or before it for a release) is recorded
at every knot, its pose = TCP(q_k) ∘ grasp (the query's grasp transform), so a placed box is recorded
where the refined trajectory left it, not at the query's nominal slot. During a grasp it stands at its
pose when the fingers have closed, during a release at its pose when they open (the arm is not exactly
still in those stationary segments: ~1 mm); a thrown box flies ballistically after the release
(`sydebo.ballistics`); a pushed box is the push mode's box state (stage 2; in a stage-1 plan it keeps
its pose relative to the TCP from the stroke's start).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..ballistics import flight_position
from ..dynamics import forward_dynamics, rnea
from ..kinematics import frame_jacobian
from ..query import GeometricQuery
from ..robot import STANDARD_GRAVITY
from ..spatial import least_squares, matrix_to_quaternion
from ..trajectory import Segment
from .config import CARRYING
from .results import EdgeSolution, PushContact, SegmentSolution


def solution_segments(solution, subtask: int, gripper_start: float, query: GeometricQuery) -> tuple[list[Segment], float]:
    """A subtask's solution (`sydebo.search.Solution`) as the plan's segments, one per action (`action_segment`),
    and the finger opening after it; ``gripper_start``: the opening when it begins."""
    segments, gripper = [], gripper_start
    for parent, node, edge in zip(solution.path[:-1], solution.path[1:], solution.payloads):
        segments.append(action_segment(edge, parent.world[0], gripper, subtask, node.discrete_cost, query))
        gripper = edge.segments[-1].segment.gripper_width
    return segments, gripper


def action_segment(edge: EdgeSolution, parent_world, gripper_start: float, subtask: int, discrete_cost: float,
                   query: GeometricQuery) -> Segment:
    """The optimised pieces of one action joined into one `Segment` (shared boundary knots once), with the
    boxes it moves (``object_poses``, module docstring) and the contact wrench per interval (``lam``,
    `wrenches`). ``parent_world``: the world before the action; ``gripper_start``: the finger opening
    when it begins (the command moves linearly to each piece's opening over the piece)."""
    t, x, u, gripper, residuals, pieces, lam = [], [], [], [], {}, [], []
    width = gripper_start
    for i, piece in enumerate(edge.segments):
        s = piece.segment
        first = 0 if i == 0 else 1
        t.append(s.t_start + np.arange(s.N + 1)[first:] * s.dt)
        x.append(piece.x.detach().cpu().numpy()[first:])
        u.append(piece.u.detach().cpu().numpy())
        lam.append(wrenches(piece, query))
        gripper.append(np.linspace(width, s.gripper_width, s.N + 1)[first:])
        width = s.gripper_width
        residuals.update({f"{s.name}/{block}": history for block, history in piece.residuals.items()})
        pieces.append(piece_record(piece))
    x = np.concatenate(x)
    statuses = {p["status"] for p in pieces}
    request = edge.request
    carrying = any(p.segment.interaction in CARRYING for p in edge.segments)
    nq = x.shape[1] // 2
    boxes = moved_boxes(edge, parent_world, x, t, query)
    object_poses = {}
    for name, box in boxes.items():
        quaternion = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(box[:, :3, :3]))).numpy()
        object_poses[name] = np.concatenate((box[:, :3, 3], quaternion), 1)
    return Segment(action=request.action.name, t=np.concatenate(t), q=x[:, :nq], qd=x[:, nq:], tau=np.concatenate(u),
                   lam=np.concatenate(lam), gripper=np.concatenate(gripper),
                   held_object=request.action.box if carrying else None, object_poses=object_poses,
                   cost=edge.cost, status="converged" if statuses == {"converged"} else ",".join(sorted(statuses)),
                   residuals=residuals,
                   info={"subtask": subtask, "stage": edge.stage, "discrete_cost": discrete_cost, "wait": request.wait,
                         "pieces": pieces})


def piece_record(piece: SegmentSolution) -> dict[str, Any]:
    """A piece as the JSON entry of its action's ``info["pieces"]`` (``mode``: the query interaction)."""
    s = piece.segment
    record = {"name": s.name, "mode": s.interaction, "to_mode": piece.to_mode, "N": s.N, "dt": s.dt,
              "checked": s.checked, "status": piece.status, "cost": piece.cost, "defect": piece.defect,
              "admm_iterations": piece.admm_iterations, "warm_start": piece.warm_start,
              "payload": None if piece.payload is None else dict(piece.payload.spec),
              "limit_excess": dict(piece.limit_excess),
              "clearance": None if piece.clearance is None else dict(piece.clearance)}
    if piece.contact is not None:
        friction = piece.residuals.get("friction")
        record.update(contact=dict(piece.contact.spec), friction_violation=piece.contact.friction_violation,
                      friction_residual=None if friction is None or not len(friction) else float(friction[-1]))
    return record


def moved_boxes(edge: EdgeSolution, parent_world, x: np.ndarray, t: list, query: GeometricQuery
                ) -> dict[str, np.ndarray]:
    """World poses ``[K, 4, 4]`` at the action's knots of the boxes it moves (module docstring)."""
    request = edge.request
    nq = x.shape[1] // 2
    tcp = query.tcp_pose(torch.from_numpy(x[:, :nq]))
    held_before, held_after = parent_world.held, request.world.held
    held = held_after or held_before
    if held is not None:
        box = tcp @ held.grasp
        if held_before is None:  # a grasp: the box stands still until the fingers have closed
            box = np.broadcast_to(box[-1], box.shape)
        elif request.throw is not None:  # carried to the release, then ballistic
            box = thrown(box, x, t, edge, held, request.world.boxes[held.name].pose[2, 3], query.tcp_pose)
        elif held_after is None:  # a release: the box stays where the hand put it down
            box = np.broadcast_to(box[0], box.shape)
        return {held.name: box}
    if request.action.verb != "push":
        return {}
    name = request.action.box
    start = parent_world.box_pose(name, edge.segments[0].segment.t_start)
    pushed = [i for i, p in enumerate(edge.segments) if p.contact is not None]
    if not pushed:  # stage 1: the box keeps its pose to the TCP
        return {name: tcp @ (np.linalg.inv(tcp[0]) @ start)}
    box = np.broadcast_to(start, tcp.shape).copy()  # stage 2: the push mode's box, at rest before and after
    knot = sum(p.segment.N for p in edge.segments[:pushed[0]])
    for i in pushed:
        contact, N = edge.segments[i].contact, edge.segments[i].segment.N
        box[knot:knot + N + 1] = pushed_box_poses(contact, start, query)
        box[knot + N + 1:] = box[knot + N]
        knot += N
    return {name: box}


def pushed_box_poses(contact: PushContact, start: np.ndarray, query: GeometricQuery) -> np.ndarray:
    """World poses ``[N+1, 4, 4]`` of a pushed box from the push mode's box state (base-frame centre xy at
    the stroke's box height; the yaw stays as at ``start``, its world pose when the stroke begins)."""
    position = contact.box_position.detach().cpu().numpy()
    local = np.broadcast_to(query.base_inverse @ start, (position.shape[0], 4, 4)).copy()
    local[:, :2, 3] = position
    local[:, 2, 3] = contact.box_height
    return query.base @ local


def wrenches(piece: SegmentSolution, query: GeometricQuery) -> np.ndarray:
    """λ of a piece, ``[N, 6]`` per interval: the wrench (force N; torque N m, about the TCP, world axes)
    the gripper applies to the box it holds or pushes; zeros where the optimiser had no contact (free
    pieces, and every stage-1 piece: stage 1 is arm-only).

    Carrying (the box merged into the arm, `sydebo.robot.with_payload`): the torques beyond the bare arm's
    inverse dynamics at the same motion, Δτ = τ − RNEA_arm(q, q̇, q̈) with q̈ the loaded arm's forward
    dynamics, are Jᵀ λ for the TCP Jacobian J (6 × 7, full rank away from singularities): λ = (Jᵀ)⁺ Δτ,
    exactly the box's m (a − g) and its torque (`sydebo.spatial.least_squares`: the same bits in every
    run). Pushing (stage 2 in the push mode): the model's contact
    force of each interval (x_{k+1}'s λ, in the contact frame n, t, z) in world axes, with its torque about
    the TCP from the contact point's offset (zero: `sydebo.to.contact.push_problem` pushes at the TCP)."""
    s, robot = piece.segment, query.robot
    lam = np.zeros((s.N, 6))
    nq = robot.nq
    x, u = piece.x.detach(), piece.u.detach()
    rotation = query.base[:3, :3]
    if piece.payload is not None:
        q, qd = x[:-1, :nq], x[:-1, nq:]
        qdd = forward_dynamics(piece.payload.model, q, qd, u)
        extra = u - rnea(robot, q, qd, qdd)
        jacobian = frame_jacobian(robot, q, robot.tcp_frame)  # base axes
        local = least_squares(jacobian.mT, extra[..., None])[..., 0].cpu().numpy()
        lam = np.concatenate((local[:, :3] @ rotation.T, local[:, 3:] @ rotation.T), 1)
    elif piece.contact is not None:
        contact = piece.contact
        force = (contact.lam[1:, None, :] @ contact.frame)[:, 0].detach().cpu().numpy() @ rotation.T
        offset = np.asarray(contact.spec["pusher_offset"])
        lever = query.tcp_pose(x[:-1, :nq])[:, :3, :3] @ offset  # contact point - TCP, world
        lam = np.concatenate((force, np.cross(lever, force)), 1)
    return lam


def thrown(box: np.ndarray, x: np.ndarray, t: list, edge: EdgeSolution, held, rest_z: float, tcp_pose) -> np.ndarray:
    """Box poses [K, 4, 4] over a throw: carried (``box``) up to the swing's last knot, then a ballistic
    flight from the refined release state (velocity from TCP(q ± ε q̇) ∘ grasp) until it comes down to
    ``rest_z`` (its centre height in the bin), where it stays."""
    names = [piece.segment.name for piece in edge.segments]
    release = sum(piece.segment.N for piece in edge.segments[: names.index("swing") + 1])
    nq = x.shape[1] // 2
    q, qd, eps = torch.from_numpy(x[release, :nq]), torch.from_numpy(x[release, nq:]), 1e-6
    ahead, behind = (tcp_pose(q + sign * eps * qd) @ held.grasp for sign in (1.0, -1.0))
    velocity = (ahead[:3, 3] - behind[:3, 3]) / (2 * eps)
    times = np.concatenate(t)
    flight = times[release:] - times[release]
    position = flight_position(box[release, :3, 3], velocity, flight, STANDARD_GRAVITY)
    falling = (velocity[2] - STANDARD_GRAVITY * flight) < 0
    landed = np.flatnonzero(falling & (position[:, 2] <= rest_z))
    if landed.size:  # stays where it came down
        position[landed[0]:] = position[landed[0]]
        position[landed[0]:, 2] = rest_z
    out = box.copy()
    out[release:] = box[release]
    out[release:, :3, 3] = position
    return out
