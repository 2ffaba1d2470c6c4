"""Scenes: the physical set-up of a sorting task (robot base, tables or belt, bins, boxes).

Frames and units, used throughout:

* All poses are in the **world frame**: x points forward from the robot, y to its left, z up. Lengths are
  in metres, angles in radians, velocities in m/s, times in seconds.
* A box's ``position`` is the world position of its **centre**; ``yaw`` rotates its own frame about the
  world z axis, and ``size`` is its full extent along its own x, y, z axes. A box at rest sits on a
  support surface, so its centre is at ``surface.top_z + size[2] / 2``.
* Boxes on a belt are given at time 0 and move with the belt's constant velocity
  (:meth:`Scene.box_position_at`).
* Tables and the belt are horizontal slabs: ``centre`` is the world xy of the middle of their top
  face, ``size`` its extent along the surface's own x and y, ``top_z`` the height of the top face.
* A bin's ``centre`` is the world xy of the middle of its bottom, ``bottom_z`` the height of that
  bottom, ``size`` the bin's outer extent (depth, width, height) in its own frame; its bottom and four
  walls are ``BIN_WALL`` thick, inside that extent (:meth:`Bin.parts`).
* An ``Obstacle`` is a solid box that takes no part in the task (a pillar, a shelf, a fixture): ``centre``
  (world, m) of the box, ``size`` its full extent, ``yaw`` about world z.

Built-in scenes live in ``data/scenes/<name>.yaml`` (the paper's clutter and conveyor set-ups); the
generators below make scenes of N boxes for the scalability benchmark.

Scene files are read by the package's settings loader (`sydebo.config.load`): the dataclasses below are
the YAML layout, each key checked for its type, finite value and range, unknown keys refused. A scene is
then checked as a whole (`Scene` on construction, built in code or loaded): names unique and usable in
PDDL, at least one box, every box resting on a surface it can be picked from, no two solids (tables,
belt, bins, boxes, obstacles) overlapping, sorting rules naming destinations of the scene. Every failure
is a `SceneError` naming the file, the YAML line, the key path and what was expected.
"""

from __future__ import annotations

import functools
import math
import typing
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence

import numpy as np
import yaml

from .config import build, check_value, read_yaml, setting, to_mapping, validate
from .datafiles import DATA_DIR, ROBOTS_DIR, is_file, resolve
from .errors import ConfigError

SCENES_DIR = DATA_DIR / "scenes"

Colour = Literal["red", "black"]
TableRole = Literal["init", "goal", "free", "robot"]
COLOURS: tuple[str, ...] = typing.get_args(Colour)
TABLE_ROLES: tuple[str, ...] = typing.get_args(TableRole)

# How far a box bottom may sit from its support's top face and still count as resting on it (m).
REST_TOLERANCE = 2e-3
# Boxes may touch; they overlap when they interpenetrate by more than this (m).
OVERLAP_TOLERANCE = 1e-6
# Every coordinate and size of a scene lies within this (m): a work cell, not a planet.
MAX_EXTENT = 1000.0
# Thickness of a bin's bottom and walls (m).
BIN_WALL = 0.01

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]


class SceneError(ConfigError):
    """A scene that is malformed or inconsistent: a wrong type, an unknown colour, overlapping solids, a box
    in mid-air, ... Loaded from YAML it names the file, the line, the key path (``boxes[3].size``) and what
    was expected (the parts of `sydebo.errors.ConfigError`)."""


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------
def axes_xy(yaw: float) -> np.ndarray:
    """The x and y axes of a frame rotated by ``yaw`` about world z, in world xy, as rows."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s], [-s, c]])


@dataclass(frozen=True)
class OrientedBox:
    """A solid box whose own z axis is the world z axis.

    ``centre`` (world, m), ``size`` (full extent along its own axes, m) and ``yaw`` (rad about world z).
    """

    centre: Vec3
    size: Vec3
    yaw: float = 0.0

    def axes_xy(self) -> np.ndarray:
        """The box's own x and y axes in world xy, as rows of a 2x2 array."""
        return axes_xy(self.yaw)

    def corners_xy(self) -> np.ndarray:
        """The four footprint corners in world xy, shape (4, 2)."""
        half = np.array(self.size[:2]) / 2
        signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]])
        return np.array(self.centre[:2]) + (signs * half) @ self.axes_xy()

    def z_range(self) -> tuple[float, float]:
        return self.centre[2] - self.size[2] / 2, self.centre[2] + self.size[2] / 2

    def overlaps(self, other: "OrientedBox", tolerance: float = OVERLAP_TOLERANCE) -> bool:
        """True when the two solids share a volume thicker than ``tolerance`` (touching is not overlap).

        Separating-axis test: the vertical axis plus the two footprint axes of each box.
        """
        (lo_a, hi_a), (lo_b, hi_b) = self.z_range(), other.z_range()
        if min(hi_a, hi_b) - max(lo_a, lo_b) <= tolerance:
            return False
        corners_a, corners_b = self.corners_xy(), other.corners_xy()
        for axis in np.vstack([self.axes_xy(), other.axes_xy()]):
            proj_a, proj_b = corners_a @ axis, corners_b @ axis
            if min(proj_a.max(), proj_b.max()) - max(proj_a.min(), proj_b.min()) <= tolerance:
                return False
        return True


