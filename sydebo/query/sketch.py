"""Sketching: each action's TCP waypoints and timing, built in the world frame from the scene and the
current world (boxes where they are now; belt boxes predicted where they will be when the motion ends),
by the sketcher registered for its kind (`sydebo.query.actions.sketcher`).

Actions (names as in ``data/pddl/*/domain.pddl``) and the segments they give ([lift] is prepended when
the robot starts at a contact, i.e. after a grasp, placement or push):

=====================  ======================================================  =====================
action                 segments (name: interaction)                            world afterwards
=====================  ======================================================  =====================
move-to-object-top/    [lift: free], [wait: free, for a belt box to come         unchanged
move-to-object-side    within reach], pre-grasp: free, grasp: free
grasp-top/grasp-side   close: free (arm still, fingers close)                  box held
move-to-goal-table/    [lift: hold], pre-place: hold, place: hold               slot reserved
move-to-free-table
move-to-bin            [lift: hold], pre-release: hold, release: hold           --
release                open: hold (arm still, fingers open)                    box on table / in bin
throw                  [lift: hold], windup: hold, swing: throw, follow: free   box in the far bin
                       (wind-up and follow-through placed in joint space;
                       all three clearance-checked, the box until the release)
move-to-push           [lift: free], pre-push: free, push-start: free,          unchanged
                       [wait: free, arm still until the box arrives]
push                   stroke: push                                            box in the bin
=====================  ======================================================  =====================

A move to a pre-pose that turns the gripper gets a transit before it (`sydebo.query.transits`).
``query`` below is the `GeometricQuery` whose scene, base pose and config apply.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import torch

from sydebo.robot import STANDARD_GRAVITY
from sydebo.scenes import Bin
from sydebo.spatial import yaw_pose

from .actions import SKETCHERS, QueryError, find_bin, find_table, sketcher
from .draft import Draft, Step, ThrowDraft, joint_step, timed_step
from .geometry import (
    Z,
    ballistic_launch,
    bin_opening_centre,
    gripper_rotation,
    horizontal_unit,
    inverse,
    level_gripper,
    moved_along,
    outward_alignment,
    radial,
    transform,
    translated,
    upright,
)
from .state import BoxPlacement, HeldBox, WorldState
from .timing import pick_wait, push_wait, set_wait
from .transits import insert_transit, transit_target, wants_transit

logger = logging.getLogger(__name__)

# How close (m) a gripper must be to the box it is about to grasp or push: catches timing errors such
# as a belt box that moved on. The IK tolerance is 5 mm; boxes are >= 5.5 cm across.
_CONTACT_TOLERANCE = 0.02


def sketch(query, draft: Draft) -> None:
    """Lay out the draft's steps by its action kind's sketcher, then give a transit to each transfer
    move that turns the gripper (`wants_transit`)."""
    action = draft.action
    if action.box not in draft.world.boxes:
        raise QueryError(f"{action.name}: unknown box {action.box!r}")
    SKETCHERS[action.kind](query, draft)
    if draft.failure is None:
        # draft.steps grows while it is read: a step given a transit comes round again, now starting at the
        # transit (the pre-pose's orientation, right above it), which wants no second one.
        transits = [insert_transit(query, draft, step) for step in draft.steps
                    if step.transfer and wants_transit(query, draft, step)]
        if transits and draft.sync is not None:
            draft.sync()  # the transit's descent moves the end: waits and belt-box targets follow
    if draft.failure is not None:
        logger.debug("pruned %s", draft.failure)


# -- pieces shared by the sketchers ------------------------------------------------------------
def _step(query, name: str, duration: float, interaction: str, width: float, target: np.ndarray | None = None,
          wait: bool = False, transfer: bool = False) -> Step:
    """A step discretised by the query's timing config (`sydebo.query.draft.timed_step`)."""
    return timed_step(query.config.timing, name, duration, interaction, width, target, wait, transfer)


def _lift(query, draft: Draft, interaction: str, width: float) -> None:
    """Prepend the vertical lift when the robot starts at a contact (every motion that leaves one; the
    push stroke continues from its contact and has no lift)."""
    if draft.robot.at_contact:
        lift = query.config.lift
        target = translated(draft.tcp, lift.height * Z)
        draft.steps.append(_step(query, "lift", lift.duration, interaction, width, target))


