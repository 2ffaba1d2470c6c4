"""Rotations and batched spatial algebra in *batch-last* layout, and a robot's constants in the form
the dynamics algorithms need.

Rotation helpers (any batch shape ``[...]``): `rpy_to_matrix` (URDF roll-pitch-yaw), `skew`,
`quaternion_to_matrix` / `matrix_to_quaternion` (unit quaternions (w, x, y, z)), `yaw_pose`, `yaw_quaternion`,
`rotation_error`, `angle_of_rotation`, `rotation_log`. Linear algebra: `least_squares` (reproducible to the
last bit, unlike ``torch.linalg.lstsq`` on the CPU).

The dynamics algorithms work on columns: a motion vector (angular, linear) or force (moment, force)
of a whole batch is one ``[6, M]`` tensor, optionally with a direction axis ``[6, T, M]``. Rows are
contiguous over the batch, so every operation is a long vector operation and every constant
transform is one matrix product over the batch.

Each body frame is rotated internally so that its joint turns about the frame's z axis. A joint's
motion transform parent -> child is then ``X(q) = Rz(q)^T X_T`` (``Rz`` applied to both 3-blocks),
which is linear in (cos q, sin q): ``X(q) m = cos q * P m + sin q * P_s m`` on the x/y rows and
``P m`` on the z rows, with two constant 6x6 blocks stacked as ``[12, 6]`` -- one matrix product
and three elementwise operations.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:  # annotations only: the robot model builds on this module
    from .robot import RobotModel


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> torch.Tensor:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll), float64."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return torch.tensor(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ],
        dtype=torch.float64,
    )


def skew(v: torch.Tensor) -> torch.Tensor:
    """[..., 3] -> [..., 3, 3] cross-product matrix, skew(a) @ b = a x b."""
    zero = torch.zeros_like(v[..., 0])
    return torch.stack(
        [
            torch.stack([zero, -v[..., 2], v[..., 1]], -1),
            torch.stack([v[..., 2], zero, -v[..., 0]], -1),
            torch.stack([-v[..., 1], v[..., 0], zero], -1),
        ],
        -2,
    )


def quaternion_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (w, x, y, z) ``[..., 4]`` (normalised here) -> rotations ``[..., 3, 3]``."""
    w, x, y, z = (quat / quat.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack((
        torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
        torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
        torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1)), -2)


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """Rotations ``[..., 3, 3]`` -> unit quaternions (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m = rotation
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = torch.stack((
        torch.stack((1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1),
        torch.stack((m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]), -1),
        torch.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]), -1),
        torch.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace), -1),
    ), -2)
    pivots = torch.stack((trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]), -1).argmax(-1)
    quat = torch.gather(candidates, -2, pivots[..., None, None].expand(*pivots.shape, 1, 4))[..., 0, :]
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return quat * torch.where(quat[..., :1] < 0, -1.0, 1.0)


def yaw_pose(position, yaw: float = 0.0) -> np.ndarray:
    """The 4x4 pose (numpy) at ``position`` rotated by ``yaw`` (rad) about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    transform = np.eye(4)
    transform[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    transform[:3, 3] = position
    return transform


def yaw_quaternion(yaw: float) -> list[float]:
    """The unit quaternion (w, x, y, z) of a rotation by ``yaw`` (rad) about z."""
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def rotation_error(rotation: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sin(angle) * axis of rotation @ target^T in world axes, ``[..., 3]``: smooth, = the angle error when small."""
    e = rotation @ target.transpose(-1, -2)
    return 0.5 * torch.stack((e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0], e[..., 1, 0] - e[..., 0, 1]), -1)

# Rz(q) = cos q * _C + sin q * _S + _ONE
_C = torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))
_S = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
_ONE = torch.diag(torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))


def _rotate_rows(parts: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """cos * P + sin * P_s on the x/y rows of each 3-block, P on the z rows; parts = [2, 6, ...]."""
    rotated = torch.addcmul(parts[0] * cos, sin, parts[1])
    return torch.where(_XY_ROWS.to(rotated.device).view(6, *([1] * (parts.ndim - 2))), rotated, parts[0])


def joint_transform(stacked: torch.Tensor, vectors: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Motion transform parent -> child, X(q) = Rz(q)^T X_T, applied to [6, ...] vectors.

    ``stacked`` = [X_T; S^T X_T] ([12, 6]) with S the z-rotation's sine pattern, so that
    X(q) m = cos q * X_T m + sin q * S^T X_T m on the x/y rows and X_T m on the z rows.
    """
    shape = vectors.shape
    return _rotate_rows((stacked @ vectors.reshape(6, -1)).reshape(2, *shape), cos, sin)


def joint_force_transform(k: "Constants", i: int, forces: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Force transform child -> parent, X(q)^T = X_T^T Rz(q), applied to [6, ...] vectors."""
    shape = forces.shape
    rotated = _rotate_rows((k.force_rotation @ forces.reshape(6, -1)).reshape(2, *shape), cos, sin)
    return (k.force_placement[i] @ rotated.reshape(6, -1)).reshape(shape)


_XY_ROWS = torch.tensor([True, True, False, True, True, False])


def cross_force(k: "Constants", v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    """v x* f for motion v = (w, u) and force f = (n, f), [6, ...] (broadcasting over the rest).

    (w x n + u x f, w x f) written as sum(sign * left(v) * right(f)) over the 18 products of
    the cross products: three matrix products and one multiply instead of ~30 small kernels.
    """
    shape_v, shape_f = v.shape, f.shape
    left = (k.cross_left @ v.reshape(6, -1)).reshape(18, *shape_v[1:])
    right = (k.cross_right @ f.reshape(6, -1)).reshape(18, *shape_f[1:])
    products = left * right
    return (k.cross_sum @ products.reshape(18, -1)).reshape(6, *products.shape[1:])


def _cross_force_matrices() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Selection matrices of ``cross_force``: rows of v, rows of f, and the signed sum."""
    # (a x b)_r = a[r+1] b[r+2] - a[r+2] b[r+1] (indices mod 3) within each 3-block.
    left_rows = [1, 2, 0, 1, 2, 0, 2, 0, 1, 2, 0, 1, 4, 5, 3, 5, 3, 4]
    right_rows = [2, 0, 1, 5, 3, 4, 1, 2, 0, 4, 5, 3, 5, 3, 4, 4, 5, 3]
    left = torch.zeros(18, 6, dtype=torch.float64)
    right = torch.zeros(18, 6, dtype=torch.float64)
    left[range(18), left_rows] = 1.0
    right[range(18), right_rows] = 1.0
    signed_sum = torch.zeros(6, 18, dtype=torch.float64)
    for r in range(6):
        signed_sum[r, r], signed_sum[r, 6 + r] = 1.0, -1.0  # w x (n; f)
    for r in range(3):
        signed_sum[r, 12 + r], signed_sum[r, 15 + r] = 1.0, -1.0  # + u x f in the moment rows
    return left, right, signed_sum


def _rotation_to_z(axis: torch.Tensor) -> torch.Tensor:
    """A rotation A with A @ e_z = axis (float64)."""
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    v = torch.linalg.cross(z, axis)
    c = float(z @ axis)
    if v.norm() < 1e-12:
        return torch.eye(3, dtype=torch.float64) if c > 0 else torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))
    k = skew(v)
    return torch.eye(3, dtype=torch.float64) + k + k @ k / (1 + c)


def motion_transform(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """6x6 X mapping motion vectors from frame P to frame C, C placed in P at (rotation, translation)."""
    rt = rotation.T
    zero = torch.zeros(3, 3, dtype=rotation.dtype)
    return torch.cat([torch.cat([rt, zero], 1), torch.cat([-rt @ skew(translation), rt], 1)], 0)


# Inertia parameters, the CRBA's composite-inertia representation: [Ixx, Iyy, Izz, Ixy, Ixz, Iyz,
# hx, hy, hz, m] with I the rotational inertia about the body origin and h = m * COM.
def inertia_parameters(spatial: torch.Tensor) -> torch.Tensor:
    """[6, 6] Featherstone spatial inertia -> the 10 parameters."""
    inertia, hx = spatial[:3, :3], spatial[:3, 3:]
    h = torch.stack((hx[2, 1], hx[0, 2], hx[1, 0]))
    return torch.cat((torch.stack((inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2],
                                   inertia[1, 2])), h, spatial[3, 3:4]))


def _move_parameters(params: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Inertia parameters of a body re-expressed in a frame where the body frame sits at (R, t)."""
    xx, yy, zz, xy, xz, yz = params[:6]
    inertia = torch.stack((torch.stack((xx, xy, xz)), torch.stack((xy, yy, yz)), torch.stack((xz, yz, zz))))
    h, m = params[6:9], params[9]
    rh = rotation @ h
    st = skew(translation)
    moved = rotation @ inertia @ rotation.T - (skew(rh) @ st + st @ skew(rh) + m * st @ st)
    h_new = rh + m * translation
    return torch.cat((torch.stack((moved[0, 0], moved[1, 1], moved[2, 2], moved[0, 1], moved[0, 2], moved[1, 2])),
                      h_new, m[None]))


def rotate_parameters_z(params: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Inertia parameters [10, M] of a body rotated by Rz(q) about its z axis (joint frame view)."""
    xx, yy, zz, xy, xz, yz, hx, hy, hz, m = params.unbind(0)
    cos2, sin2 = cos * cos - sin * sin, 2 * cos * sin
    mean, half_diff = 0.5 * (xx + yy), 0.5 * (xx - yy)
    spread = half_diff * cos2 - xy * sin2
    return torch.stack((mean + spread, mean - spread, zz, half_diff * sin2 + xy * cos2, cos * xz - sin * yz,
                        sin * xz + cos * yz, cos * hx - sin * hy, sin * hx + cos * hy, hz, m), 0)


@dataclasses.dataclass(frozen=True)
class Constants:
    """Per-body constants in the aligned body frames (joint axis = z), n bodies.

    ``motion[i]``: the stacked [12, 6] blocks of the parent -> body-i motion transform (see
    ``joint_transform``); ``force_placement[i]`` = X_T^T and ``force_rotation`` = [I; S] give the
    body-i -> parent force transform (see ``joint_force_transform``).
    """

    parents: tuple[int, ...]
    ancestors: tuple[tuple[int, ...], ...]  # ancestors of each body including itself, root first
    motion: torch.Tensor  # [n, 12, 6]
    force_placement: torch.Tensor  # [n, 6, 6]
    force_rotation: torch.Tensor  # [12, 6]
    inertia: torch.Tensor  # [n, 6, 6] spatial inertia in the aligned body frame
    inertia_params: torch.Tensor  # [n, 10, 1]
    inertia_to_parent: torch.Tensor  # [n, 10, 10] joint-frame parameters -> parent-frame parameters
    force_column: torch.Tensor  # [6, 10] parameters -> I S (the CRBA's force column)
    z_cross: torch.Tensor  # [6, 6] the matrix of S x (and S x*) for S = (e_z, 0)
    cross_left: torch.Tensor  # [18, 6] see ``cross_force``
    cross_right: torch.Tensor  # [18, 6]
    cross_sum: torch.Tensor  # [6, 18]
    unit_z: torch.Tensor  # [6, 1] S
    gravity_acceleration: torch.Tensor  # [6, 1] base acceleration -g (gravity as a base acceleration)
    align: torch.Tensor  # [n, 3, 3] aligned frame axes in URDF body coordinates
    rotation: torch.Tensor  # [n, 3, 3] joint placement at q = 0 (aligned frames)
    translation: torch.Tensor  # [n, 3]


_CACHE: dict[tuple, tuple[RobotModel, Constants]] = {}


def constants(robot: RobotModel) -> Constants:
    """The robot's constants for the spatial algorithms (cached per robot object)."""
    key = id(robot)
    cached = _CACHE.get(key)
    if cached is not None and cached[0] is robot:
        return cached[1]
    f64 = torch.float64
    align = torch.stack([_rotation_to_z(a) for a in robot.axis.to("cpu", f64)])
    rot_identity = torch.eye(6, dtype=f64)  # cos/sin multiply only the x/y rows; z rows pass as they are
    rot_sine = torch.block_diag(_S, _S)
    motions, forces, inertias, params, moves, rotations, translations, ancestors = [], [], [], [], [], [], [], []
    for i, parent in enumerate(robot.parents):
        a_parent = align[parent] if parent >= 0 else torch.eye(3, dtype=f64)
        rotation = a_parent.T @ robot.joint_rotation[i].to("cpu", f64) @ align[i]
        translation = a_parent.T @ robot.joint_translation[i].to("cpu", f64)
        xt = motion_transform(rotation, translation)
        # Rz^T = cos (I - Z) + sin S^T + Z on each 3-block (Z: the z row); rows pick P or P_s.
        motions.append(torch.cat([rot_identity @ xt, rot_sine.T @ xt]))  # Rz^T X_T
        forces.append(xt.T)
        big_a = torch.block_diag(align[i], align[i])
        inertia = big_a.T @ robot.spatial_inertia[i].to("cpu", f64) @ big_a
        inertias.append(inertia)
        params.append(inertia_parameters(inertia))
        basis = torch.eye(10, dtype=f64)
        moves.append(torch.stack([_move_parameters(e, rotation, translation) for e in basis], 1))
        rotations.append(rotation)
        translations.append(translation)
        ancestors.append((ancestors[parent] if parent >= 0 else ()) + (i,))
    force_column = torch.zeros(6, 10, dtype=f64)
    force_column[0, 4] = force_column[1, 5] = force_column[2, 2] = force_column[4, 6] = 1.0  # Ixz, Iyz, Izz, hx
    force_column[3, 7] = -1.0  # -hy
    z_cross = torch.block_diag(_S, _S)
    unit_z = torch.tensor([[0.0], [0.0], [1.0], [0.0], [0.0], [0.0]], dtype=f64)
    gravity = torch.cat([torch.zeros(3, dtype=f64), -robot.gravity.to("cpu", f64)])[:, None]
    to = dict(dtype=robot.dtype, device=robot.device)
    cross_left, cross_right, cross_sum = _cross_force_matrices()
    result = Constants(
        parents=robot.parents,
        ancestors=tuple(ancestors),
        motion=torch.stack(motions).to(**to),
        force_placement=torch.stack(forces).to(**to),
        force_rotation=torch.cat([rot_identity, rot_sine]).to(**to),
        inertia=torch.stack(inertias).to(**to),
        inertia_params=torch.stack(params)[..., None].to(**to),
        inertia_to_parent=torch.stack(moves).to(**to),
        force_column=force_column.to(**to),
        z_cross=z_cross.to(**to),
        cross_left=cross_left.to(**to),
        cross_right=cross_right.to(**to),
        cross_sum=cross_sum.to(**to),
        unit_z=unit_z.to(**to),
        gravity_acceleration=gravity.to(**to),
        align=align.to(**to),
        rotation=torch.stack(rotations).to(**to),
        translation=torch.stack(translations).to(**to),
    )
    _CACHE[key] = (robot, result)
    return result


# --------------------------------------------------------------------------------------------------
# Articulated-body algorithm: constants in the rotation-first layout
#
# The ABA (``dynamics._aba``) reorders each spatial vector as (w_x, w_y, v_x, v_y, w_z, v_z): the
# rows that a joint rotation mixes come first, as the (x, y) pairs 0-1 and 2-3, so that
# X(q) m = cos q * P m + sin q * P_s m on rows 0-3 and P_z m on rows 4-5 without selecting rows;
# the joint axis is S = e_4.
ROTATION_FIRST = (0, 1, 3, 4, 2, 5)  # standard (angular, linear) index of each reordered row
_PAIRS, _Z = [0, 1, 2, 3], [4, 5]
_REST = (0, 1, 2, 3, 5)  # the rows of an articulated inertia that survive the projection along S


def _rest_coordinates(m: torch.Tensor) -> torch.Tensor:
    """15 rotation-adapted coordinates of a symmetric 6x6 m (reordered) on the rows/columns _REST.

    With A = rows 0-1 and B = rows 2-3, a 2x2 block m_XY turned about z, Rz m_XY Rz^T, keeps its
    trace and antisymmetric part and turns its traceless symmetric part (h, b) by 2q; a column
    (m_X5) turns by q. Coordinates: the invariants (trace/2 of AA, BB, AB; antisymmetric part of AB;
    m_55), the x's then the y's of the 2q pairs (h, b) of AA, BB, AB, the x's then the y's of the
    q pairs m_A5, m_B5. Every pair turns as (x, y) -> (c x - s y, s x + c y).
    """
    return torch.stack((
        (m[0, 0] + m[1, 1]) / 2, (m[2, 2] + m[3, 3]) / 2, (m[0, 2] + m[1, 3]) / 2, (m[0, 3] - m[1, 2]) / 2, m[5, 5],
        (m[0, 0] - m[1, 1]) / 2, (m[2, 2] - m[3, 3]) / 2, (m[0, 2] - m[1, 3]) / 2,
        m[0, 1], m[2, 3], (m[0, 3] + m[1, 2]) / 2,
        m[0, 5], m[2, 5], m[1, 5], m[3, 5]))


def _rest_matrix(r: torch.Tensor) -> torch.Tensor:
    """Inverse of ``_rest_coordinates``: the symmetric 6x6 with row and column 4 zero."""
    m_aa, m_bb, m_ab, a_ab, zz, h_aa, h_bb, h_ab, b_aa, b_bb, b_ab, x_a, x_b, y_a, y_b = r
    m = torch.zeros(6, 6, dtype=r.dtype)
    m[0, 0], m[1, 1], m[0, 1] = m_aa + h_aa, m_aa - h_aa, b_aa
    m[2, 2], m[3, 3], m[2, 3] = m_bb + h_bb, m_bb - h_bb, b_bb
    m[0, 2], m[1, 3], m[0, 3], m[1, 2] = m_ab + h_ab, m_ab - h_ab, b_ab + a_ab, b_ab - a_ab
    m[5, 5], m[0, 5], m[2, 5], m[1, 5], m[3, 5] = zz, x_a, x_b, y_a, y_b
    return torch.triu(m) + torch.triu(m, 1).T


def _articulated(m: torch.Tensor) -> torch.Tensor:
    """The ABA's 21 rows of an articulated inertia IA: U = IA S (6 rows), then ``_rest_coordinates``."""
    return torch.cat((m[:, 4], _rest_coordinates(m)))


def _linear_map(function, size: int) -> torch.Tensor:
    """The matrix of a linear function on R^size (float64), column by column."""
    return torch.stack([function(e) for e in torch.eye(size, dtype=torch.float64)], 1)


def _force_cross(v: torch.Tensor) -> torch.Tensor:
    """6x6 matrix of v x* (forces) for a reordered motion vector v."""
    w, u = v[[0, 1, 4]], v[[2, 3, 5]]
    standard = torch.zeros(6, 6, dtype=v.dtype)
    standard[:3, :3], standard[:3, 3:], standard[3:, 3:] = skew(w), skew(u), skew(w)
    order = list(ROTATION_FIRST)
    return standard[order][:, order]


@dataclasses.dataclass(frozen=True)
class ABAConstants:
    """Constants of ``dynamics._aba`` (rotation-first layout), n bodies, per-body tuples.

    Motion transform parent -> i: X m = cos * (P m) + sin * (P_s m) on the pairs, P_z m on rows 4-5,
    ``motion_pairs[i]`` = [P; P_s] ([8, 6]) and ``motion_z[i]`` = P_z. Force transform i -> parent:
    X^T f = ``force[i]`` @ [cos f_pairs; sin f_pairs; f] ([6, 14]). Articulated inertia i -> parent:
    X^T Ia X = ``transport[i]`` @ [1; Ia's rest coordinates with the 2q pairs times cos 2q and the
    q pairs times cos q; the 2q pairs times sin 2q; the q pairs times sin q] ([21, 26]); column 0
    adds the parent's rigid-body inertia, for the child processed first (``first_child``), and is
    zero for the others.
    """

    parents: tuple[int, ...]
    has_children: tuple[bool, ...]
    first_child: tuple[bool, ...]  # the highest-numbered child of its parent (the tip-to-base pass meets it first)
    motion_pairs: tuple[torch.Tensor, ...]  # [8, 6]
    motion_z: tuple[torch.Tensor, ...]  # [2, 6]
    force: tuple[torch.Tensor, ...]  # [6, 14]
    transport: tuple[torch.Tensor, ...]  # [21, 26]
    bias: tuple[torch.Tensor, ...]  # [6, 15]: v x* I v from the products v[bias_index[:15]] * v[bias_index[15:]]
    bias_index: torch.Tensor  # [30] long
    outer_left: torch.Tensor  # [15] long, with ``outer_right``: the pairs (a, b) of _REST with a <= b,
    outer_right: torch.Tensor  # for the products U_a (U / D)_b of U U^T / D
    outer: torch.Tensor  # [15, 15]: minus the rest coordinates of U U^T / D from those products
    columns: torch.Tensor  # [24, 15]: rest coordinates -> Ia[a, b], a < 6, b < 4 (the rows of v x S)
    velocity_cross: torch.Tensor  # [4, 6]: rows 0-3 of v x S (the others are zero)
    gravity_pairs: tuple[torch.Tensor, ...]  # [8, 1]: [P; P_s] applied to the base acceleration -g (used by roots)
    gravity_z: tuple[torch.Tensor, ...]  # [2, 1]
    # A body without children has the constant articulated inertia I_i; for those (else None):
    leaf_w: tuple[torch.Tensor | None, ...]  # [6, 1] U / D
    leaf_inv_d: tuple[torch.Tensor | None, ...]  # [1] 1 / D
    leaf_columns: tuple[torch.Tensor | None, ...]  # [6, 4] Ia[:, :4]
    leaf_transport: tuple[torch.Tensor | None, ...]  # [21, 5] X^T Ia X from [1; cos 2q; sin 2q; cos q; sin q]


_ABA_CACHE: dict[int, tuple[RobotModel, ABAConstants]] = {}


def aba_constants(robot: RobotModel) -> ABAConstants:
    """The robot's constants for the articulated-body algorithm (cached per robot object)."""
    cached = _ABA_CACHE.get(id(robot))
    if cached is not None and cached[0] is robot:
        return cached[1]
    f64 = torch.float64
    k = constants(robot)
    n = len(k.parents)
    order = list(ROTATION_FIRST)
    swap = torch.zeros(4, 4, dtype=f64)  # (x, y) -> (-y, x) on both pairs
    swap[0, 1] = swap[2, 3] = -1.0
    swap[1, 0] = swap[3, 2] = 1.0
    placement = [k.motion[i][:6].to("cpu", f64)[order][:, order] for i in range(n)]  # X_T
    inertia = [k.inertia[i].to("cpu", f64)[order][:, order] for i in range(n)]
    children = [[j for j, p in enumerate(k.parents) if p == i] for i in range(n)]
    first_child = [p >= 0 and i == max(children[p]) for i, p in enumerate(k.parents)]

    products = [(a, b) for a in (0, 1, 4) for b in (0, 1, 4) if a <= b] + [(a, b) for a in (0, 1, 4) for b in (2, 3, 5)]
    outer_pairs = [(a, b) for i, a in enumerate(_REST) for b in _REST[i:]]
    unit = torch.eye(6, dtype=f64)

    def bias_matrix(spatial_inertia):
        # v x* I v = sum over a <= b of v_a v_b B_ab, B_aa = e_a x* I e_a, B_ab = e_a x* I e_b + e_b x* I e_a;
        # B_ab = 0 for two linear rows (u x* (m u) = 0), which leaves 15 products
        return torch.stack([_force_cross(unit[a]) @ spatial_inertia @ unit[b]
                            + (_force_cross(unit[b]) @ spatial_inertia @ unit[a] if a != b else 0) for a, b in products], 1)

    def symmetric_unit(a, b):
        m = torch.zeros(6, 6, dtype=f64)
        m[a, b] = m[b, a] = 1.0
        return m

    motion_pairs, motion_z, force, transport = [], [], [], []
    leaf_w, leaf_inv_d, leaf_columns, leaf_transport = [], [], [], []
    for i, parent in enumerate(k.parents):
        xt = placement[i]
        motion_pairs.append(torch.cat((xt[_PAIRS], swap.T @ xt[_PAIRS])))  # Rz^T (x, y) = c (x, y) + s (y, -x)
        motion_z.append(xt[_Z])
        f = torch.zeros(6, 14, dtype=f64)  # X^T f = X_T^T Rz f, Rz (x, y) = c (x, y) + s (-y, x)
        f[:, 0:4], f[:, 4:8], f[:, 12:14] = xt.T[:, _PAIRS], xt.T[:, _PAIRS] @ swap, xt.T[:, _Z]
        force.append(f)
        congruence = _linear_map(lambda r: _articulated(xt.T @ _rest_matrix(r) @ xt), 15)  # [21, 15]
        k_x2, k_y2, k_x1, k_y1 = congruence[:, 5:8], congruence[:, 8:11], congruence[:, 11:13], congruence[:, 13:15]
        own = _articulated(inertia[parent])[:, None] if first_child[i] else torch.zeros(21, 1, dtype=f64)
        # K (c x - s y) + K' (s x + c y) = c (K x + K' y) + s (K' x - K y)
        full = torch.cat((own, congruence, k_y2, -k_x2, k_y1, -k_x1), 1)
        transport.append(full)
        if children[i]:
            for leaf_items in (leaf_w, leaf_inv_d, leaf_columns, leaf_transport):
                leaf_items.append(None)
            continue
        u = inertia[i][:, 4:5]
        d = inertia[i][4, 4]
        projected = inertia[i] - u @ u.T / d
        r = _rest_coordinates(projected)
        weights = torch.zeros(26, 5, dtype=f64)  # the 26 input rows of ``transport`` from [1; c2; s2; c; s]
        weights[0, 0] = 1.0
        weights[1:6, 0], weights[6:12, 1], weights[12:16, 3], weights[16:22, 2], weights[22:26, 4] = (
            r[:5], r[5:11], r[11:15], r[5:11], r[11:15])
        leaf_w.append(u / d)
        leaf_inv_d.append((1 / d).reshape(1))
        leaf_columns.append(projected[:, :4].clone())
        leaf_transport.append(full @ weights)

    velocity_cross = torch.zeros(4, 6, dtype=f64)  # v x S = (w_y, -w_x, v_y, -v_x) on the pairs
    velocity_cross[0, 1] = velocity_cross[2, 3] = 1.0
    velocity_cross[1, 0] = velocity_cross[3, 2] = -1.0
    gravity = k.gravity_acceleration.to("cpu", f64)[order]
    to = dict(dtype=robot.dtype, device=robot.device)
    convert = lambda items: tuple(None if t is None else t.to(**to) for t in items)  # noqa: E731
    result = ABAConstants(
        parents=k.parents,
        has_children=tuple(bool(c) for c in children),
        first_child=tuple(first_child),
        motion_pairs=convert(motion_pairs),
        motion_z=convert(motion_z),
        force=convert(force),
        transport=convert(transport),
        bias=convert([bias_matrix(m) for m in inertia]),
        bias_index=torch.tensor([a for a, _ in products] + [b for _, b in products], device=robot.device),
        outer_left=torch.tensor([a for a, _ in outer_pairs], device=robot.device),
        outer_right=torch.tensor([b for _, b in outer_pairs], device=robot.device),
        outer=(-torch.stack([_rest_coordinates(symmetric_unit(a, b)) for a, b in outer_pairs], 1)).to(**to),
        columns=_linear_map(lambda r: _rest_matrix(r)[:, :4].reshape(24), 15).to(**to),
        velocity_cross=velocity_cross.to(**to),
        gravity_pairs=convert([m @ gravity for m in motion_pairs]),
        gravity_z=convert([m @ gravity for m in motion_z]),
        leaf_w=convert(leaf_w),
        leaf_inv_d=convert(leaf_inv_d),
        leaf_columns=convert(leaf_columns),
        leaf_transport=convert(leaf_transport),
    )
    _ABA_CACHE[id(robot)] = (robot, result)
    return result


def angle_of_rotation(rotation: torch.Tensor) -> torch.Tensor:
    """Rotation angle in [0, pi] of [..., 3, 3] matrices (robust near 0 and pi)."""
    skew_part = rotation - rotation.transpose(-1, -2)
    sin2 = torch.stack((skew_part[..., 2, 1], skew_part[..., 0, 2], skew_part[..., 1, 0]), -1).norm(dim=-1)
    cos2 = rotation.diagonal(dim1=-2, dim2=-1).sum(-1) - 1
    return torch.atan2(sin2, cos2)


def rotation_log(rotation: torch.Tensor) -> torch.Tensor:
    """so(3) logarithm: [..., 3, 3] -> rotation vectors [..., 3] (angle * axis), angle in [0, pi]."""
    angle = angle_of_rotation(rotation)
    skew_part = rotation - rotation.transpose(-1, -2)
    vee = 0.5 * torch.stack((skew_part[..., 2, 1], skew_part[..., 0, 2], skew_part[..., 1, 0]), -1)
    sin = torch.sin(angle)
    small = angle < 1e-6
    scale = torch.where(small, torch.ones_like(angle), angle / torch.where(small, torch.ones_like(sin), sin))
    log = vee * scale[..., None]
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part instead.
    near_pi = angle > math.pi - 1e-3
    if bool(near_pi.any()):
        eye = torch.eye(3, dtype=rotation.dtype, device=rotation.device)
        sym = 0.5 * (rotation + rotation.transpose(-1, -2)) - torch.cos(angle)[..., None, None] * eye
        column = sym.abs().sum(-2).argmax(-1)
        axis = torch.take_along_dim(sym, column[..., None, None].expand(*column.shape, 3, 1), -1)[..., 0]
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        axis = torch.where((axis * vee).sum(-1, keepdim=True) < 0, -axis, axis)
        log = torch.where(near_pi[..., None], axis * angle[..., None], log)
    return log


def least_squares(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """x [..., n, k] solving a x = b in the least-squares sense for a full-rank a [..., m, n] and b [..., m, k]:
    the minimiser of ||a x - b|| for m >= n, the minimum-norm solution for m < n; by Householder QR (of a,
    or of its transpose) and a triangular solve. ``torch.linalg.lstsq`` on the CPU (MKL's gelsy) returns
    results that change in the last bits with where its input lies in memory (the same 7 x 6 systems at
    different offsets differed by up to 2.5e-13, and planned wrenches from run to run by up to 2.1e-15);
    this one depends on the values alone, and is as accurate on the arm's 6 x 7 frame Jacobians."""
    if a.shape[-2] >= a.shape[-1]:
        q, r = torch.linalg.qr(a)  # a = q r, q [m, n] orthonormal columns, r [n, n] upper triangular
        return torch.linalg.solve_triangular(r, q.mT @ b, upper=True)
    q, r = torch.linalg.qr(a.mT)  # a = r^T q^T: x = q y with r^T y = b lies in a's row space
    return q @ torch.linalg.solve_triangular(r.mT, b, upper=False)