# --------------------------------------------------------------------------------------------
# Scene parts
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Robot:
    """The arm's base. ``position`` is the world position of the base frame (the first joint's mount),
    ``yaw`` its heading; ``reach`` the horizontal distance from the base axis within which the gripper
    can place an object (IIWA7: about 0.8 m, notes §4.6)."""

    name: str = setting("identifier", default="iiwa")
    model: str = setting("not_empty", default="iiwa7")
    position: Vec3 = setting("finite_entries", default=(0.0, 0.0, 0.0))
    yaw: float = setting("finite", default=0.0)
    reach: float = setting("positive", default=0.8)

    def __post_init__(self) -> None:
        validate(self, SceneError)
        urdf = resolve(self.model, ROBOTS_DIR, "robot model", functools.partial(SceneError, key="model"), suffix=".urdf")
        if not is_file(urdf):
            raise SceneError(key="model", expected="a robot of data/robots/ or a URDF file", got=self.model)

    def forward_xy(self) -> np.ndarray:
        """The base frame's x axis in world xy: the direction a side approach travels."""
        return np.array([math.cos(self.yaw), math.sin(self.yaw)])


@dataclass(frozen=True, kw_only=True)
class Surface:
    """A horizontal slab objects rest on (see the module docstring for the frame)."""

    name: str = setting("identifier")
    centre: Vec2 = setting("finite_entries")
    size: Vec2 = setting("positive_entries")
    top_z: float = setting("finite")
    yaw: float = setting("finite", default=0.0)
    thickness: float = setting("positive", default=0.02)

    def __post_init__(self) -> None:
        validate(self, SceneError)

    def contains_xy(self, xy: Sequence[float]) -> bool:
        """Whether a world xy point lies over the top face."""
        local = (np.asarray(xy, dtype=float) - self.centre) @ axes_xy(self.yaw).T
        return bool(np.all(np.abs(local) <= np.array(self.size) / 2 + 1e-9))

    def solid(self) -> OrientedBox:
        """The slab: ``thickness`` under the top face."""
        return OrientedBox((*self.centre, self.top_z - self.thickness / 2), (*self.size, self.thickness), self.yaw)


@dataclass(frozen=True, kw_only=True)
class Table(Surface):
    """A table. ``role``: ``init`` (where the clutter starts), ``goal``, ``free`` (where obstructing
    boxes are put away) or ``robot`` (the robot's own mount, never a PDDL object)."""

    role: TableRole

    def column(self) -> OrientedBox:
        """The table as one solid from the floor (z = 0) to its top: what the arm must keep clear of (nothing
        reaches under a table, and a thin slab lets a sphere pushed halfway into it out through its underside)."""
        return OrientedBox((*self.centre, self.top_z / 2), (*self.size, self.top_z), self.yaw)


@dataclass(frozen=True, kw_only=True)
class Belt(Surface):
    """A conveyor belt moving every box on it with the constant horizontal world ``velocity`` (m/s)."""

    velocity: Vec3 = setting("finite_entries")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.velocity[2] != 0:
            raise SceneError(key="velocity", expected="a horizontal velocity [vx, vy, 0]", got=list(self.velocity))


