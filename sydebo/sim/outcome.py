"""The outcome of an execution: the task's goals, the boxes and the robot's contacts judged on the
simulated world.

**Goals** are the task's PDDL goals (`sydebo.symbolic.problem_from_scene`), each evaluated on the
box's simulated pose and velocity after the settling time (`Simulation.settled_state`: the velocity is
the mean over its last 0.1 s, which a box resting on another chatters through):

* ``(on box table)``: the box rests -- speed below `REST_SPEED` (1 cm/s) and tilt (the angle of its
  own z axis from the vertical) below `MAX_TILT` (10 degrees) -- its centre over the table's top
  inside its footprint, and its lowest corner within `REST_HEIGHT_TOLERANCE` (5 mm) of the top (not on
  another box or on the floor);
* ``(in box bin)``: its centre inside the bin's walls (the footprint less `BIN_WALL` on each
  side), between the bin's bottom and its rim, and the box resting (speed below 1 cm/s; a box may lie
  on its side in a bin).

**Boxes.** A box the plan moves is one that a segment holds (``held_object``) or that a push action
pushes; every other box must end within `UNMOVED_TOLERANCE` (2 cm) of where it would be had nothing
touched it (in the true world: its disturbed start, carried by the disturbed belt). The table gives
each box's planned position (the plan's last recorded pose of a box it moves, else the scene's
prediction: its scene pose, or where the belt takes it) against the simulated one.

**Unintended contacts** are contacts of a robot geom with the scene (tables, belt, bins, obstacles,
floor) or with a box other than the ones its actions handle then: the box a segment holds, and the box
named by a ``grasp-*``, ``release``, ``throw`` or ``push`` action, from the segment's start to
`RELEASE_GRACE` (0.1 s) after the next segment's start (so through a wait, the moment the box is let
go, and after the plan's end); and every contact of a box with one of the scene's obstacles, which take
no part in the task. Contact between the same two geoms with breaks shorter than `CONTACT_MERGE_GAP`
(20 ms) is one row: its start ``t`` and end ``t_end``, the deepest penetration ``depth`` and the
largest normal ``force`` (summed over the pair's contact points in a step).

An execution **succeeds** when every goal holds, no box the plan does not move moved, and no
unintended contact is deeper than `CONTACT_DEPTH_TOLERANCE` (1 mm).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping

import numpy as np
import pandas as pd

from ..scenes import BIN_WALL, Scene
from ..symbolic import fact_arguments, fact_predicate, problem_from_scene
from ..trajectory import RunData
from .errors import SimError
from .plant import box_geom_name
from .simulation import CONTACT_COLUMNS, SimState

REST_SPEED = 0.01  # m/s: a box slower than this rests
MAX_TILT = math.radians(10.0)  # rad: a box on a table tilted more than this has tipped over
REST_HEIGHT_TOLERANCE = 5e-3  # m: a box on a table has its lowest corner this close to the top
UNMOVED_TOLERANCE = 0.02  # m: a box the plan does not move ends at most this far from its free motion
CONTACT_DEPTH_TOLERANCE = 1e-3  # m: an unintended contact deeper than this fails the execution
HANDLING_ACTIONS = ("grasp", "release", "throw", "push")  # actions that touch the boxes they name
RELEASE_GRACE = 0.1  # s: a segment's boxes may still touch the robot this long after the next segment starts
CONTACT_MERGE_GAP = 0.02  # s: contacts of one geom pair with shorter breaks are one contact


@dataclasses.dataclass
class Outcome:
    """An execution judged (see the module docstring). ``goals``: ``goal``, ``satisfied``, ``detail``.
    ``boxes``: one row per box, ``box``, ``moved`` (by the plan), ``planned_x/y/z`` and ``sim_x/y/z``
    (m), ``error`` (their distance), ``displacement`` (of a box the plan does not move, from its free
    motion; NaN for the others) and ``disturbed``. ``contacts``: the unintended contacts, ``t``,
    ``t_end`` (s), ``action``, ``geom_a`` (the robot's, else the box's), ``geom_b`` (the obstacle, for a
    box), ``depth`` (m), ``force`` (N)."""

    goals: pd.DataFrame
    boxes: pd.DataFrame
    contacts: pd.DataFrame
    success: bool

    def failures(self) -> list[str]:
        """Why the execution did not succeed, one line per cause (empty when it did)."""
        lines = [f"goal {row.goal} not satisfied: {row.detail}" for row in self.goals.itertuples() if not row.satisfied]
        lines += [f"{row.box} moved {row.displacement * 100:.1f} cm though the plan does not move it"
                  for row in self.boxes.itertuples() if row.disturbed]
        lines += [f"unintended contact of {row.geom_a} with {row.geom_b} at {row.t:.3f}-{row.t_end:.3f} s in "
                  f"{row.action}: {row.depth * 1000:.1f} mm deep, {row.force:.1f} N"
                  for row in self.contacts.itertuples() if row.depth > CONTACT_DEPTH_TOLERANCE]
        return lines


# ------------------------------------------------------------------------------------------------
# Goals
# ------------------------------------------------------------------------------------------------
def _rotation(quaternion) -> np.ndarray:
    w, x, y, z = np.asarray(quaternion, dtype=float) / np.linalg.norm(quaternion)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _local_xy(xy, centre, yaw: float) -> np.ndarray:
    """A world xy point in the frame of a footprint centred at ``centre`` and turned by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(xy, dtype=float) - np.asarray(centre, dtype=float)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def _outside(local: np.ndarray, half: np.ndarray) -> float:
    """How far (m) a local point lies outside the rectangle of half extents ``half`` (0 inside)."""
    return float(np.linalg.norm(np.maximum(np.abs(local) - half, 0.0)))


