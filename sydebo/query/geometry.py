"""Frames and placement geometry for the query: homogeneous transforms (numpy, float64, world frame
unless a name says otherwise), gripper orientations, table slots, bin release points and ballistics.

Gripper frames follow the robot's end-effector convention (``sydebo.robot``): x is the approach axis
(the flange normal, pointing out of the gripper), y the fingers' closing axis, z = x × y.
"""

from __future__ import annotations

import math

import numpy as np

from sydebo.scenes import Bin, Scene, Surface, Table, axes_xy
from sydebo.spatial import yaw_pose

Z = np.array([0.0, 0.0, 1.0])


def transform(rotation: np.ndarray | None = None, position=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 homogeneous transform."""
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = rotation
    pose[:3, 3] = position
    return pose


def translated(pose: np.ndarray, offset_world) -> np.ndarray:
    """``pose`` moved by a world-frame offset: Trans(offset) ∘ pose."""
    return transform(position=offset_world) @ pose


def moved_along(pose: np.ndarray, offset_local) -> np.ndarray:
    """``pose`` moved by an offset in its own frame: pose ∘ Trans(offset)."""
    return pose @ transform(position=offset_local)


def inverse(pose: np.ndarray) -> np.ndarray:
    rotation = pose[:3, :3].T
    return transform(rotation, -rotation @ pose[:3, 3])


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(rotation: np.ndarray) -> float:
    """Heading of a frame's x axis projected on the world xy plane (its y axis where x is vertical)."""
    axis = rotation[:2, 0] if np.linalg.norm(rotation[:2, 0]) > 1e-6 else rotation[:2, 1] @ np.array([[0, -1], [1, 0]])
    return math.atan2(axis[1], axis[0])


def gripper_rotation(approach, closing) -> np.ndarray:
    """Gripper orientation with x along ``approach`` and y along ``closing`` (made orthogonal to x)."""
    x = np.asarray(approach, dtype=float)
    x = x / np.linalg.norm(x)
    y = np.asarray(closing, dtype=float) - np.dot(closing, x) * x
    y = y / np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


def horizontal_unit(vector) -> np.ndarray:
    """The xy part of a vector as a unit 3-vector (z = 0)."""
    v = np.array([vector[0], vector[1], 0.0])
    norm = np.linalg.norm(v)
    if norm < 1e-9:
        raise ValueError(f"vector {list(vector)} has no horizontal direction")
    return v / norm


def pitched(direction_h: np.ndarray, elevation: float) -> np.ndarray:
    """The horizontal unit ``direction_h`` raised by ``elevation`` (radians; negative points down)."""
    return math.cos(elevation) * direction_h + math.sin(elevation) * Z


def level_gripper(direction_h: np.ndarray, elevation: float = 0.0) -> np.ndarray:
    """Gripper pointing along the horizontal ``direction_h`` raised by ``elevation``, fingers closing
    horizontally (y = z_world × direction): the side-grasp, push, drop and throw orientation."""
    return gripper_rotation(pitched(direction_h, elevation), np.cross(Z, direction_h))


def upright(pose: np.ndarray) -> np.ndarray:
    """The pose with its rotation replaced by the nearest rotation about world z (a box set down)."""
    return transform(yaw_rotation(yaw_of(pose[:3, :3])), pose[:3, 3])


def base_pose(scene: Scene) -> np.ndarray:
    """The robot base frame in the world."""
    return yaw_pose(scene.robot.position, scene.robot.yaw)


def radial(scene: Scene, point) -> np.ndarray:
    """Horizontal unit vector from the robot base axis to a world point."""
    return horizontal_unit(np.asarray(point[:2]) - np.asarray(scene.robot.position[:2]))


def horizontal_distance(scene: Scene, point) -> float:
    return float(np.linalg.norm(np.asarray(point[:2]) - np.asarray(scene.robot.position[:2])))


def outward_alignment(rotation: np.ndarray, direction_h: np.ndarray) -> float:
    """How well a gripper faces away from the base along ``direction_h``: the horizontal parts of its x
    and z axes dotted with it (a top-down gripper's z axis, a level gripper's x axis)."""
    return float((rotation[:2, 0] + rotation[:2, 2]) @ direction_h[:2])


# ----------------------------------------------------------------------------------------------
# Table slots
# ----------------------------------------------------------------------------------------------
def table_slots(scene: Scene, table: Table, pitch: float, edge_margin: float, reach: tuple[float, float]) -> np.ndarray:
    """Slot centres (world xy, [K, 2]) on a table: a grid of ``pitch`` centred on the top face,
    ``edge_margin`` inside its edges, kept at a horizontal distance from the robot base axis within
    ``reach`` = (low, high), nearest first (ties by x, then y, so the order is deterministic)."""
    usable = np.array(table.size) - 2 * edge_margin
    if np.any(usable < 0):
        return np.zeros((0, 2))
    counts = np.floor(usable / pitch + 1e-9).astype(int) + 1
    local = [(np.arange(n) - (n - 1) / 2) * pitch for n in counts]
    grid = np.stack(np.meshgrid(*local, indexing="ij"), -1).reshape(-1, 2)
    world = np.asarray(table.centre) + grid @ axes_xy(table.yaw)
    distance = np.linalg.norm(world - np.asarray(scene.robot.position[:2]), axis=1)
    keep = (distance >= reach[0]) & (distance <= reach[1])
    world, distance = world[keep], distance[keep]
    order = np.lexsort((world[:, 1].round(9), world[:, 0].round(9), distance.round(9)))
    return world[order]


# ----------------------------------------------------------------------------------------------
# Bins
# ----------------------------------------------------------------------------------------------
def bin_release_point(scene: Scene, bin_: Bin, box_half_extent: float, wall_margin: float,
                      surface_clearance: float, resolution: float = 0.005, occupied: np.ndarray | None = None,
                      spacing: float = 0.0) -> np.ndarray | None:
    """World xy of the point of a bin's open area nearest to the robot base axis, or None if it has none.

    Open area: the footprint shrunk by ``wall_margin + box_half_extent`` (a box let go there clears the
    walls), less every point within ``surface_clearance`` of a table or belt that stands above the bin's
    bottom (the belt overhangs the paper's bins). Found on a grid of ``resolution``. With ``occupied``
    (``[k, 2]`` world xy of the boxes already in the bin) and ``spacing``, the nearest point at least
    ``spacing`` from all of them (a box dropped onto another may come to rest above the rim), else the
    point farthest from them."""
    inset = wall_margin + box_half_extent
    half = np.array(bin_.size[:2]) / 2 - inset
    if np.any(half < 0):
        return None
    counts = np.floor(2 * half / resolution).astype(int) + 1
    local = np.stack(np.meshgrid(*[np.linspace(-h, h, n) for h, n in zip(half, counts)], indexing="ij"), -1).reshape(-1, 2)
    points = np.asarray(bin_.centre) + local @ axes_xy(bin_.yaw)
    open_ = np.ones(len(points), dtype=bool)
    for surface in scene.surfaces():
        if surface.top_z > bin_.bottom_z:
            open_ &= ~_within(surface, points, surface_clearance)
    if not open_.any():
        return None
    points = points[open_]
    distance = np.linalg.norm(points - np.asarray(scene.robot.position[:2]), axis=1)
    if occupied is not None and len(occupied) and spacing > 0:
        gap = np.linalg.norm(points[:, None, :] - np.asarray(occupied)[None, :, :2], axis=2).min(axis=1)
        free = gap >= spacing
        if not free.any():
            return points[int(np.argmax(gap))]
        points, distance = points[free], distance[free]
    return points[int(np.argmin(distance))]


def _within(surface: Surface, points: np.ndarray, margin: float) -> np.ndarray:
    """Which world xy points lie over a surface's top face grown by ``margin``."""
    local = (points - np.asarray(surface.centre)) @ axes_xy(surface.yaw).T
    return np.all(np.abs(local) <= np.array(surface.size) / 2 + margin, axis=1)


def bin_opening_centre(bin_: Bin) -> np.ndarray:
    """World point at the centre of a bin's opening (rim height): where a thrown box should pass."""
    return np.array([*bin_.centre, bin_.rim_z])


# ----------------------------------------------------------------------------------------------
# Clearance
# ----------------------------------------------------------------------------------------------
def box_corners(size, pose: np.ndarray | None = None) -> np.ndarray:
    """The 8 corners ([8, 3]) of a box of ``size`` centred at the origin of ``pose`` (default: identity)."""
    half = np.asarray(size, dtype=float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    return corners if pose is None else corners @ pose[:3, :3].T + pose[:3, 3]


def lowest_clearance(points: np.ndarray, obstacles) -> tuple[float, int, str | None]:
    """How far the points ([M, 3], world) lie above the obstacles they are over: the least
    z - top over every (point, obstacle) pair with the point's xy over the obstacle's footprint.
    ``obstacles``: (name, centre xy, half size xy, yaw, top z) rectangles. Returns (clearance, point index,
    obstacle name); (inf, -1, None) when no point is over any obstacle."""
    best, index, name = math.inf, -1, None
    for obstacle, centre, half, yaw, top in obstacles:
        local = (points[:, :2] - np.asarray(centre)) @ axes_xy(yaw).T
        over = np.all(np.abs(local) <= np.asarray(half), axis=1)
        if not over.any():
            continue
        gap = np.where(over, points[:, 2] - top, math.inf)
        i = int(np.argmin(gap))
        if gap[i] < best:
            best, index, name = float(gap[i]), i, obstacle
    return best, index, name


def elevation(pose: np.ndarray) -> float:
    """The angle (rad) of a pose's approach (x) axis above the horizontal (-pi/2: pointing down)."""
    return math.asin(max(-1.0, min(1.0, float(pose[2, 0]))))


# ----------------------------------------------------------------------------------------------
# Ballistics
# ----------------------------------------------------------------------------------------------
def ballistic_launch(start, target, launch_angle: float, gravity: float) -> tuple[np.ndarray, float] | None:
    """Velocity (world, m/s) and flight time (s) that carry a point from ``start`` to ``target`` under
    gravity when launched ``launch_angle`` above the horizontal toward the target; None when that angle
    cannot reach it (the target lies above the launch line)."""
    start, target = np.asarray(start, dtype=float), np.asarray(target, dtype=float)
    direction = horizontal_unit(target - start)
    distance = float(np.linalg.norm((target - start)[:2]))
    drop = float(start[2] - target[2])
    rise = distance * math.tan(launch_angle) + drop  # height of the launch line above the target
    if rise <= 0:
        return None
    speed = math.sqrt(gravity * distance**2 / (2 * math.cos(launch_angle) ** 2 * rise))
    velocity = speed * pitched(direction, launch_angle)
    return velocity, distance / (speed * math.cos(launch_angle))


def min_max_solution(A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """The y of least largest entry, min ||y||_inf subject to A y = b (``A [m, n]``, ``b [m]``), by the
    linear programme min t s.t. A y = b, -t <= y_j <= t; None when A y = b has no solution."""
    from scipy.optimize import linprog

    m, n = A.shape
    bounds_rows = np.hstack((np.vstack((np.eye(n), -np.eye(n))), -np.ones((2 * n, 1))))
    result = linprog(np.r_[np.zeros(n), 1.0], A_ub=bounds_rows, b_ub=np.zeros(2 * n), A_eq=np.hstack((A, np.zeros((m, 1)))),
                     b_eq=b, bounds=[(None, None)] * n + [(0, None)], method="highs")
    return result.x[:n] if result.status == 0 else None


__all__ = [
    "ballistic_launch",
    "base_pose",
    "bin_opening_centre",
    "bin_release_point",
    "box_corners",
    "elevation",
    "gripper_rotation",
    "horizontal_distance",
    "horizontal_unit",
    "inverse",
    "min_max_solution",
    "level_gripper",
    "lowest_clearance",
    "moved_along",
    "outward_alignment",
    "pitched",
    "radial",
    "table_slots",
    "transform",
    "translated",
    "upright",
    "yaw_of",
    "yaw_rotation",
]