@dataclass(frozen=True)
class Bin:
    """An open bin (see the module docstring for its frame)."""

    name: str = setting("identifier")
    centre: Vec2 = setting("finite_entries")
    bottom_z: float = setting("finite")
    size: Vec3 = setting("positive_entries")
    yaw: float = setting("finite", default=0.0)

    def __post_init__(self) -> None:
        validate(self, SceneError)
        depth, width, height = self.size
        if min(depth, width) <= 2 * BIN_WALL or height <= BIN_WALL:
            raise SceneError(key="size", expected=f"an outer size that holds its {BIN_WALL} m walls (depth and "
                             f"width > {2 * BIN_WALL} m, height > {BIN_WALL} m)", got=list(self.size))

    @property
    def rim_z(self) -> float:
        return self.bottom_z + self.size[2]

    def solid(self) -> OrientedBox:
        return OrientedBox((*self.centre, self.bottom_z + self.size[2] / 2), self.size, self.yaw)

    def parts(self) -> dict[str, OrientedBox]:
        """The bottom and the four walls, ``BIN_WALL`` thick inside the outer size, in the bin's own frame
        (origin at the middle of the bottom, x along depth, y along width; the boxes' yaw is 0 there)."""
        depth, width, height = self.size
        wall = BIN_WALL
        return {
            "bottom": OrientedBox((0.0, 0.0, wall / 2), (depth, width, wall)),
            "wall_x+": OrientedBox((depth / 2 - wall / 2, 0.0, height / 2), (wall, width, height)),
            "wall_x-": OrientedBox((-depth / 2 + wall / 2, 0.0, height / 2), (wall, width, height)),
            "wall_y+": OrientedBox((0.0, width / 2 - wall / 2, height / 2), (depth, wall, height)),
            "wall_y-": OrientedBox((0.0, -width / 2 + wall / 2, height / 2), (depth, wall, height)),
        }


@dataclass(frozen=True)
class Box:
    """A box to sort. ``target`` optionally fixes its destination (a table or bin name) where the
    scene's colour rule alone would choose differently; it must be one the rule allows."""

    name: str = setting("identifier")
    colour: Colour
    size: Vec3 = setting("positive_entries")
    position: Vec3 = setting("finite_entries")
    yaw: float = setting("finite", default=0.0)
    target: str | None = None

    def __post_init__(self) -> None:
        validate(self, SceneError)

    def solid(self) -> OrientedBox:
        return OrientedBox(self.position, self.size, self.yaw)


# --------------------------------------------------------------------------------------------
# Box catalogue: the authors' box models (notes §6.3), matched by size
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoxBody:
    """A box's rigid-body parameters: ``mass`` (kg), principal ``inertia`` about its centre (kg m²,
    box axes) and ``size`` (m, full extents along its own x, y, z)."""

    mass: float
    inertia: Vec3
    size: Vec3

    @classmethod
    def uniform(cls, mass: float, size: Sequence[float]) -> "BoxBody":
        """A solid cuboid of uniform density."""
        a, b, c = size
        return cls(mass, (mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12),
                   tuple(size))


RED_BLOCK_SIZE: Vec3 = (0.06, 0.06, 0.17)
BLACK_BOX_SIZE: Vec3 = (0.065, 0.055, 0.17)
LARGE_BOX_SIZE: Vec3 = (0.18, 0.18, 0.2)
RED_BLOCK = BoxBody(0.1, (3.6e-4, 6.15e-5, 3.6e-4), RED_BLOCK_SIZE)
BLACK_BOX = BoxBody.uniform(0.122, BLACK_BOX_SIZE)  # the authors give its mass only
LARGE_BOX = BoxBody(1.0, (3.63e-4, 3.63e-4, 6e-5), LARGE_BOX_SIZE)
KNOWN_BOXES = (RED_BLOCK, BLACK_BOX, LARGE_BOX)
FALLBACK_BOX_DENSITY = 500.0  # kg/m^3 of a box whose size matches none of the known boxes


def box_body(size: Sequence[float], density: float = FALLBACK_BOX_DENSITY) -> BoxBody:
    """The known box of this size (a scene box's ``size``), else a uniform box of ``density``."""
    for box in KNOWN_BOXES:
        if np.allclose(box.size, size, atol=1e-6):
            return box
    return BoxBody.uniform(density * float(np.prod(size)), tuple(size))