def _on_surface(box, surface, centre, rotation, height_tolerance: float) -> tuple[list[str], str]:
    """(what keeps the box at ``centre``/``rotation`` from resting on ``surface`` -- a table or the belt --
    and the measurements) apart from its speed."""
    problems = []
    tilt = math.acos(max(-1.0, min(1.0, rotation[2, 2])))
    lowest = centre[2] - float(np.abs(rotation[2]) @ (np.array(box.size) / 2))
    off = _outside(_local_xy(centre[:2], surface.centre, surface.yaw), np.array(surface.size) / 2)
    if off > 0:
        problems.append(f"centre {off * 100:.1f} cm outside {surface.name}'s top")
    if tilt >= MAX_TILT:
        problems.append(f"tilted {math.degrees(tilt):.0f} degrees")
    height = lowest - surface.top_z
    if abs(height) > height_tolerance:
        problems.append(f"lowest corner {height * 100:+.1f} cm from {surface.name}'s top")
    return problems, f"resting on {surface.name}: tilt {math.degrees(tilt):.1f} degrees, lowest corner {height * 1000:+.1f} mm"


def _in_bin(bin_, centre) -> tuple[list[str], str]:
    """(what keeps a box centred at ``centre`` from lying in ``bin_``, and the measurements) apart from its speed."""
    problems = []
    inner = np.array(bin_.size[:2]) / 2 - BIN_WALL
    off = _outside(_local_xy(centre[:2], bin_.centre, bin_.yaw), inner)
    if off > 0:
        problems.append(f"centre {off * 100:.1f} cm outside {bin_.name}'s walls")
    if not bin_.bottom_z < centre[2] < bin_.rim_z:
        problems.append(f"centre at z = {centre[2]:.3f} m, not between {bin_.name}'s bottom ({bin_.bottom_z:.3f} m) "
                        f"and rim ({bin_.rim_z:.3f} m)")
    return problems, f"resting in {bin_.name}: centre {centre[2] - bin_.bottom_z:.3f} m above its bottom"


