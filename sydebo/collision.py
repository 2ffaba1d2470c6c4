"""Collision model: the robot's geometry as spheres, obstacles as oriented boxes, batched signed distances.

Geometry (docs/collision.md has the derivations and the measured numbers):

* **Robot.** Every ``<collision>`` element of the robot's URDF (``robot.urdf_path``), placed on its link's
  frame (``robot.frame(link)``: the moving body, rotation and translation) by the element's ``<origin>``:
  a `CollisionShape`. Spheres are used as they are. Boxes (on the IIWA7: the WSG-50's body and its two
  fingers) are kept exactly as shapes, for reference checks, and enter the distances as a sphere cover
  (`box_sphere_cover`).
* **Held box.** A box fixed in the TCP frame (``robot.tcp_frame``), covered the same way
  (`CollisionModel.with_held_box`).
* **Obstacles.** Oriented boxes in the world (`ObstacleSet`); `scene_obstacles` makes them from a scene:
  the tables and the belt (slabs ``thickness`` under ``top_z``), every bin's bottom and four walls
  (`sydebo.scenes.Bin.parts`), the boxes (where given, else where the scene has them at the given time) and
  the scene's ``obstacles``.

Signed distance of a sphere (centre c, radius r) to a box (centre o, rotation R, half size h), exact:

    x = R^T (c - o)                       the centre in box coordinates
    outside (some |x_i| > h_i):  y = clamp(x, -h, h),  phi = |x - y|,            n = R (x - y) / phi
    inside:                      i = argmin_k (h_k - |x_k|),  phi = -(h_i - |x_i|),  n = sign(x_i) R e_i
    d = phi - r                  (m; negative: penetration depth)

``n`` (unit, world) is the gradient of d with respect to c: from the box's closest point to the centre
outside, the nearest face's outward normal inside. With c on body b, moved by the joints j of b's chain
(world axis z_j through the origin p_j), the Jacobian with respect to q is

    dd/dq_j = n . (z_j x (c - p_j)) = (c x n) . z_j + n . (p_j x z_j)

-- the line (c x n, n) against the joint screws (z_j, p_j x z_j), one [6] x [6, n] product per pair.

Shapes: ``q`` is ``[..., n]`` (``[B, N, 7]``: batch, knots, joints); distances are ``[..., P]`` over the
pairs (`CollisionPairs`), Jacobians ``[..., P, n]``. Everything is in metres and radians, the world frame
(the robot's base placed by ``CollisionModel.base``), float64 by default; the batched path is torch only and
runs on the device of the robot model and q.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import torch

from .errors import SydeboError
from .kinematics import body_poses, frame_pose
from .robot import RobotModel, RobotModelError, load_robot, urdf_shapes
from .scenes import Scene
from .spatial import constants, quaternion_to_matrix, yaw_pose, yaw_quaternion
from .trajectory import as_rundata

# The cover's default worst-case overshoot beyond a box (m): half the query's 2 cm clearance margin.
DEFAULT_MAX_OVERSHOOT = 0.01
# A cover needing more spheres than this is refused (a large box with a fine overshoot).
MAX_COVER_SPHERES = 4096
# The links that straddle a grasped box; they are not checked against the box of the segment's action.
FINGER_LINKS = ("wsg_50_finger_left", "wsg_50_finger_right")
# Knot x pair evaluations computed at once by `signed_distances`: a chunk's temporaries stay in the caches.
CHUNK = 65536
# A held box within this of an obstacle (m) at a segment's first or last knot rests on it (lift-off, set-down).
CONTACT_TOLERANCE = 0.01


class CollisionError(SydeboError):
    """Collision geometry or input that cannot be used: missing or non-positive geometry, a bad margin, ..."""


# --------------------------------------------------------------------------------------------------
# Shapes and the sphere cover


@dataclasses.dataclass(frozen=True)
class CollisionShape:
    """One solid fixed to a robot body: a URDF ``<collision>`` element or a held box.

    ``part`` names it in reports (the URDF link, or the held box's name); ``body`` is the robot body that
    carries it (-1: the fixed base); ``rotation`` [3, 3] and ``translation`` [3] place its centre and axes
    in that body's frame; ``size`` is ``(radius,)`` for a sphere and the full extent ``(x, y, z)`` of a box (m).
    """

    part: str
    kind: str  # "sphere" or "box"
    body: int
    rotation: torch.Tensor
    translation: torch.Tensor
    size: tuple[float, ...]


def box_sphere_cover(size: Sequence[float], max_overshoot: float) -> tuple[torch.Tensor, float, float]:
    """Spheres whose union contains a box of full extent ``size`` (m), centred at its origin, box axes.

    The box is cut into n_x x n_y x n_z equal cells of half size a = size / (2 n); a sphere of radius
    rho = |a| at each cell centre contains its cell. The union lies within delta = rho - min_k a_k of the
    box (a sphere lies within rho of its centre, and the ball of radius min_k a_k about that centre lies in
    the box), and delta is attained: along the normals of the faces across the cells' shortest axis. Starting from one
    cell, the axis with the largest a is split once more until delta <= ``max_overshoot``.

    Returns (centres [M, 3] float64, rho, delta).
    """
    if not max_overshoot > 0:
        raise CollisionError(f"max_overshoot must be > 0 m, got {max_overshoot}")
    size = _positive_size(size, "a covered box's size")
    counts = [1, 1, 1]

    def half_cell() -> list[float]:
        return [s / (2 * n) for s, n in zip(size, counts)]

    while math.hypot(*half_cell()) - min(half_cell()) > max_overshoot:
        half = half_cell()
        counts[half.index(max(half))] += 1
        if math.prod(counts) > MAX_COVER_SPHERES:
            raise CollisionError(f"a box of size {tuple(size)} needs more than {MAX_COVER_SPHERES} spheres for an "
                                 f"overshoot of {max_overshoot} m")
    half = half_cell()
    axes = [(torch.arange(n, dtype=torch.float64) * 2 + 1 - n) * a for n, a in zip(counts, half)]
    centres = torch.cartesian_prod(*axes).reshape(-1, 3)
    rho = math.hypot(*half)
    return centres, rho, rho - min(half)


def _like(robot: RobotModel) -> dict:
    """The robot's dtype and device, as keyword arguments."""
    return dict(dtype=robot.dtype, device=robot.device)


def _positive_size(values: Sequence[float], what: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise CollisionError(f"{what} must be finite and > 0 m, got {values}")
    return values


# --------------------------------------------------------------------------------------------------
# The robot's collision model


@dataclasses.dataclass(frozen=True)
class CollisionModel:
    """The robot's solids (``shapes``) and the spheres the distances use, ``[S]`` each: the shapes' spheres
    and the covers of their boxes (``max_overshoot``), in body coordinates, plus the robot's ``base`` pose
    in the world ([4, 4]). Build it with `load_collision_model`."""

    robot: RobotModel
    base: torch.Tensor  # [4, 4]
    shapes: tuple[CollisionShape, ...]
    max_overshoot: float
    shape_overshoot: tuple[float, ...]  # per shape: 0 for a sphere, the cover's delta for a box (m)
    sphere_shape: tuple[int, ...]  # [S] index into shapes
    sphere_body: torch.Tensor  # [S] long; -1 is the fixed base
    sphere_centre: torch.Tensor  # [S, 3] centre in its body's frame (m)
    sphere_radius: torch.Tensor  # [S] (m)
    sphere_chain: torch.Tensor  # [S, n] bool: joint j moves sphere s

    @property
    def sphere_part(self) -> tuple[str, ...]:
        """The part (link or held box) of every sphere, [S]."""
        return tuple(self.shapes[i].part for i in self.sphere_shape)

    @property
    def parts(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(shape.part for shape in self.shapes))

    def overshoot(self, part: str) -> float:
        """How far (m) the spheres of ``part`` may reach beyond its exact shapes (0 for URDF spheres)."""
        values = [d for shape, d in zip(self.shapes, self.shape_overshoot) if shape.part == part]
        if not values:
            raise CollisionError(f"the collision model has no part {part!r}; parts: {', '.join(self.parts)}")
        return max(values)

    def placed(self, base: torch.Tensor) -> "CollisionModel":
        """The same model with the robot's base at ``base`` ([4, 4], world)."""
        return dataclasses.replace(self, base=base.to(**_like(self.robot)))

    def with_held_box(self, name: str, size: Sequence[float], pose_in_tcp: torch.Tensor) -> "CollisionModel":
        """The model carrying a box of full extent ``size`` (m) whose centre and axes are ``pose_in_tcp``
        ([4, 4], in ``robot.tcp_frame``), covered by spheres like the URDF's boxes; its part is ``name``."""
        if name in self.parts:
            raise CollisionError(f"the collision model already has a part {name!r}")
        frame = self.robot.frame(self.robot.tcp_frame)
        pose = torch.as_tensor(pose_in_tcp, **_like(self.robot))
        shape = CollisionShape(name, "box", frame.body, frame.rotation @ pose[:3, :3],
                               frame.rotation @ pose[:3, 3] + frame.translation,
                               _positive_size(size, f"held box {name!r} size"))
        return _assemble(self.robot, self.base, self.shapes + (shape,), self.max_overshoot)

    def pairs(self, obstacles: "ObstacleSet", parts: Sequence[str] | None = None,
              obstacle_names: Sequence[str] | None = None) -> "CollisionPairs":
        """Every sphere of ``parts`` (default: all) on a moving body against every obstacle of
        ``obstacle_names`` (default: all), all active. Spheres on the fixed base are left out: q does not
        move them."""
        parts = self.parts if parts is None else tuple(parts)
        obstacle_names = obstacles.names if obstacle_names is None else tuple(obstacle_names)
        unknown = sorted(set(parts) - set(self.parts))
        if unknown:
            raise CollisionError(f"the collision model has no parts {unknown}; parts: {', '.join(self.parts)}")
        columns = [obstacles.index(name) for name in obstacle_names]
        sphere_part = self.sphere_part
        rows = [s for s in range(len(sphere_part)) if sphere_part[s] in parts and int(self.sphere_body[s]) >= 0]
        sphere = torch.tensor(rows, dtype=torch.long).repeat_interleave(len(columns))
        obstacle = torch.tensor(columns, dtype=torch.long).repeat(len(rows))
        device = self.robot.device
        return CollisionPairs(sphere.to(device), obstacle.to(device), tuple(sphere_part[s] for s in sphere.tolist()),
                              tuple(obstacles.names[o] for o in obstacle.tolist()),
                              torch.ones(len(sphere), dtype=torch.bool, device=device))

    def sphere_centres(self, q: torch.Tensor) -> torch.Tensor:
        """World centres [..., S, 3] of the spheres at joint positions q [..., n]."""
        return _kinematics(self, q)[0]


def _assemble(robot: RobotModel, base: torch.Tensor, shapes: tuple[CollisionShape, ...],
              max_overshoot: float) -> CollisionModel:
    to = _like(robot)
    chains = constants(robot).ancestors
    owners, bodies, centres, radii, overshoots = [], [], [], [], []
    for index, shape in enumerate(shapes):
        if shape.kind == "sphere":
            local, radius, overshoot = torch.zeros(1, 3, **to), shape.size[0], 0.0
        else:
            local, radius, overshoot = box_sphere_cover(shape.size, max_overshoot)
        centres.append(local.to(**to) @ shape.rotation.T + shape.translation)
        owners += [index] * len(local)
        bodies += [shape.body] * len(local)
        radii += [radius] * len(local)
        overshoots.append(overshoot)
    chain = torch.zeros(len(bodies), robot.nq, dtype=torch.bool)
    for s, body in enumerate(bodies):
        if body >= 0:
            chain[s, list(chains[body])] = True
    return CollisionModel(robot, base.to(**to), shapes, max_overshoot, tuple(overshoots), tuple(owners),
                          torch.tensor(bodies, dtype=torch.long, device=robot.device), torch.cat(centres),
                          torch.tensor(radii, **to), chain.to(robot.device))


def _urdf_shapes(robot: RobotModel) -> tuple[list[CollisionShape], list[str]]:
    """(every <collision> element as a shape, the links that carry a movable joint's body)."""
    path = Path(robot.urdf_path)
    try:
        root = ET.parse(path).getroot()
        found = urdf_shapes(path, "collision")
    except (OSError, ET.ParseError, RobotModelError) as error:
        raise CollisionError(f"cannot read the collision geometry of {path}: {error}") from None
    shapes = []
    for shape in found:
        where = f"{path}: link {shape.link!r} collision <{shape.kind}>"
        if shape.kind not in ("sphere", "box"):
            raise CollisionError(f"{where}: supported are <sphere radius> and <box size>")
        size = _positive_size(shape.size, where)
        frame = robot.frame(shape.link)
        origin = torch.as_tensor(shape.origin, **_like(robot))
        shapes.append(CollisionShape(shape.link, shape.kind, frame.body, frame.rotation @ origin[:3, :3],
                                     frame.rotation @ origin[:3, 3] + frame.translation, size))
    bodies = [j.find("child").get("link") for j in root.findall("joint") if j.get("type") in ("revolute", "continuous")]
    return shapes, bodies


def load_collision_model(robot: RobotModel, base: torch.Tensor | None = None,
                         max_overshoot: float = DEFAULT_MAX_OVERSHOOT,
                         required: Sequence[str] | None = None) -> CollisionModel:
    """The robot's collision model from its URDF's ``<collision>`` elements (see the module docstring).

    ``base``: the robot base's world pose [4, 4] (default identity; `base_pose` gives a scene's).
    ``max_overshoot`` (m): the bound for the box covers. ``required``: links that must carry collision
    geometry (default: the link of every moving body); one without raises `CollisionError` naming it.
    """
    shapes, bodies = _urdf_shapes(robot)
    have = {shape.part for shape in shapes}
    for link in bodies if required is None else required:
        robot.frame(link)  # an unknown link: KeyError naming the known frames
        if link not in have:
            raise CollisionError(f"link {link!r} of {robot.urdf_path} has no <collision> geometry")
    base = torch.eye(4, dtype=robot.dtype, device=robot.device) if base is None else base
    return _assemble(robot, base, tuple(shapes), max_overshoot)


def base_pose(scene: Scene, dtype=torch.float64, device="cpu") -> torch.Tensor:
    """The world pose [4, 4] of the robot's base: ``scene.robot.position``, turned by ``scene.robot.yaw``."""
    return torch.as_tensor(yaw_pose(scene.robot.position, scene.robot.yaw), dtype=dtype, device=device)


def _yaw_rotation(yaw: float, dtype, device) -> torch.Tensor:
    return torch.as_tensor(yaw_pose((0.0, 0.0, 0.0), yaw)[:3, :3], dtype=dtype, device=device)


# --------------------------------------------------------------------------------------------------
# Obstacles


@dataclasses.dataclass(frozen=True)
class ObstacleSet:
    """Oriented boxes in the world, ``[O]``: ``centre`` [..., O, 3] and ``rotation`` [..., O, 3, 3] (the
    box axes; leading dimensions, e.g. knots for moving boxes, broadcast against q's), full extent ``size``
    [O, 3] (m)."""

    names: tuple[str, ...]
    centre: torch.Tensor
    rotation: torch.Tensor
    size: torch.Tensor

    def __post_init__(self):
        count = len(self.names)
        if len(set(self.names)) != count:
            raise CollisionError(f"obstacle names must be unique, got {self.names}")
        if (self.centre.shape[-2:] != (count, 3) or self.rotation.shape[-3:] != (count, 3, 3)
                or self.size.shape != (count, 3)):
            raise CollisionError(f"{count} obstacles need centre [..., {count}, 3], rotation [..., {count}, 3, 3] and "
                                 f"size [{count}, 3]; got {list(self.centre.shape)}, {list(self.rotation.shape)}, "
                                 f"{list(self.size.shape)}")
        bad = ~(torch.isfinite(self.size) & (self.size > 0)).all(-1)
        if bad.any():
            name = self.names[int(bad.nonzero()[0])]
            raise CollisionError(f"obstacle {name!r} has size {self.size[self.names.index(name)].tolist()}: "
                                 "every extent must be finite and > 0 m")

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise CollisionError(f"no obstacle {name!r}; obstacles: {', '.join(self.names)}") from None


def scene_obstacles(scene: Scene, box_poses: Mapping[str, torch.Tensor] | None = None, time=0.0,
                    exclude: Sequence[str] = (), dtype=torch.float64, device="cpu") -> ObstacleSet:
    """The scene's solids as obstacles, in this order: tables (from the floor up, `Table.column`), the belt
    (its slab), bin parts (``{bin}_{part}``), boxes, the scene's ``obstacles``; none of the names in ``exclude``.

    A box is at ``box_poses[name]`` ([..., 7]: position, then the unit quaternion w, x, y, z) when given,
    else where the scene has it at ``time`` (s; a float or [K] times: belt boxes move with the belt,
    `Scene.box_position_at`). The leading dimensions of the poses and of ``time`` broadcast; the fixed
    solids are the same at every entry."""
    box_poses = dict(box_poses or {})
    to = dict(dtype=dtype, device=device)
    times = torch.as_tensor(time, **to)
    entries = []  # (name, centre [..., 3], rotation [..., 3, 3], size)

    def fixed(name: str, solid) -> None:
        entries.append((name, torch.tensor(solid.centre, **to), _yaw_rotation(solid.yaw, **to), solid.size))

    for table in scene.tables:
        fixed(table.name, table.column())
    if scene.belt is not None:
        fixed(scene.belt.name, scene.belt.solid())
    for bin_ in scene.bins:
        turn, origin = _yaw_rotation(bin_.yaw, **to), torch.tensor((*bin_.centre, bin_.bottom_z), **to)
        for part, solid in bin_.parts().items():
            entries.append((f"{bin_.name}_{part}", origin + turn @ torch.tensor(solid.centre, **to), turn, solid.size))
    for box in scene.boxes:
        if box.name in box_poses:
            pose = torch.as_tensor(box_poses[box.name], **to)
            entries.append((box.name, pose[..., :3], quaternion_to_matrix(pose[..., 3:]), box.size))
        else:
            positions = [scene.box_position_at(box.name, t) for t in times.reshape(-1).tolist()]
            entries.append((box.name, torch.tensor(positions, **to).reshape(*times.shape, 3),
                            _yaw_rotation(box.yaw, **to), box.size))
    for obstacle in scene.obstacles:
        fixed(obstacle.name, obstacle.solid())
    entries = [entry for entry in entries if entry[0] not in exclude]
    batch = torch.broadcast_shapes(times.shape, *(centre.shape[:-1] for _, centre, _, _ in entries))
    return ObstacleSet(tuple(name for name, _, _, _ in entries),
                       torch.stack([centre.expand(*batch, 3) for _, centre, _, _ in entries], -2),
                       torch.stack([rotation.expand(*batch, 3, 3) for _, _, rotation, _ in entries], -3),
                       torch.tensor([size for _, _, _, size in entries], **to).reshape(len(entries), 3))


# --------------------------------------------------------------------------------------------------
# Pairs and distances


@dataclasses.dataclass(frozen=True)
class CollisionPairs:
    """Which robot sphere is checked against which obstacle, ``[P]``: ``sphere`` (index into the model's
    spheres), ``obstacle`` (index into the obstacle set), their names ``part``/``obstacle_name`` for
    reports, and ``active`` ([P], or [..., P] to switch pairs per batch entry and knot): an inactive pair
    has distance +inf and a zero Jacobian. Made by `CollisionModel.pairs`."""

    sphere: torch.Tensor
    obstacle: torch.Tensor
    part: tuple[str, ...]
    obstacle_name: tuple[str, ...]
    active: torch.Tensor

    def select(self, parts: Sequence[str] | None = None, obstacles: Sequence[str] | None = None) -> torch.Tensor:
        """[P] bool: the pairs of ``parts`` (default: any) against ``obstacles`` (default: any)."""
        chosen = [(parts is None or p in parts) and (obstacles is None or o in obstacles)
                  for p, o in zip(self.part, self.obstacle_name)]
        return torch.tensor(chosen, dtype=torch.bool, device=self.sphere.device)

    def with_active(self, active: torch.Tensor) -> "CollisionPairs":
        """The same pairs with the mask ``active`` ([..., P] bool)."""
        if active.shape[-1:] != (len(self.part),):
            raise CollisionError(f"active must be [..., {len(self.part)}], got {list(active.shape)}")
        return dataclasses.replace(self, active=active.to(torch.bool))


def _local_distance(local: torch.Tensor, half: torch.Tensor, radius: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed distance [...] and unit normal [..., 3] (box axes) of spheres centred at ``local`` [..., 3]
    (box coordinates) to boxes of half size ``half`` [..., 3] (module docstring)."""
    magnitude = local.abs()
    gap = half - magnitude  # >= 0 on every axis inside
    outside = (magnitude - half).clamp_min(0.0)  # |x - clamp(x, -h, h)| per axis
    length = outside.norm(dim=-1, keepdim=True)
    inside = length == 0
    depth, face = gap.min(-1, keepdim=True)
    nearest_face = (torch.arange(3, device=local.device) == face).to(local.dtype)
    direction = torch.where(inside, nearest_face, outside / length.clamp_min(torch.finfo(local.dtype).tiny))
    return torch.where(inside, -depth, length)[..., 0] - radius, torch.copysign(direction, local)


def sphere_box_distance(centre: torch.Tensor, radius: torch.Tensor, box_centre: torch.Tensor,
                        box_rotation: torch.Tensor, box_size: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact signed distance d [...] (m; negative: penetration depth) between spheres (centre [..., 3],
    radius [...]) and boxes (box_centre [..., 3], box_rotation [..., 3, 3], full extent box_size [..., 3]),
    and the unit normal n = dd/dcentre [..., 3] (module docstring). Inputs broadcast."""
    local = ((centre - box_centre)[..., :, None] * box_rotation).sum(-2)  # R^T (c - o)
    distance, normal = _local_distance(local, box_size / 2, radius)
    return distance, (box_rotation * normal[..., None, :]).sum(-1)


def _kinematics(model: CollisionModel, q: torch.Tensor):
    """World sphere centres [..., S, 3], joint axes z [..., n, 3] and joint origins p [..., n, 3]."""
    rotations, positions = body_poses(model.robot, q)  # base frame, [..., n, 3, 3] and [..., n, 3]
    batch = positions.shape[:-2]
    eye = torch.eye(3, dtype=positions.dtype, device=positions.device).expand(*batch, 1, 3, 3)
    rotations = torch.cat((rotations, eye), -3)  # the fixed base (body -1) appended as body n
    positions = torch.cat((positions, torch.zeros_like(positions[..., :1, :])), -2)
    body = torch.where(model.sphere_body < 0, model.robot.nq, model.sphere_body)
    local = (rotations[..., body, :, :] * model.sphere_centre[:, None, :]).sum(-1) + positions[..., body, :]
    base_rotation, base_position = model.base[:3, :3], model.base[:3, 3]
    centres = local @ base_rotation.T + base_position
    axes = (rotations[..., :-1, :, :] * model.robot.axis[:, None, :]).sum(-1) @ base_rotation.T
    origins = positions[..., :-1, :] @ base_rotation.T + base_position
    return centres, axes, origins


def signed_distances(model: CollisionModel, obstacles: ObstacleSet, pairs: CollisionPairs, q: torch.Tensor,
                     margin=0.0, jacobian: bool = False):
    """Signed distances d [..., P] (m) of the pairs' spheres to their obstacles at q [..., n], less
    ``margin`` (m, >= 0: a float, [P] or [..., P]; the distance of the spheres grown by it); with
    ``jacobian=True`` also dd/dq [..., P, n] (module docstring). Inactive pairs: +inf and zeros.

    The leading dimensions of q, the obstacles, ``pairs.active`` and ``margin`` broadcast; they are
    evaluated ``CHUNK`` knot-pairs at a time."""
    margin = torch.as_tensor(margin, **_like(model.robot))
    if not bool((torch.isfinite(margin) & (margin >= 0)).all()):
        raise CollisionError(f"margin must be finite and >= 0 m, got {margin.tolist()}")
    if not isinstance(q, torch.Tensor):
        q = torch.as_tensor(q, **_like(model.robot))
    count = len(pairs.part)
    margin = margin.expand(count) if margin.ndim == 0 else margin
    batch = torch.broadcast_shapes(q.shape[:-1], obstacles.centre.shape[:-2], pairs.active.shape[:-1], margin.shape[:-1])
    inputs = [(q, 1), (obstacles.centre, 2), (obstacles.rotation, 3), (pairs.active, 1), (margin, 1)]
    # per knot: [M, ...] rows over the flattened batch; the same at every knot: as they are
    inputs = [(value if value.ndim == tail else value.expand(*batch, *value.shape[-tail:]).reshape(-1, *value.shape[-tail:]),
               tail) for value, tail in inputs]
    step = max(1, CHUNK // max(count, 1))
    chunks = [_evaluate(model, obstacles.size, pairs, *(value[start:start + step] if value.ndim > tail else value
                                                        for value, tail in inputs), jacobian=jacobian)
              for start in range(0, max(1, math.prod(batch)), step)]
    distance = torch.cat([chunk[0] for chunk in chunks]).reshape(*batch, count)
    if not jacobian:
        return distance
    return distance, torch.cat([chunk[1] for chunk in chunks]).reshape(*batch, count, model.robot.nq)


def _evaluate(model: CollisionModel, size: torch.Tensor, pairs: CollisionPairs, q: torch.Tensor, centre: torch.Tensor,
              rotation: torch.Tensor, active: torch.Tensor, margin: torch.Tensor, jacobian: bool):
    """`signed_distances` on rows: q [M, n] or [n], obstacle centres [M, O, 3] or [O, 3] and rotations
    [M, O, 3, 3] or [O, 3, 3], active and margin [M, P] or [P]. Returns d [M or 1, P] (and dd/dq)."""
    centres, axes, origins = _kinematics(model, q)
    count = rotation.shape[-3]
    # every sphere centre in every obstacle's axes, R_o^T (c_s - o_o), as one product: [..., S * O, 3]
    projected = torch.einsum("...sk,...okj->...soj", centres, rotation).flatten(-3, -2)
    origin = torch.einsum("...ok,...okj->...oj", centre, rotation)
    local = projected[..., pairs.sphere * count + pairs.obstacle, :] - origin[..., pairs.obstacle, :]
    distance, normal = _local_distance(local, size[pairs.obstacle] / 2, model.sphere_radius[pairs.sphere])
    axes_of_pair = rotation[..., pairs.obstacle, :, :]
    normal = (normal[..., 0:1] * axes_of_pair[..., 0]).addcmul_(normal[..., 1:2], axes_of_pair[..., 1]) \
        .addcmul_(normal[..., 2:3], axes_of_pair[..., 2])  # R n, world axes
    distance = torch.where(active, distance - margin, torch.inf).reshape(-1, len(pairs.part))
    if not jacobian:
        return distance, None
    sphere = centres[..., pairs.sphere, :]
    line = torch.cat((torch.linalg.cross(sphere, normal), normal), -1)  # (c x n, n) [..., P, 6]
    screws = torch.cat((axes, torch.linalg.cross(origins, axes)), -1).transpose(-1, -2)  # (z_j; p_j x z_j) [..., 6, n]
    gradient = line @ screws * (model.sphere_chain[pairs.sphere] & active[..., None])
    return distance, gradient.reshape(-1, *gradient.shape[-2:])


# --------------------------------------------------------------------------------------------------
# The clearance of a plan


class Clearance(NamedTuple):
    """The least signed distance of a plan (m), the robot part (URDF link, or the held box's name) and the
    obstacle it is between, and the plan time (s) of the knot."""

    distance: float
    link: str
    obstacle: str
    t: float


def _contact_runs(distance: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """[K, ...] bool: the knots of the unbroken runs from the first and from the last knot on which
    ``low <= distance <= high``."""
    touching = ((distance >= low) & (distance <= high)).to(torch.int8)
    return (touching.cumprod(0) | touching.flip(0).cumprod(0).flip(0)).to(torch.bool)


def _scene_pose(scene: Scene, name: str, time: float, **to) -> torch.Tensor:
    """A box's pose [7] (position, quaternion w, x, y, z) where the scene has it at ``time``."""
    yaw = scene.box(name).yaw
    return torch.tensor((*scene.box_position_at(name, time), *yaw_quaternion(yaw)), **to)


def _held_box_frames(model: CollisionModel, q: torch.Tensor, recorded: torch.Tensor | None,
                     start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations [K, 3, 3] and centres [K, 3] of a held box: its ``recorded`` poses [K, 7], else fixed
    to the TCP where it is at the first knot (``start`` [7])."""
    if recorded is not None:
        return quaternion_to_matrix(recorded[:, 3:]), recorded[:, :3]
    tcp = model.base @ frame_pose(model.robot, q, model.robot.tcp_frame)  # [K, 4, 4]
    grasp = torch.linalg.inv(tcp[0])
    grasp_rotation = grasp[:3, :3] @ quaternion_to_matrix(start[3:])
    grasp_position = grasp[:3, :3] @ start[:3] + grasp[:3, 3]
    return tcp[:, :3, :3] @ grasp_rotation, (tcp[:, :3, :3] @ grasp_position[:, None])[..., 0] + tcp[:, :3, 3]


def min_clearance(plan, scene: Scene, robot: RobotModel | None = None,
                  max_overshoot: float = DEFAULT_MAX_OVERSHOOT,
                  contact_tolerance: float = CONTACT_TOLERANCE) -> Clearance:
    """The least signed distance, over every knot of a plan (a `sydebo.trajectory.RunData` or anything
    `as_rundata` accepts), between the robot and the scene, with the part, obstacle and time.

    At each knot the robot's spheres on moving bodies (URDF spheres and box covers, ``max_overshoot``) are
    checked against every obstacle of `scene_obstacles`. A box is where the segment records it
    (``object_poses``), else where the plan last recorded it, else where the scene has it at that time.
    The box a segment holds (``held_object``) is part of the robot then: its cover at its recorded poses
    (without them, fixed to the TCP where it is at the first knot) against every other obstacle, except on
    the unbroken runs of knots from the segment's first and from its last knot on which it is within
    ``contact_tolerance`` of an obstacle and not deeper than its cover's overshoot plus that (it is lifted
    off or set down there). The fingers (``FINGER_LINKS``) are not checked against the boxes the segment's
    action names: they straddle the box they grasp and touch the box they push.
    """
    if not contact_tolerance >= 0:
        raise CollisionError(f"contact_tolerance must be >= 0 m, got {contact_tolerance}")
    run = as_rundata(plan)
    robot = robot or load_robot(scene.robot.model)
    to = _like(robot)
    model = load_collision_model(robot, base_pose(scene, **to), max_overshoot)
    box_names = {box.name for box in scene.boxes}
    last: dict[str, torch.Tensor] = {}  # box -> its last recorded pose [7]
    best = Clearance(math.inf, "", "", math.nan)
    for segment in run.segments:
        t = torch.as_tensor(segment.t, **to)
        q = torch.as_tensor(segment.q, **to)
        recorded = {name: torch.as_tensor(pose, **to) for name, pose in segment.object_poses.items()}
        poses = {name: pose.expand(len(t), 7) for name, pose in last.items()} | recorded
        held = segment.held_object
        obstacles = scene_obstacles(scene, poses, t, exclude=() if held is None else (held,), **to)
        named = (box_names & set(segment.action.strip("()").split())) | ({held} if held else set())
        pairs = model.pairs(obstacles)
        pairs = pairs.with_active(~pairs.select(FINGER_LINKS, sorted(named)))
        candidates = [(signed_distances(model, obstacles, pairs, q), pairs.part, pairs.obstacle_name)]
        if held is not None:
            start = last[held] if held in last else _scene_pose(scene, held, float(t[0]), **to)
            rotation, position = _held_box_frames(model, q, recorded.get(held), start)
            local, radius, overshoot = box_sphere_cover(scene.box(held).size, max_overshoot)
            spheres = (rotation[:, None] @ local.to(**to)[:, :, None])[..., 0] + position[:, None]  # [K, M, 3]
            distance = sphere_box_distance(spheres[:, :, None], torch.tensor(radius, **to), obstacles.centre[:, None],
                                           obstacles.rotation[:, None], obstacles.size)[0].min(1).values  # [K, O]
            resting = _contact_runs(distance, -(overshoot + contact_tolerance), contact_tolerance)
            candidates.append((torch.where(resting, torch.inf, distance), (held,) * len(obstacles.names),
                               obstacles.names))
        for distance, parts, names in candidates:
            if distance.numel() == 0:
                continue
            k, p = divmod(int(distance.argmin()), distance.shape[1])
            if float(distance[k, p]) < best.distance:
                best = Clearance(float(distance[k, p]), parts[p], names[p], float(t[k]))
        last.update({name: pose[-1] for name, pose in recorded.items()})
    return best


__all__ = [
    "CHUNK",
    "CONTACT_TOLERANCE",
    "Clearance",
    "CollisionError",
    "CollisionModel",
    "CollisionPairs",
    "CollisionShape",
    "DEFAULT_MAX_OVERSHOOT",
    "FINGER_LINKS",
    "MAX_COVER_SPHERES",
    "ObstacleSet",
    "base_pose",
    "box_sphere_cover",
    "load_collision_model",
    "min_clearance",
    "scene_obstacles",
    "sphere_box_distance",
    "signed_distances",
]