@dataclass(frozen=True)
class Obstacle:
    """A solid box in the scene that takes no part in the task (see the module docstring for its frame)."""

    name: str = setting("identifier")
    centre: Vec3 = setting("finite_entries")
    size: Vec3 = setting("positive_entries")
    yaw: float = setting("finite", default=0.0)

    def __post_init__(self) -> None:
        validate(self, SceneError)

    def solid(self) -> OrientedBox:
        return OrientedBox(self.centre, self.size, self.yaw)


@dataclass(frozen=True)
class Scene:
    """A complete sorting set-up. ``sorting`` maps each colour to the destinations (table or bin
    names) its boxes go to; an empty list means boxes of that colour have no goal of their own and are
    only moved (to a free table) when they are in the way. Validated on construction (the module
    docstring says what is checked)."""

    name: str = setting("not_empty")
    robot: Robot
    boxes: tuple[Box, ...] = setting("not_empty")
    sorting: Mapping[str, tuple[str, ...]]
    tables: tuple[Table, ...] = ()
    belt: Belt | None = None
    bins: tuple[Bin, ...] = ()
    description: str = ""
    obstacles: tuple[Obstacle, ...] = ()

    def __post_init__(self) -> None:
        validate(self, SceneError)
        _validate(self)

    # -- look-ups --------------------------------------------------------------------------
    @property
    def scenario(self) -> str:
        """``"conveyor"`` when the scene has a belt, else ``"sorting"`` (sorting in clutter)."""
        return "conveyor" if self.belt is not None else "sorting"

    def box(self, name: str) -> Box:
        for box in self.boxes:
            if box.name == name:
                return box
        raise KeyError(f"scene {self.name!r} has no box {name!r}")

    def surfaces(self) -> tuple[Surface, ...]:
        return self.tables + ((self.belt,) if self.belt is not None else ())

    def support_of(self, box: Box) -> Surface:
        """The surface the box rests on (its bottom on the top face, its centre over it)."""
        surface = self._resting_surface(box)
        if surface is None:
            raise SceneError(f"scene {self.name!r}: {_not_resting(box)}")
        return surface

    def _resting_surface(self, box: Box) -> Surface | None:
        bottom = box.position[2] - box.size[2] / 2
        for surface in self.surfaces():
            if abs(bottom - surface.top_z) <= REST_TOLERANCE and surface.contains_xy(box.position[:2]):
                return surface
        return None

    def tables_with_role(self, role: str) -> tuple[Table, ...]:
        return tuple(table for table in self.tables if table.role == role)

    def box_position_at(self, name: str, time: float) -> Vec3:
        """World position of a box's centre at ``time`` (s), assuming it has not been touched: boxes on
        the belt move with it at constant velocity, others stay put."""
        box = self.box(name)
        if self.belt is None or self.support_of(box) is not self.belt:
            return box.position
        return tuple(p + v * time for p, v in zip(box.position, self.belt.velocity))

    def is_reachable(self, bin_: Bin) -> bool:
        """A bin is reachable when the nearest point of its footprint lies within the robot's reach
        (horizontal distance from the base axis); bins beyond it can only be thrown into."""
        centre = np.array(bin_.centre)
        base = np.array(self.robot.position[:2])
        # Nearest footprint point: clamp the base into the footprint in the bin's own frame.
        axes = bin_.solid().axes_xy()
        local = np.clip((base - centre) @ axes.T, -np.array(bin_.size[:2]) / 2, np.array(bin_.size[:2]) / 2)
        nearest = centre + local @ axes
        return float(np.linalg.norm(nearest - base)) <= self.robot.reach

    def graspable(self, box: Box, open_width: float) -> bool:
        """A box fits the open gripper when its narrower horizontal side is at most ``open_width``;
        larger boxes can only be pushed."""
        return min(box.size[:2]) <= open_width

    def destination_names(self) -> set[str]:
        return {table.name for table in self.tables} | {bin_.name for bin_ in self.bins}


def _not_resting(box: Box) -> str:
    bottom = box.position[2] - box.size[2] / 2
    return f"box {box.name} (bottom at z={bottom:.4f} m, xy={box.position[:2]}) does not rest on any table or belt"