def goal_holds(goal: str, scene: Scene, pose, velocity) -> tuple[bool, str]:
    """Whether ``goal`` (``"(on box table)"`` or ``"(in box bin)"``) holds for its box at world
    ``pose`` (xyz, quaternion w, x, y, z) moving at ``velocity`` (linear, angular), and why."""
    predicate, arguments = fact_predicate(goal), fact_arguments(goal)
    if predicate not in ("on", "in") or len(arguments) != 2:
        raise SimError(f"cannot judge goal {goal}: only (on box table) and (in box bin) are known")
    name, place = arguments
    box = scene.box(name)
    pose = np.asarray(pose, dtype=float)
    centre, rotation = pose[:3], _rotation(pose[3:7])
    speed = float(np.linalg.norm(np.asarray(velocity, dtype=float)[:3]))
    if predicate == "on":
        table = next((t for t in scene.tables if t.name == place), None)
        if table is None:
            raise SimError(f"cannot judge goal {goal}: scene {scene.name!r} has no table {place!r}")
        problems, summary = _on_surface(box, table, centre, rotation, REST_HEIGHT_TOLERANCE)
    else:
        bin_ = next((b for b in scene.bins if b.name == place), None)
        if bin_ is None:
            raise SimError(f"cannot judge goal {goal}: scene {scene.name!r} has no bin {place!r}")
        problems, summary = _in_bin(bin_, centre)
    if speed >= REST_SPEED:
        problems.insert(0, f"moving at {speed * 100:.1f} cm/s")
    return (not problems, summary if not problems else "; ".join(problems))


def observed_place(scene: Scene, name: str, pose, height_tolerance: float = REST_HEIGHT_TOLERANCE) -> str | None:
    """Where box ``name`` at world ``pose`` (xyz, quaternion w, x, y, z) is, by the goals' geometry
    without their speed test: the table or belt it stands on (upright within `MAX_TILT`, its lowest
    corner within ``height_tolerance`` of the top, its centre over it), else the bin it lies in, else
    None (on the floor, tipped over, on another box or in the air)."""
    box = scene.box(name)
    pose = np.asarray(pose, dtype=float)
    centre, rotation = pose[:3], _rotation(pose[3:7])
    surfaces = [*scene.tables, *([scene.belt] if scene.belt is not None else [])]
    for surface in surfaces:
        if not _on_surface(box, surface, centre, rotation, height_tolerance)[0]:
            return surface.name
    return next((bin_.name for bin_ in scene.bins if not _in_bin(bin_, centre)[0]), None)


def check_goals(goals, scene: Scene, box_poses: Mapping[str, np.ndarray],
                box_velocities: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """``goal``, ``satisfied``, ``detail`` for every goal on the given box states."""
    rows = []
    for goal in goals:
        name = fact_arguments(goal)[0]
        satisfied, detail = goal_holds(goal, scene, box_poses[name], box_velocities[name])
        rows.append({"goal": goal, "satisfied": satisfied, "detail": detail})
    return pd.DataFrame(rows, columns=["goal", "satisfied", "detail"])


# ------------------------------------------------------------------------------------------------
# The plan's boxes and contact windows
# ------------------------------------------------------------------------------------------------
def _handled_boxes(action: str, held: str | None, boxes: set[str]) -> set[str]:
    """The boxes a segment may touch: the one it holds and, for a handling action, the ones it names."""
    handled = {held} if held is not None else set()
    if fact_predicate(action).split("-")[0] in HANDLING_ACTIONS:
        handled |= set(fact_arguments(action)) & boxes
    return handled


def moved_boxes(run: RunData, scene: Scene) -> set[str]:
    """The boxes the plan moves: held by a segment, or pushed."""
    names = {box.name for box in scene.boxes}
    moved = {s.held_object for s in run.segments if s.held_object is not None}
    for segment in run.segments:
        if fact_predicate(segment.action) == "push":
            moved |= set(fact_arguments(segment.action)) & names
    return moved


def planned_positions(run: RunData, scene: Scene, t: float) -> dict[str, np.ndarray]:
    """Where the plan puts every box at time ``t`` after its end: a moved box at its last recorded
    pose, every other box where the scene predicts it (its pose, or where the belt takes it)."""
    moved = moved_boxes(run, scene)
    planned = {box.name: np.array(scene.box_position_at(box.name, t), dtype=float) for box in scene.boxes}
    for segment in run.segments:
        for name, poses in segment.object_poses.items():
            if name in moved:
                planned[name] = poses[-1, :3].copy()
    return planned


def unintended_contacts(run: RunData, scene: Scene, contact_log: pd.DataFrame) -> pd.DataFrame:
    """The robot's contacts (rows ``t, geom_a, geom_b, depth, force`` per contact point and step, as
    `Simulation.contact_log` gives them) with anything but the boxes its actions handle then, and the
    boxes' contacts with obstacles, one row per contact of a geom pair (module docstring)."""
    columns = ["t", "t_end", "action", "geom_a", "geom_b", "depth", "force"]
    if contact_log.empty:
        return pd.DataFrame(columns=columns)
    names = {box.name for box in scene.boxes}
    segments = run.segments
    times, others = contact_log["t"].to_numpy(), contact_log["geom_b"].to_numpy()
    intended = np.zeros(len(contact_log), dtype=bool)
    for i, segment in enumerate(segments):
        until = segments[i + 1].t_start + RELEASE_GRACE if i + 1 < len(segments) else math.inf
        geoms = [box_geom_name(b) for b in _handled_boxes(segment.action, segment.held_object, names)]
        intended |= (times >= segment.t_start) & (times < until) & np.isin(others, geoms)
    starts = np.array([s.t_start for s in segments])
    index = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segments) - 1)
    keep = ~intended
    log = contact_log[keep].assign(segment=index[keep])
    if log.empty:
        return pd.DataFrame(columns=columns)
    per_step = (log.groupby(["geom_a", "geom_b", "t"], sort=True)
                .agg(depth=("depth", "max"), force=("force", "sum"), segment=("segment", "first")).reset_index())
    gap = per_step.groupby(["geom_a", "geom_b"])["t"].diff()
    per_step["episode"] = (gap.isna() | (gap >= CONTACT_MERGE_GAP)).cumsum()
    episodes = (per_step.groupby("episode")
                .agg(t=("t", "min"), t_end=("t", "max"), geom_a=("geom_a", "first"), geom_b=("geom_b", "first"),
                     depth=("depth", "max"), force=("force", "max"), segment=("segment", "first")).reset_index(drop=True))
    episodes.insert(2, "action", [run.segments[i].action for i in episodes.pop("segment")])
    return episodes.sort_values("t", kind="stable").reset_index(drop=True)[columns]