def _carry(query, draft: Draft, names: tuple[str, str], durations, pre: np.ndarray, target: np.ndarray) -> None:
    """Carry the held box: the lift (when leaving a contact), then to ``pre`` and down to ``target``."""
    closed = query.config.gripper.closed_width
    _lift(query, draft, "hold", closed)
    draft.steps.append(_step(query, names[0], durations[0], "hold", closed, pre, transfer=True))
    draft.steps.append(_step(query, names[1], durations[1], "hold", closed, target))


def _held(draft: Draft) -> HeldBox | None:
    """The held box if it is the action's, else the draft fails."""
    held = draft.world.held
    if held is None or held.name != draft.action.box:
        draft.fail(f"the gripper does not hold {draft.action.box}")
        return None
    return held


def _section(query, name: str, draft: Draft):
    """The config section ``name``; the draft fails when the config has none."""
    section = getattr(query.config, name)
    if section is None:
        draft.fail(f"the query config has no {name!r} section, which this action needs")
    return section


def _grasp_config(query, mode: str):
    return query.config.top_grasp if mode == "top" else query.config.side_grasp


def _release_point(query, draft: Draft, bin_: Bin, spread: bool = False) -> np.ndarray | None:
    """The bin's release point for the draft's box (`GeometricQuery.release_point`; ``spread``: away from
    the boxes already in the bin); the draft fails when the bin has none."""
    point = query.release_point(bin_, draft.action.box, draft.world if spread else None)
    if point is None:
        draft.fail(f"{bin_.name} has no open area for {draft.action.box} (walls and overhanging surfaces cover it)")
    return point


# -- approach and grasp ------------------------------------------------------------------------
@sketcher("approach")
def sketch_approach(query, draft: Draft) -> None:
    """Pre-grasp and grasp (after a lift, and a wait for a belt box to come within reach), aimed at where
    the box is when the motion ends (``draft.sync`` aims them again when the timing changes)."""
    action, gripper = draft.action, query.config.gripper
    grasp = _grasp_config(query, action.grasp_mode)
    placement = draft.world.boxes[action.box]
    if draft.world.held is not None:
        draft.fail(f"the gripper already holds {draft.world.held.name}")
        return
    _lift(query, draft, "free", gripper.open_width)
    # Targets are set by aim() once the end time is known: belt boxes are aimed at where they will be then.
    pre_step = _step(query, "pre-grasp", grasp.durations[0], "free", gripper.open_width, np.eye(4), transfer=True)
    pre_step.clears_own_box = True  # only the final approach closes in on the box (`clearance.left_out`)
    grasp_step = _step(query, "grasp", grasp.durations[1], "free", gripper.open_width, np.eye(4))
    draft.steps += [pre_step, grasp_step]
    height = query.scene.box(action.box).size[2]

    def aim() -> list[Step]:
        """Wait (after the lift) for a belt box to come within reach, then aim the grasp at where the box is
        when the motion ends and the pre-grasp at where it is when the final approach begins, so that the
        gripper closes in on a moving box along with it (over a standing box both are one pose)."""
        set_wait(query, draft, pick_wait(query, placement, draft.motion_end_time), pre_step.transit or pre_step,
                 gripper.open_width)
        above_centre = height / 2 - grasp.depth
        target = _grasp_pose(query, action.grasp_mode, placement.pose_at(draft.end_time), above_centre)
        approach_start = _grasp_pose(query, action.grasp_mode, placement.pose_at(draft.end_time - grasp_step.duration),
                                     above_centre)
        pre_target = moved_along(approach_start, (-grasp.approach, 0.0, 0.0))
        unchanged = np.array_equal(grasp_step.target, target) and np.array_equal(pre_step.target, pre_target)
        moved = [] if unchanged else [pre_step, grasp_step]
        grasp_step.target, pre_step.target = target, pre_target
        if pre_step.transit is not None:
            pre_step.transit.target = transit_target(query, draft, pre_step.transit)
            moved = [pre_step.transit, *moved] if moved else []
        return moved

    aim()
    draft.sync = aim
    draft.finish = lambda tcp, t: (draft.world, True)


def _grasp_pose(query, mode: str, box: np.ndarray, above_centre: float) -> np.ndarray:
    """The TCP grasping a box at world pose ``box``, ``above_centre`` along the box's z from its centre
    (half its height less ``grasp.depth``): a top grasp points down with the fingers closing across the
    box's own y axis, the sign that faces away from the base; a side grasp is level along the robot's
    forward axis."""
    point = box[:3, 3] + above_centre * box[:3, 2]
    if mode == "top":
        outward = radial(query.scene, point)
        closing = box[:3, 1] if np.cross(-box[:3, 2], box[:3, 1])[:2] @ outward[:2] >= 0 else -box[:3, 1]
        rotation = gripper_rotation(-box[:3, 2], closing)
    else:
        rotation = level_gripper(horizontal_unit(query.base[:3, 0]))
    return transform(rotation, point)