def _named_parts(scene: Scene) -> list[tuple[str, Any]]:
    """(key path, part) of every named part of the scene, in YAML order."""
    parts: list[tuple[str, Any]] = [("robot", scene.robot)]
    parts += [(f"tables[{i}]", table) for i, table in enumerate(scene.tables)]
    parts += [("belt", scene.belt)] if scene.belt is not None else []
    parts += [(f"bins[{i}]", bin_) for i, bin_ in enumerate(scene.bins)]
    parts += [(f"boxes[{i}]", box) for i, box in enumerate(scene.boxes)]
    parts += [(f"obstacles[{i}]", obstacle) for i, obstacle in enumerate(scene.obstacles)]
    return parts


def _validate(scene: Scene) -> None:
    """The rules that involve several parts (the module docstring); each error names the key path."""
    parts = _named_parts(scene)
    for key, part in parts:
        for field in fields(part):
            value = getattr(part, field.name)
            if isinstance(value, (int, float, tuple)) and np.max(np.abs(value), initial=0.0) > MAX_EXTENT:
                raise SceneError(key=f"{key}.{field.name}", expected=f"values within +-{MAX_EXTENT:g} (m, m/s, rad)",
                                 got=list(value) if isinstance(value, tuple) else value)
    first: dict[str, str] = {}
    for key, part in parts:
        if part.name in first:
            raise SceneError(f"the name {part.name!r} is taken by {first[part.name]}", key=f"{key}.name")
        first[part.name] = key
    for i, box in enumerate(scene.boxes):
        surface = scene._resting_surface(box)
        if surface is None:
            raise SceneError(_not_resting(box), key=f"boxes[{i}].position")
        if isinstance(surface, Table) and (surface.role == "robot" or scene.belt is not None):
            where = "the robot's own mount" if surface.role == "robot" else "a table of a conveyor scene (boxes start on the belt)"
            raise SceneError(f"box {box.name} rests on {surface.name}, {where}", key=f"boxes[{i}].position")
    _check_overlaps(scene, parts)
    # Destinations are bins on a conveyor, tables (but the robot's) in clutter: the PDDL problem's objects.
    if scene.belt is not None:
        destinations = {bin_.name for bin_ in scene.bins}
        kind = "a bin of this conveyor scene"
    else:
        destinations = {table.name for table in scene.tables if table.role != "robot"}
        kind = "a table of this sorting scene (not the robot's)"
    for colour, targets in scene.sorting.items():
        if colour not in COLOURS:
            raise SceneError(key=f"sorting.{colour}", expected=f"a rule for one of {list(COLOURS)}", got=colour)
        for j, target in enumerate(targets):
            if target not in destinations:
                raise SceneError(key=f"sorting.{colour}[{j}]", expected=f"{kind}: one of {sorted(destinations)}",
                                 got=target)
    for i, box in enumerate(scene.boxes):
        allowed = scene.sorting.get(box.colour, ())
        if box.target is not None and box.target not in allowed:
            raise SceneError(key=f"boxes[{i}].target", expected=f"a destination the rule for {box.colour} boxes "
                             f"allows: one of {list(allowed)}", got=box.target)


def _check_overlaps(scene: Scene, parts: list[tuple[str, Any]]) -> None:
    """No two solids interpenetrate by more than OVERLAP_TOLERANCE; a box may sink into a surface by up to
    REST_TOLERANCE (it rests on it)."""
    solids = [(key, part, part.solid()) for key, part in parts if key != "robot"]
    centres = np.array([solid.centre for _, _, solid in solids]).reshape(-1, 3)
    radii = np.array([np.linalg.norm(solid.size) / 2 for _, _, solid in solids])
    # Only pairs whose bounding spheres meet need the exact test.
    close = np.linalg.norm(centres[:, None] - centres[None], axis=-1) < radii[:, None] + radii[None]
    for i, j in zip(*np.nonzero(np.triu(close, k=1))):
        (key_a, a, solid_a), (key_b, b, solid_b) = solids[i], solids[j]
        box_on_surface = isinstance(a, Surface) and isinstance(b, Box) or isinstance(a, Box) and isinstance(b, Surface)
        if solid_a.overlaps(solid_b, REST_TOLERANCE if box_on_surface else OVERLAP_TOLERANCE):
            raise SceneError(f"{b.name} overlaps {a.name} ({key_a})", key=key_b)