# ------------------------------------------------------------------------------------------------
# The whole outcome
# ------------------------------------------------------------------------------------------------
def evaluate_outcome(run: RunData, scene: Scene, state: SimState, contact_log: pd.DataFrame | None = None,
                     free_position: Callable[[str, float], np.ndarray] | None = None) -> Outcome:
    """Judge an execution of ``run`` (planned for ``scene``) by the simulated ``state`` after it and
    the robot's ``contact_log`` during it (`Simulation.contact_log`; None: no contacts).
    ``free_position(box, t)``: where a box is at ``t`` if nothing touches it in the true world (the
    plant's `SimModel.free_box_position`; None: the scene's prediction, an undisturbed world)."""
    goals = check_goals(problem_from_scene(scene).goals, scene, state.box_poses, state.box_velocities)
    moved = moved_boxes(run, scene)
    planned = planned_positions(run, scene, state.t)
    rows = []
    for box in scene.boxes:
        name = box.name
        simulated = np.asarray(state.box_poses[name][:3], dtype=float)
        if name in moved:
            displacement = math.nan
        else:
            free = free_position(name, state.t) if free_position is not None else scene.box_position_at(name, state.t)
            displacement = float(np.linalg.norm(simulated - np.asarray(free, dtype=float)))
        rows.append({"box": name, "moved": name in moved,
                     **{f"planned_{axis}": float(v) for axis, v in zip("xyz", planned[name])},
                     **{f"sim_{axis}": float(v) for axis, v in zip("xyz", simulated)},
                     "error": float(np.linalg.norm(simulated - planned[name])),
                     "displacement": displacement, "disturbed": bool(displacement > UNMOVED_TOLERANCE)})
    boxes = pd.DataFrame(rows)
    log = pd.DataFrame(columns=list(CONTACT_COLUMNS)) if contact_log is None else contact_log
    contacts = unintended_contacts(run, scene, log)
    success = bool(goals["satisfied"].all() and not boxes["disturbed"].any()
                   and not (contacts["depth"] > CONTACT_DEPTH_TOLERANCE).any())
    return Outcome(goals=goals, boxes=boxes, contacts=contacts, success=success)