@sketcher("grasp")
def sketch_grasp(query, draft: Draft) -> None:
    """The fingers close, the arm still; the box must be within reach of the TCP."""
    action, gripper = draft.action, query.config.gripper
    grasp = _grasp_config(query, action.grasp_mode)
    t0 = draft.robot.time
    box = draft.world.box_pose(action.box, t0)
    gap = float(np.linalg.norm(draft.tcp[:3, 3] - box[:3, 3]))
    reach = max(query.scene.box(action.box).size) / 2 + _CONTACT_TOLERANCE
    if gap > reach:
        draft.fail(f"the gripper is {gap:.3f} m from {action.box}'s centre at t = {t0:.2f} s (at most {reach:.3f} m to grasp it)")
        return
    draft.steps.append(_step(query, "close", grasp.close_duration, "free", gripper.closed_width))
    held = HeldBox(action.box, inverse(draft.tcp) @ box, action.grasp_mode)

    def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
        carried = BoxPlacement(tcp @ held.grasp, "gripper", t)
        return draft.world.with_held(held).with_box(action.box, carried), True

    draft.finish = finish


# -- placing and releasing ---------------------------------------------------------------------
@sketcher("table")
def sketch_table(query, draft: Draft) -> None:
    """Carry the held box to the first free slot of the table within its grasp's reach band and set it
    down square to the table, turned so that the gripper faces away from the base; the slot is reserved."""
    action, config = draft.action, _section(query, "table", draft)
    held = _held(draft)
    if config is None or held is None:
        return
    table = find_table(query.scene, action.place)
    slots = query.slots(table.name)
    low, high = config.reach(held.mode)
    distance = np.linalg.norm(slots - np.asarray(query.scene.robot.position[:2]), axis=1)
    free = [i for i in draft.world.free_slots(table.name, len(slots)) if low <= distance[i] <= high]
    if not free:
        draft.fail(f"no free slot left on {table.name} between {low} and {high} m from the base "
                   f"(for a {held.mode}-grasped box)")
        return
    slot = free[0]
    height = query.scene.box(action.box).size[2]
    centre = (*slots[slot], table.top_z + height / 2 + config.clearance)
    outward = radial(query.scene, centre)
    candidates = [yaw_pose(centre, table.yaw + k * math.pi / 2) @ inverse(held.grasp) for k in range(4)]
    target = max(candidates, key=lambda tcp: outward_alignment(tcp[:3, :3], outward))
    _carry(query, draft, ("pre-place", "place"), config.durations, translated(target, config.approach * Z), target)
    reserved = dataclasses.replace(held, destination=(table.name, slot))

    def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
        world = draft.world.with_slot(table.name, slot).with_held(reserved)
        return world.with_box(action.box, BoxPlacement(tcp @ held.grasp, "gripper", t)), True

    draft.finish = finish


@sketcher("bin")
def sketch_bin(query, draft: Draft) -> None:
    """Carry the held box over the bin's release point, the gripper pointing away from the base, pitched
    down by ``bin.tilt`` (the pre-release above it level)."""
    action, config = draft.action, _section(query, "bin", draft)
    held = _held(draft)
    if config is None or held is None:
        return
    bin_ = find_bin(query.scene, action.place)
    point = _release_point(query, draft, bin_, spread=True)
    if point is None:
        return
    outward = radial(query.scene, point)
    position = (*point, bin_.rim_z + config.release_height)
    target = transform(level_gripper(outward, -config.tilt), position)
    pre = transform(level_gripper(outward), np.add(position, config.approach * Z))
    _carry(query, draft, ("pre-release", "release"), config.durations, pre, target)
    draft.finish = lambda tcp, t: (draft.world.with_box(action.box, BoxPlacement(tcp @ held.grasp, "gripper", t)), True)