# --------------------------------------------------------------------------------------------
# YAML I/O
# --------------------------------------------------------------------------------------------
def load_scene(name_or_path: str | Path) -> Scene:
    """Load a built-in scene by name (``"clutter"``, ``"conveyor"``: ``data/scenes/<name>.yaml``) or a
    YAML file by path; a bad one raises `SceneError` with the file, line and key path."""
    path = resolve(name_or_path, SCENES_DIR, "scene", SceneError)
    return scene_from_dict(read_yaml(path, SceneError), source=str(path))


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write a scene as YAML (loads back equal with :func:`load_scene`)."""
    with open(path, "w", encoding="utf-8") as stream:
        yaml.safe_dump(scene_to_dict(scene), stream, sort_keys=False, default_flow_style=None)


def scene_from_dict(data: Mapping[str, Any], source: str | None = None) -> Scene:
    """A scene from its YAML mapping (the layout of the dataclasses above); ``source`` names it in errors."""
    return build(Scene, data, source, SceneError)


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """The scene as plain YAML values (`scene_from_dict` reads it back equal); parts it lacks are left out."""
    data = to_mapping(scene)
    for key in ("belt", "obstacles"):
        if not data[key]:
            del data[key]
    for box in data["boxes"]:
        if box["target"] is None:
            del box["target"]
    return data


# --------------------------------------------------------------------------------------------
# Generators for the scalability experiment
# --------------------------------------------------------------------------------------------
# Generated layouts. Within a group, boxes stand in a row along the robot's forward axis, ROW_PITCH
# apart: close enough that each one sits in the side-approach corridor of the next one out, far enough
# that it does not reach the one after that. Groups stand GROUP_GAP (x) / LANE_PITCH (y) apart, clear
# of every approach volume of their neighbours (see sydebo.symbolic.obstruction).
ROW_PITCH = 0.10
GROUP_GAP = 0.30
LANE_PITCH = 0.22
BELT_PITCH = 0.45  # along the belt, between groups (the paper's blocks are 0.45-0.65 m apart)
BELT_LANE_PITCH = 0.15  # across the belt, within a group (the paper's box_1/box_2 pair)
JITTER = 0.005  # seeded positional noise, small against every margin above


def _group_sizes(n_boxes: int, group_size: int, seed: int) -> list[int]:
    """The generators' arguments checked (`ConfigError` naming the argument); the sizes of the groups."""
    check_value("n_boxes", n_boxes, int, "at_least_one")
    check_value("group_size", group_size, int, "at_least_one")
    check_value("seed", seed, int, "seed")
    full, rest = divmod(n_boxes, group_size)
    return [group_size] * full + ([rest] if rest else [])


def generate_clutter_scene(n_boxes: int, seed: int = 0, group_size: int = 1) -> Scene:
    """A clutter scene of ``n_boxes`` boxes in obstruction groups of ``group_size``.

    Each group is one red box (the goal) with ``group_size - 1`` black boxes in a row in front of it,
    between it and the robot, so that each blocks the next one's approach: a chain. ``group_size=1``
    makes every box a decoupled red goal; larger groups couple more boxes per subtask. Groups are laid
    out on a grid over one large init table (sized to fit; reach is ignored, this is for the symbolic
    benchmark). ``seed`` jitters positions by a few millimetres without changing the pattern.
    """
    sizes = _group_sizes(n_boxes, group_size, seed)
    rng = np.random.default_rng(seed)
    lanes = max(1, math.ceil(math.sqrt(len(sizes))))
    depth = group_size * ROW_PITCH + GROUP_GAP
    table_top = 0.736  # as in the built-in clutter scene
    boxes = []
    for group, members in enumerate(sizes):
        row, lane = divmod(group, lanes)
        far_x = 0.6 + row * depth + (group_size - 1) * ROW_PITCH
        y = (lane - (lanes - 1) / 2) * LANE_PITCH
        for k in range(members):  # k = 0 is the red goal box, furthest from the robot
            size = RED_BLOCK_SIZE if k == 0 else BLACK_BOX_SIZE
            dx, dy = (float(v) for v in rng.uniform(-JITTER, JITTER, size=2))
            boxes.append(
                Box(
                    name=f"box_{len(boxes)}",
                    colour="red" if k == 0 else "black",
                    size=size,
                    position=(far_x - k * ROW_PITCH + dx, y + dy, table_top + size[2] / 2),
                )
            )
    rows = math.ceil(len(sizes) / lanes)
    length_x = rows * depth + 0.1  # from 0.1 m before the nearest row to past the farthest one
    width_y = lanes * LANE_PITCH
    tables = (
        Table(name="table_0", role="init", centre=(0.5 + length_x / 2, 0.0), size=(length_x, width_y), top_z=table_top),
        Table(name="table_1", role="goal", centre=(0.0, width_y / 2 + 0.4), size=(0.7112, 0.762), top_z=table_top),
        Table(name="table_2", role="free", centre=(0.0, -width_y / 2 - 0.4), size=(0.7112, 0.762), top_z=table_top),
    )
    return Scene(
        name=f"clutter_{n_boxes}_g{group_size}_s{seed}",
        description=f"generated clutter: {n_boxes} boxes in obstruction chains of {group_size} (seed {seed})",
        robot=Robot(position=(-0.2, 0.0, 0.7645)),
        tables=tables,
        boxes=tuple(boxes),
        sorting={"red": ("table_1",), "black": ()},
    )


def generate_conveyor_scene(n_boxes: int, seed: int = 0, group_size: int = 1, first_y: float = -0.5) -> Scene:
    """A conveyor scene like the paper's: ``n_boxes`` small boxes (red and black alternating by group)
    on a belt at 0.033 m/s, in groups of ``group_size`` that arrive side by side (the nearer box blocks
    the side approach to the farther one, like the paper's box_1/box_2), the first group at ``first_y``
    (m; further upstream, the robot waits longer for it, and an error in the belt's speed grows into a
    larger miss). Bins as in the built-in scene.
    """
    sizes = _group_sizes(n_boxes, group_size, seed)
    if group_size > 2:
        raise ConfigError(key="group_size", expected="1 or 2: a 0.4 m belt fits at most two boxes side by side",
                          got=group_size)
    rng = np.random.default_rng(seed)
    base = load_scene("conveyor")
    # Stretch the belt so that it carries every group, from 5 m downstream of the robot on.
    upstream_end = -first_y + len(sizes) * BELT_PITCH + 5.0
    belt = replace(base.belt, centre=(base.belt.centre[0], (5.0 - upstream_end) / 2), size=(base.belt.size[0], 5.0 + upstream_end))
    boxes = []
    for group, members in enumerate(sizes):
        y = first_y - group * BELT_PITCH
        colour = "red" if group % 2 == 0 else "black"
        for k in range(members):  # k = 0 is the far lane
            size = RED_BLOCK_SIZE if colour == "red" else BLACK_BOX_SIZE
            dx, dy = (float(v) for v in rng.uniform(-JITTER, JITTER, size=2))
            x = belt.centre[0] + (BELT_LANE_PITCH / 2 if members > 1 else 0.0) - k * BELT_LANE_PITCH
            boxes.append(
                Box(
                    name=f"box_{len(boxes)}",
                    colour=colour,
                    size=size,
                    position=(x + dx, y + dy, belt.top_z + size[2] / 2),
                )
            )
    return replace(
        base,
        name=f"conveyor_{n_boxes}_g{group_size}_s{seed}" + ("" if first_y == -0.5 else f"_y{first_y:g}"),
        description=f"generated conveyor: {n_boxes} boxes in side-by-side groups of {group_size} (seed {seed})",
        belt=belt,
        boxes=tuple(boxes),
    )


__all__ = [
    "BIN_WALL",
    "BLACK_BOX",
    "BLACK_BOX_SIZE",
    "Belt",
    "Bin",
    "Box",
    "BoxBody",
    "COLOURS",
    "FALLBACK_BOX_DENSITY",
    "KNOWN_BOXES",
    "LARGE_BOX",
    "LARGE_BOX_SIZE",
    "Obstacle",
    "OrientedBox",
    "RED_BLOCK",
    "RED_BLOCK_SIZE",
    "Robot",
    "Scene",
    "SceneError",
    "Surface",
    "Table",
    "box_body",
    "generate_clutter_scene",
    "generate_conveyor_scene",
    "load_scene",
    "save_scene",
    "scene_from_dict",
    "scene_to_dict",
]