@sketcher("release")
def sketch_release(query, draft: Draft) -> None:
    """The fingers open, the arm still; the box comes to rest upright on the table (in its reserved slot)
    or on the bin's bottom."""
    action, gripper = draft.action, query.config.gripper
    held = _held(draft)
    if held is None:
        return
    is_table = any(table.name == action.place for table in query.scene.tables)
    config = _section(query, "table" if is_table else "bin", draft)
    if config is None:
        return
    draft.steps.append(_step(query, "open", config.release_duration, "hold", gripper.open_width))
    height = query.scene.box(action.box).size[2]
    if is_table:
        floor, slot = find_table(query.scene, action.place).top_z, held.destination[1] if held.destination else None
    else:
        floor, slot = find_bin(query.scene, action.place).bottom_z, None

    def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
        pose = upright(tcp @ held.grasp)  # it drops the last few mm onto the table, or into the bin
        pose[2, 3] = floor + height / 2
        return draft.world.with_held(None).with_box(action.box, BoxPlacement(pose, action.place, t, slot=slot)), True

    draft.finish = finish


# -- throwing ----------------------------------------------------------------------------------
@sketcher("throw")
def sketch_throw(query, draft: Draft) -> None:
    """Lift, wind-up, swing to the release pose (in the vertical plane through the base and the bin) and
    follow-through; the release velocity, wind-up and follow-through follow once IK has solved the release
    (`sydebo.query.throw`). The box lands in the bin's opening."""
    action, gripper, config = draft.action, query.config.gripper, _section(query, "throw", draft)
    held = _held(draft)
    if config is None or held is None:
        return
    bin_ = find_bin(query.scene, action.place)
    target_point = bin_opening_centre(bin_)
    outward = radial(query.scene, target_point)
    base_point = np.asarray(query.scene.robot.position)
    spec = config.release
    release = transform(level_gripper(outward, spec.elevation), base_point + spec.radius * outward + spec.height * Z)
    launch = ballistic_launch((release @ held.grasp)[:3, 3], target_point, config.launch_angle, STANDARD_GRAVITY)
    if launch is None:
        draft.fail(f"{bin_.name}'s opening lies above the {config.launch_angle:.2f} rad launch line from the release point")
        return
    _lift(query, draft, "hold", gripper.closed_width)
    timing, durations = query.config.timing, config.durations
    # wind-up and follow-through are placed in joint space once the release velocity is known
    draft.steps.append(joint_step(timing, "windup", durations[0], "hold", gripper.closed_width))
    swing = _step(query, "swing", durations[1], "throw", gripper.closed_width, release)
    swing.checked = True  # the wind-up -> release path, with the held box
    if config.release_seed is not None:
        swing.q = torch.as_tensor(config.release_seed, dtype=query.robot.dtype, device=query.robot.device)
    draft.steps.append(swing)
    draft.steps.append(joint_step(timing, "follow-through", durations[2], "free", gripper.open_width))
    height = query.scene.box(action.box).size[2]
    landed = yaw_pose((*target_point[:2], bin_.bottom_z + height / 2), bin_.yaw)
    draft.throw = ThrowDraft(target=target_point, grasp=held.grasp, swing=len(draft.steps) - 2, rest_z=landed[2, 3])
    draft.finish = lambda tcp, t: (
        draft.world.with_held(None).with_box(action.box, BoxPlacement(landed, bin_.name, t)), False)


# -- pushing -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _PushGeometry:
    direction: np.ndarray  # horizontal push direction (world)
    arrival: np.ndarray  # box centre when the stroke starts
    final: np.ndarray  # box centre at the end of the stroke
    half_depth: float  # the box's extent ahead of its centre along the push
    crossing: float | None  # when a belt box crosses the push lane (None: the box stands still)


def _push_geometry(query, draft: Draft) -> _PushGeometry | None:
    """Where a push of the draft's box into its bin goes: along the robot's forward axis, through the
    bin's release point (the push lane); a belt box is pushed when it crosses the lane."""
    action = draft.action
    point = _release_point(query, draft, find_bin(query.scene, action.place))
    if point is None:
        return None
    placement = draft.world.boxes[action.box]
    direction = horizontal_unit(query.base[:3, 0])
    lane = np.array([*point, 0.0])
    # push_wait with arrival time 0 is the time the box crosses the lane.
    crossing = push_wait(placement.pose[:3, 3], placement.time, lane, placement.velocity, 0.0) if placement.moving else None
    arrival = placement.pose_at(draft.robot.time if crossing is None else crossing)[:3, 3]
    final = arrival + ((lane - arrival)[:2] @ direction[:2]) * direction
    size = query.scene.box(action.box).size
    corners = np.array([[sx * size[0], sy * size[1], 0.0] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5)])
    half_depth = float((corners @ placement.pose[:3, :3].T @ direction).max())
    return _PushGeometry(direction, arrival, final, half_depth, crossing)


def _contact_point(query, draft: Draft, centre: np.ndarray, direction: np.ndarray, back: float) -> np.ndarray:
    """The TCP ``back`` behind a box centre along the push, at the configured contact height."""
    height = query.scene.box(draft.action.box).size[2]
    z = centre[2] - height / 2 + query.config.push.contact_height * height
    return np.array([*(centre - back * direction)[:2], z])


def _push_sections(query, draft: Draft):
    """The push config section, or None (the draft failed) when it or the bin section is missing."""
    config = _section(query, "push", draft)
    if config is None or _section(query, "bin", draft) is None:
        return None
    return config


def _push_setup(query, draft: Draft):
    """(action, gripper config, push config, push geometry) of a push draft, or None when the draft failed
    (a missing config section, no push lane: the reason is on the draft)."""
    config = _push_sections(query, draft)
    if config is None:
        return None
    geometry = _push_geometry(query, draft)
    if geometry is None:
        return None
    return draft.action, query.config.gripper, config, geometry


@sketcher("pre-push")
def sketch_pre_push(query, draft: Draft) -> None:
    """To the stroke start, ``push.standoff`` behind the box's near face on the push lane, from above; then
    wait there until a belt box crosses the lane (``draft.sync`` re-times the wait)."""
    setup = _push_setup(query, draft)
    if setup is None:
        return
    action, gripper, config, geometry = setup
    start = transform(level_gripper(geometry.direction), _contact_point(
        query, draft, geometry.arrival, geometry.direction, geometry.half_depth + config.standoff))
    _lift(query, draft, "free", gripper.push_width)
    draft.steps.append(_step(query, "pre-push", config.durations[0], "free", gripper.push_width,
                             translated(start, config.approach * Z), transfer=True))
    draft.steps.append(_step(query, "push-start", config.durations[1], "free", gripper.push_width, start))
    crossing = geometry.crossing
    if crossing is not None:
        def wait_for_box() -> list[Step]:
            """Wait at the stroke start until the box crosses the push lane."""
            arrival = draft.motion_end_time
            set_wait(query, draft, crossing - arrival, None, gripper.push_width)
            if draft.wait < 0:
                draft.fail(f"{action.box} crosses the push lane at t = {crossing:.2f} s, {-draft.wait:.2f} s before "
                           f"the gripper is in place at t = {arrival:.2f} s")
            return []

        wait_for_box()
        draft.sync = wait_for_box
    draft.finish = lambda tcp, t: (draft.world, True)


@sketcher("push")
def sketch_push(query, draft: Draft) -> None:
    """The stroke: the box, in front of the gripper, pushed along the lane until its centre is on the
    bin's release point (past the belt's edge), where it drops into the bin."""
    setup = _push_setup(query, draft)
    if setup is None:
        return
    action, gripper, config, geometry = setup
    direction, final, half_depth = geometry.direction, geometry.final, geometry.half_depth
    centre = draft.world.box_pose(action.box, draft.robot.time)[:3, 3]
    ahead = float((centre - draft.tcp[:3, 3]) @ direction)
    aside = float(np.linalg.norm((centre - draft.tcp[:3, 3] - ahead * direction)[:2]))
    if not (half_depth - _CONTACT_TOLERANCE <= ahead <= half_depth + config.standoff + _CONTACT_TOLERANCE) \
            or aside > _CONTACT_TOLERANCE:
        draft.fail(f"{action.box} is not in front of the gripper at t = {draft.robot.time:.2f} s "
                   f"({ahead:.3f} m ahead, {aside:.3f} m aside)")
        return
    end = transform(level_gripper(direction), _contact_point(query, draft, final, direction, half_depth))
    draft.steps.append(_step(query, "stroke", config.stroke_duration, "push", gripper.push_width, end))
    bin_ = find_bin(query.scene, action.place)
    height = query.scene.box(action.box).size[2]
    yaw = math.atan2(*draft.world.boxes[action.box].pose[[1, 0], 0])
    landed = yaw_pose((*final[:2], bin_.bottom_z + height / 2), yaw)
    draft.finish = lambda tcp, t: (draft.world.with_box(action.box, BoxPlacement(landed, bin_.name, t)), True)
