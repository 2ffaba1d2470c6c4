"""The geometric query: symbolic actions -> gripper waypoints -> batched IK -> trajectory segments.

For each child of a search node -- a (world state, robot state, action) triple -- the query builds the
action's TCP waypoints from the scene and the current world (boxes where they are now; belt boxes
predicted where they will be when the motion ends), solves IK for the waypoints of *all* children in one
batched call per waypoint level (level k = every child's k-th waypoint, seeded with that child's
previous solution; level 0 with the parent's q), and returns a :class:`MotionRequest` per child: its
segments for the trajectory optimiser, the world and robot state after the action, or the reason it
was pruned.

Actions (names as in ``data/pddl/*/domain.pddl``) and the segments they give ([lift] is prepended when
the robot starts at a contact, i.e. after a grasp, placement or push):

=====================  ======================================================  =====================
action                 segments (name: mode)                                   world afterwards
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

Every segment starts and ends at rest, except around a throw's release: the swing ends at the nominal
release joint velocity and the follow-through starts from it (``Segment.goal_qd`` / ``start_qd``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Callable, Sequence

import numpy as np
import torch

from sydebo.kinematics import frame_jacobian, frame_pose, inverse_kinematics
from sydebo.robot import RobotModel
from sydebo.scenes import Bin, Scene, Table

from .config import QueryConfig, default_query_config
from .geometry import (
    Z,
    ballistic_launch,
    base_pose,
    bin_opening_centre,
    bin_release_point,
    box_corners,
    box_pose,
    gripper_rotation,
    horizontal_unit,
    inverse,
    level_gripper,
    lowest_clearance,
    min_max_solution,
    moved_along,
    outward_alignment,
    radial,
    table_slots,
    transform,
    translated,
    elevation,
    upright,
    yaw_of,
)
from .state import BoxPlacement, HeldBox, RobotState, WorldState

logger = logging.getLogger(__name__)

MODES = ("free", "hold", "push", "throw")

# verb -> (kind, grasp mode). Arguments are always (robot, box, [place, ...]).
ACTIONS: dict[str, tuple[str, str | None]] = {
    "move-to-object-top": ("approach", "top"),
    "move-to-object-side": ("approach", "side"),
    "grasp-top": ("grasp", "top"),
    "grasp-side": ("grasp", "side"),
    "move-to-goal-table": ("table", None),
    "move-to-free-table": ("table", None),
    "move-to-bin": ("bin", None),
    "release": ("release", None),
    "throw": ("throw", None),
    "move-to-push": ("pre-push", None),
    "push": ("push", None),
}
# Motions that leave a contact start by lifting straight up (the push stroke continues from its contact).
_LIFTS_FIRST = {"approach", "table", "bin", "throw", "pre-push"}

# How close (m) a gripper must be to the box it is about to grasp or push: catches timing errors such
# as a belt box that moved on. The IK tolerance is 5 mm; boxes are >= 5.5 cm across.
_CONTACT_TOLERANCE = 0.02


class QueryError(ValueError):
    """A request the query cannot interpret: unknown action verb or arguments, unknown box or place."""


@dataclasses.dataclass(frozen=True)
class ParsedAction:
    """A ground action ``(verb robot box [place ...])`` and what the query reads from it."""

    name: str
    verb: str
    kind: str
    box: str
    place: str | None
    grasp_mode: str | None

    @staticmethod
    def parse(action) -> "ParsedAction":
        """From a pyperplan operator or its name, e.g. ``"(move-to-free-table iiwa box_3 table_2)"``."""
        name = getattr(action, "name", action)
        if not isinstance(name, str) or not (name.startswith("(") and name.endswith(")")):
            raise QueryError(f"expected an action like '(grasp-top iiwa box_3)', got {name!r}")
        verb, *args = name[1:-1].split()
        if verb not in ACTIONS:
            raise QueryError(f"{name}: unknown action {verb!r}; known: {sorted(ACTIONS)}")
        kind, grasp_mode = ACTIONS[verb]
        if len(args) < 2:
            raise QueryError(f"{name}: expected (robot box ...) arguments")
        return ParsedAction(name, verb, kind, args[1], args[2] if len(args) > 2 else None, grasp_mode)


@dataclasses.dataclass(frozen=True)
class Segment:
    """One trajectory-optimisation segment: from (start_q, start_qd) to (goal_q, goal_qd) in N steps of dt
    (duration = N * dt, from absolute time ``t_start``). ``mode``: the optimiser's action mode (free,
    hold, push, throw); ``box``: the object the action involves (attached to the arm in hold and throw, in
    contact in push, the one being approached in free motion); ``gripper_width`` /
    ``gripper_force``: the finger command during the segment. ``stationary``: the arm holds still (a
    gripper action or a wait); ``target``: the waypoint's TCP pose in the world, None when stationary;
    ``checked``: a motion whose path must keep the clearance margin (transfer moves, transits, the throw's
    pieces: `ClearanceConfig`), not one that ends at or leaves a contact."""

    action: str
    name: str
    mode: str
    start_q: torch.Tensor
    goal_q: torch.Tensor
    start_qd: torch.Tensor
    goal_qd: torch.Tensor
    N: int
    dt: float
    t_start: float
    box: str | None
    gripper_width: float
    gripper_force: float
    stationary: bool
    target: np.ndarray | None
    checked: bool = False

    @property
    def duration(self) -> float:
        return self.N * self.dt

    @property
    def x0(self) -> torch.Tensor:
        return torch.cat((self.start_q, self.start_qd))

    @property
    def x_goal(self) -> torch.Tensor:
        return torch.cat((self.goal_q, self.goal_qd))


@dataclasses.dataclass(frozen=True)
class Infeasibility:
    """Why a child was pruned: the action, the waypoint (None when no IK was involved), its TCP pose in
    the world, the IK residual, and a sentence."""

    action: str
    reason: str
    waypoint: str | None = None
    pose: np.ndarray | None = None
    position_error: float | None = None
    rotation_error: float | None = None

    def __str__(self) -> str:
        return f"{self.action}: {self.reason}"


@dataclasses.dataclass(frozen=True)
class ThrowRelease:
    """The nominal release of a throw: at ``time`` the gripper opens with the TCP at ``tcp_pose`` and the
    box centre at ``position`` moving at ``velocity`` (world), which lands it on ``target`` (the bin
    opening's centre) after ``flight_time``; ``q``/``qd``: the joint state that realises it (qd of least
    norm in units of the planning velocity limits; ``speed_ratio`` = max |qd_i| / qd_max_i, which may
    exceed 1: the contact-modes optimiser refines the release)."""

    time: float
    tcp_pose: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    flight_time: float
    target: np.ndarray
    q: torch.Tensor
    qd: torch.Tensor
    speed_ratio: float


@dataclasses.dataclass(frozen=True)
class MotionRequest:
    """The query's answer for one child. ``segments`` in time order; ``world``/``robot``: the state after
    the action (None when infeasible); ``failure``: why it was pruned; ``wait``: how long the arm waits
    for a belt box (s; move-to-push: until it crosses the push lane, move-to-object: until it is within
    pick reach); ``throw``: the nominal release of a throw."""

    action: ParsedAction
    segments: tuple[Segment, ...]
    world: WorldState | None
    robot: RobotState | None
    start_time: float
    failure: Infeasibility | None = None
    wait: float = 0.0
    throw: ThrowRelease | None = None

    @property
    def feasible(self) -> bool:
        return self.failure is None

    @property
    def end_time(self) -> float:
        return self.start_time + sum(segment.duration for segment in self.segments)

    @property
    def motion_segments(self) -> tuple[Segment, ...]:
        return tuple(segment for segment in self.segments if not segment.stationary)


@dataclasses.dataclass
class _Step:
    """A segment before IK: its waypoint (world TCP pose) or None for a stationary one; ``nominal``: its
    configured (N, dt), which ``GeometricQuery._stretch`` may lengthen. ``checked``: a motion whose path the
    clearance check covers (transfer moves, transits, the throw's wind-up, swing and follow-through);
    ``transfer``: one that may be given a transit (``transit``: the one inserted before it;
    ``transit_dropped``: IK could not reach it); ``optional``: a transit, dropped rather than pruning its
    child when IK fails."""

    name: str
    mode: str
    N: int
    dt: float
    gripper_width: float
    target: np.ndarray | None = None
    q: torch.Tensor | None = None
    nominal: tuple[int, float] = (0, 0.0)
    checked: bool = False
    transfer: bool = False
    transit: "_Step | None" = None
    transit_dropped: bool = False
    optional: bool = False
    start_pose: np.ndarray | None = None  # a transit's: the TCP pose the move starts from
    candidate: int = 0  # a transit's: which of GeometricQuery._transit_candidates it aims at

    @property
    def duration(self) -> float:
        return self.N * self.dt


@dataclasses.dataclass(frozen=True)
class _PushGeometry:
    direction: np.ndarray  # horizontal push direction (world)
    arrival: np.ndarray  # box centre when the stroke starts
    final: np.ndarray  # box centre at the end of the stroke
    half_depth: float  # the box's extent ahead of its centre along the push
    crossing: float | None  # when a belt box crosses the push lane (None: the box stands still)


# finish(final TCP pose in the world, end time) -> (world after, robot ends at a contact)
_Finish = Callable[[np.ndarray, float], tuple[WorldState, bool]]


@dataclasses.dataclass
class _Draft:
    action: ParsedAction
    world: WorldState
    robot: RobotState
    tcp: np.ndarray  # TCP pose in the world at the start
    steps: list[_Step] = dataclasses.field(default_factory=list)
    finish: _Finish | None = None
    failure: Infeasibility | None = None
    wait: float = 0.0
    throw: dict | None = None
    # Re-times what depends on when the motion ends (waits, belt-box targets) after durations change;
    # returns the steps whose targets moved, to be solved again.
    sync: Callable[[], list[_Step]] | None = None

    def fail(self, reason: str, **details) -> None:
        if self.failure is None:
            self.failure = Infeasibility(self.action.name, reason, **details)

    @property
    def end_time(self) -> float:
        return self.robot.time + sum(step.duration for step in self.steps)

    @property
    def motion_end_time(self) -> float:
        """The end time without the wait."""
        return self.end_time - sum(step.duration for step in self.steps if step.name == "wait")


def _ceil(ratio: float) -> int:
    """Knots that cover a duration (a waiting box has arrived, a stretched motion is slow enough)."""
    return math.ceil(ratio - 1e-9)


# Rounds of giving a failing move a transit or moving its transit to the next candidate (there are three).
_CLEARANCE_ROUNDS = 3
# Rounds of stretching and re-solving belt-box waypoints before a child whose timing still changes is pruned.
_RETIME_ROUNDS = 4


def push_wait(box_position, box_time: float, lane_point, belt_velocity, arrival_time: float) -> float:
    """How long a gripper that is in place at ``arrival_time`` waits for a belt box to reach the push lane:
    the box (at ``box_position`` at ``box_time``) crosses the lane through ``lane_point`` at
    box_time + Δ/|v|, Δ its distance to the lane along the belt; the wait is that minus arrival_time
    (negative: the box has already passed). The notes' example: Δ = 2.05 m, v = 0.033 m/s, arrival
    36.5 s -> 25.62 s."""
    velocity = np.asarray(belt_velocity, dtype=float)
    speed = float(np.linalg.norm(velocity))
    if speed == 0:
        raise ValueError("push_wait needs a moving belt")
    along = float((np.asarray(lane_point, dtype=float) - np.asarray(box_position, dtype=float))[: len(velocity)] @ velocity) / speed
    return box_time + along / speed - arrival_time


class GeometricQuery:
    """Turns children of a search node into trajectory segments (module docstring).

    Args:
        scene: the scene (world frame, robot base pose, tables, belt, bins, boxes).
        robot: the arm model (``sydebo.robot.load_robot()``); IK and FK run on its dtype/device.
        config: a :class:`QueryConfig`; default: the built-in one for the scene's scenario.

    Typical use by the search::

        query = GeometricQuery(scene, robot)
        world, robot_state = query.initial_state()
        children = query.expand(world, robot_state, [op.name for op in applicable])
        alive = [c for c in children if c.feasible]          # c.failure says why the others went
        for batch in batch_segments(alive):                   # one OCProblem per (mode, N)
            problem = OCProblem(robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=batch.mode)
    """

    def __init__(self, scene: Scene, robot: RobotModel, config: QueryConfig | None = None):
        self.scene = scene
        self.robot = robot
        self.config = config or default_query_config(scene.scenario)
        robot.frame(self.config.ik.frame)  # unknown frame -> KeyError naming the known ones
        throw = self.config.throw
        if throw is not None and throw.release_seed is not None and len(throw.release_seed) != robot.nq:
            raise QueryError(f"throw.release_seed has {len(throw.release_seed)} joint values; robot {robot.name!r} has {robot.nq}")
        self.base = base_pose(scene)
        self.base_inverse = inverse(self.base)
        # IK keeps its solutions ik.joint_margin inside the planning box: at the box's edge (J2, J4, J6: the
        # URDF limits) the simulator's joint-limit constraint pushes back on the controller.
        limits = robot.planning_limits
        self._ik_robot = dataclasses.replace(robot, planning_limits=dataclasses.replace(
            limits, q_max=limits.q_max - self.config.ik.joint_margin)) if self.config.ik.joint_margin > 0 else robot
        self._slots: dict[str, np.ndarray] = {}
        self._release_points: dict[tuple[str, str], np.ndarray | None] = {}

    # -- states --------------------------------------------------------------------------------
    def initial_state(self, q: torch.Tensor | None = None) -> tuple[WorldState, RobotState]:
        """The scene at time 0 and the robot at rest at ``q`` (default: all joints 0, as the authors),
        gripper open."""
        table = self.config.table
        world = WorldState.from_scene(self.scene, *((table.slot_pitch, table.slot_edge_margin, table.slot_reach)
                                                    if table is not None else ()))
        q = torch.zeros(self.robot.nq, dtype=self.robot.dtype, device=self.robot.device) if q is None else q
        return world, RobotState.at_rest(q, self.config.gripper.open_width)

    def slots(self, table: str) -> np.ndarray:
        """Slot centres of a table (world xy, [K, 2]) in the order they are filled."""
        if table not in self._slots:
            if self.config.table is None:
                raise QueryError("the query config has no 'table' section")
            t = self.config.table
            self._slots[table] = table_slots(self.scene, self._table(table), t.slot_pitch, t.slot_edge_margin, t.slot_reach)
        return self._slots[table]

    def tcp_pose(self, q: torch.Tensor) -> np.ndarray:
        """World pose(s) of the IK frame at joint vector(s) q ([..., n] -> [..., 4, 4])."""
        pose = frame_pose(self.robot, q, self.config.ik.frame).detach().cpu().numpy()
        return self.base @ pose

    # -- the query -----------------------------------------------------------------------------
    def expand(self, world: WorldState, robot: RobotState, actions: Sequence) -> list[MotionRequest]:
        """All children of one node: ``actions`` (pyperplan operators or names) from (world, robot)."""
        return self.evaluate([(world, robot, action) for action in actions])

    def evaluate(self, requests: Sequence[tuple[WorldState, RobotState, object]]) -> list[MotionRequest]:
        """Children of any nodes, each ``(world, robot, action)``, with one batched IK call per waypoint
        level across all of them. Returns one :class:`MotionRequest` per request, in order."""
        if not requests:
            return []
        parsed = [ParsedAction.parse(action) for _, _, action in requests]
        start_tcp = self.tcp_pose(torch.stack([robot.q for _, robot, _ in requests]))
        drafts = [_Draft(p, world, robot, tcp) for p, (world, robot, _), tcp in zip(parsed, requests, start_tcp)]
        for draft in drafts:
            self._sketch(draft)
        self._solve_waypoints(drafts)
        self._throw_releases([d for d in drafts if d.failure is None and d.throw is not None])
        self._clear_paths(drafts)
        self._retime(drafts)
        self._check_clearance(drafts)
        return self._assemble(drafts)

    # -- sketching: waypoints and timing per action kind ----------------------------------------
    def _sketch(self, draft: _Draft) -> None:
        action = draft.action
        if action.box not in draft.world.boxes:
            raise QueryError(f"{action.name}: unknown box {action.box!r}")
        builder = getattr(self, "_sketch_" + action.kind.replace("-", "_"))
        builder(draft)
        if draft.failure is None:
            transits = [self._insert_transit(draft, step) for step in draft.steps
                        if step.transfer and self._wants_transit(draft, step)]
            if transits and draft.sync is not None:
                draft.sync()  # the transit's descent moves the end: waits and belt-box targets follow
        if draft.failure is not None:
            logger.debug("pruned %s", draft.failure)

    def _step(self, name: str, duration: float, mode: str, width: float, target: np.ndarray | None = None,
              wait: bool = False, transfer: bool = False) -> _Step:
        """A segment of ``duration`` discretised by the timing config: N = round(T / dt) (waits: ceil, so
        the box has arrived), or the fixed ``knots_per_segment`` for motions. ``transfer``: the long move to
        a pre-pose (clearance-checked, may get a transit)."""
        N, dt = self._knots(duration, target is not None, _ceil if wait else round)
        return _Step(name, mode, N, dt, width, target, nominal=(N, dt), checked=transfer, transfer=transfer)

    def _joint_step(self, name: str, duration: float, mode: str, width: float) -> _Step:
        """A motion whose goal is set in joint space later (``step.q``; no IK waypoint): the throw's wind-up
        and follow-through, placed from the release state (`_throw_releases`). Clearance-checked like a
        transfer move (no transit: a throw that fails is pruned)."""
        N, dt = self._knots(duration, True, round)
        return _Step(name, mode, N, dt, width, None, nominal=(N, dt), checked=True)

    def _knots(self, duration: float, motion: bool, rounding: Callable[[float], int]) -> tuple[int, float]:
        """(N, dt) for a segment of ``duration``: the fixed knot count for motions if configured, else
        N = rounding(T / dt)."""
        timing = self.config.timing
        if timing.knots_per_segment is not None and motion:
            return timing.knots_per_segment, duration / timing.knots_per_segment
        return max(1, rounding(duration / timing.dt)), timing.dt

    def _set_wait(self, draft: _Draft, seconds: float, before: _Step | None, width: float) -> None:
        """Make the draft wait ``seconds`` (not at all unless positive), as a stationary step just before
        ``before`` (None: at the end)."""
        draft.steps = [step for step in draft.steps if step.name != "wait"]
        draft.wait = seconds
        if seconds > 0:
            index = len(draft.steps) if before is None else draft.steps.index(before)
            draft.steps.insert(index, self._step("wait", seconds, "free", width, wait=True))

    def _lift(self, draft: _Draft, mode: str, width: float) -> None:
        """Prepend the vertical lift when the robot starts at a contact."""
        if draft.robot.at_contact and draft.action.kind in _LIFTS_FIRST:
            lift = self.config.lift
            draft.steps.append(self._step("lift", lift.duration, mode, width, translated(draft.tcp, lift.height * Z)))

    def _carry(self, draft: _Draft, names: tuple[str, str], durations, pre: np.ndarray, target: np.ndarray) -> None:
        """Carry the held box: the lift (when leaving a contact), then to ``pre`` and down to ``target``."""
        closed = self.config.gripper.closed_width
        self._lift(draft, "hold", closed)
        draft.steps.append(self._step(names[0], durations[0], "hold", closed, pre, transfer=True))
        draft.steps.append(self._step(names[1], durations[1], "hold", closed, target))

    def _sketch_approach(self, draft: _Draft) -> None:
        action, gripper = draft.action, self.config.gripper
        grasp = self._grasp_config(action.grasp_mode)
        placement = draft.world.boxes[action.box]
        if draft.world.held is not None:
            draft.fail(f"the gripper already holds {draft.world.held.name}")
            return
        self._lift(draft, "free", gripper.open_width)
        # Targets are set by aim() once the end time is known: belt boxes are aimed at where they will be then.
        pre_step = self._step("pre-grasp", grasp.durations[0], "free", gripper.open_width, np.eye(4), transfer=True)
        grasp_step = self._step("grasp", grasp.durations[1], "free", gripper.open_width, np.eye(4))
        draft.steps += [pre_step, grasp_step]
        height = self.scene.box(action.box).size[2]

        def aim() -> list[_Step]:
            """Wait (after the lift) for a belt box to come within reach, then aim at where the box is when
            the motion ends."""
            self._set_wait(draft, self._pick_wait(placement, draft.motion_end_time), pre_step.transit or pre_step,
                           gripper.open_width)
            pose = placement.pose_at(draft.end_time)
            point = pose[:3, 3] + (height / 2 - grasp.depth) * pose[:3, 2]
            if action.grasp_mode == "top":
                outward = radial(self.scene, point)
                closing = pose[:3, 1] if np.cross(-pose[:3, 2], pose[:3, 1])[:2] @ outward[:2] >= 0 else -pose[:3, 1]
                rotation = gripper_rotation(-pose[:3, 2], closing)
            else:
                rotation = level_gripper(horizontal_unit(self.base[:3, 0]))
            target = transform(rotation, point)
            moved = [] if np.array_equal(grasp_step.target, target) else [pre_step, grasp_step]
            grasp_step.target = target
            pre_step.target = moved_along(target, (-grasp.approach, 0.0, 0.0))
            if pre_step.transit is not None:
                pre_step.transit.target = self._transit_target(draft, pre_step.transit)
                moved = [pre_step.transit, *moved] if moved else []
            return moved

        aim()
        draft.sync = aim
        draft.finish = lambda tcp, t: (draft.world, True)

    def _pick_wait(self, placement: BoxPlacement, nominal_end: float) -> float:
        """How long to wait before approaching a belt box so that the approach ends once the box is within
        the pick reach (0 if it already is then, or never will be: then IK reports the failure)."""
        belt = self.config.belt
        if belt is None or not placement.moving:
            return 0.0
        offset = placement.pose[:2, 3] - np.asarray(self.scene.robot.position[:2])
        velocity = placement.velocity[:2]
        # |offset + velocity * s| = pick_reach: the earlier root is when the box enters the reach.
        a, b, c = velocity @ velocity, 2 * offset @ velocity, offset @ offset - belt.pick_reach**2
        discriminant = b * b - 4 * a * c
        if discriminant < 0:
            return 0.0
        entry = placement.time + (-b - math.sqrt(discriminant)) / (2 * a)
        return max(0.0, entry - nominal_end)

    def _sketch_grasp(self, draft: _Draft) -> None:
        action, gripper = draft.action, self.config.gripper
        grasp = self._grasp_config(action.grasp_mode)
        t0 = draft.robot.time
        box = draft.world.box_pose(action.box, t0)
        gap = float(np.linalg.norm(draft.tcp[:3, 3] - box[:3, 3]))
        reach = max(self.scene.box(action.box).size) / 2 + _CONTACT_TOLERANCE
        if gap > reach:
            draft.fail(f"the gripper is {gap:.3f} m from {action.box}'s centre at t = {t0:.2f} s (at most {reach:.3f} m to grasp it)")
            return
        draft.steps.append(self._step("close", grasp.close_duration, "free", gripper.closed_width))
        held = HeldBox(action.box, inverse(draft.tcp) @ box, action.grasp_mode)

        def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
            carried = BoxPlacement(tcp @ held.grasp, "gripper", t)
            return draft.world.with_held(held).with_box(action.box, carried), True

        draft.finish = finish

    def _held(self, draft: _Draft) -> HeldBox | None:
        held = draft.world.held
        if held is None or held.name != draft.action.box:
            draft.fail(f"the gripper does not hold {draft.action.box}")
            return None
        return held

    def _sketch_table(self, draft: _Draft) -> None:
        action, config = draft.action, self._section("table", draft)
        held = self._held(draft)
        if config is None or held is None:
            return
        table = self._table(action.place)
        slots = self.slots(table.name)
        low, high = config.reach(held.mode)
        distance = np.linalg.norm(slots - np.asarray(self.scene.robot.position[:2]), axis=1)
        free = [i for i in draft.world.free_slots(table.name, len(slots)) if low <= distance[i] <= high]
        if not free:
            draft.fail(f"no free slot left on {table.name} between {low} and {high} m from the base "
                       f"(for a {held.mode}-grasped box)")
            return
        slot = free[0]
        height = self.scene.box(action.box).size[2]
        centre = (*slots[slot], table.top_z + height / 2 + config.clearance)
        outward = radial(self.scene, centre)
        # Set the box down square to the table, turned so that the gripper faces away from the base.
        candidates = [box_pose(centre, table.yaw + k * math.pi / 2) @ inverse(held.grasp) for k in range(4)]
        target = max(candidates, key=lambda tcp: outward_alignment(tcp[:3, :3], outward))
        self._carry(draft, ("pre-place", "place"), config.durations, translated(target, config.approach * Z), target)
        reserved = dataclasses.replace(held, destination=(table.name, slot))

        def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
            world = draft.world.with_slot(table.name, slot).with_held(reserved)
            return world.with_box(action.box, BoxPlacement(tcp @ held.grasp, "gripper", t)), True

        draft.finish = finish

    def _sketch_bin(self, draft: _Draft) -> None:
        action, config = draft.action, self._section("bin", draft)
        held = self._held(draft)
        if config is None or held is None:
            return
        bin_ = self._bin(action.place)
        point = self._release_point(draft, bin_)
        if point is None:
            return
        outward = radial(self.scene, point)
        position = (*point, bin_.rim_z + config.release_height)
        target = transform(level_gripper(outward, -config.tilt), position)
        pre = transform(level_gripper(outward), np.add(position, config.approach * Z))
        self._carry(draft, ("pre-release", "release"), config.durations, pre, target)
        draft.finish = lambda tcp, t: (draft.world.with_box(action.box, BoxPlacement(tcp @ held.grasp, "gripper", t)), True)

    def _sketch_release(self, draft: _Draft) -> None:
        action, gripper = draft.action, self.config.gripper
        held = self._held(draft)
        if held is None:
            return
        is_table = any(table.name == action.place for table in self.scene.tables)
        config = self._section("table" if is_table else "bin", draft)
        if config is None:
            return
        draft.steps.append(self._step("open", config.release_duration, "hold", gripper.open_width))
        height = self.scene.box(action.box).size[2]
        if is_table:
            floor, slot = self._table(action.place).top_z, held.destination[1] if held.destination else None
        else:
            floor, slot = self._bin(action.place).bottom_z, None

        def finish(tcp: np.ndarray, t: float) -> tuple[WorldState, bool]:
            pose = upright(tcp @ held.grasp)  # it drops the last few mm onto the table, or into the bin
            pose[2, 3] = floor + height / 2
            return draft.world.with_held(None).with_box(action.box, BoxPlacement(pose, action.place, t, slot=slot)), True

        draft.finish = finish

    def _sketch_throw(self, draft: _Draft) -> None:
        action, gripper, config = draft.action, self.config.gripper, self._section("throw", draft)
        held = self._held(draft)
        if config is None or held is None:
            return
        bin_ = self._bin(action.place)
        target_point = bin_opening_centre(bin_)
        outward = radial(self.scene, target_point)
        base_point = np.asarray(self.scene.robot.position)

        def plane_pose(spec) -> np.ndarray:
            return transform(level_gripper(outward, spec.elevation), base_point + spec.radius * outward + spec.height * Z)

        release = plane_pose(config.release)
        launch = ballistic_launch((release @ held.grasp)[:3, 3], target_point, config.launch_angle, self.config.gravity)
        if launch is None:
            draft.fail(f"{bin_.name}'s opening lies above the {config.launch_angle:.2f} rad launch line from the release point")
            return
        self._lift(draft, "hold", gripper.closed_width)
        durations = config.durations
        # wind-up and follow-through are placed in joint space once the release velocity is known
        draft.steps.append(self._joint_step("windup", durations[0], "hold", gripper.closed_width))
        swing = self._step("swing", durations[1], "throw", gripper.closed_width, release)
        swing.checked = True  # the wind-up -> release path, with the held box
        if config.release_seed is not None:
            swing.q = torch.as_tensor(config.release_seed, dtype=self.robot.dtype, device=self.robot.device)
        draft.steps.append(swing)
        draft.steps.append(self._joint_step("follow-through", durations[2], "free", gripper.open_width))
        height = self.scene.box(action.box).size[2]
        landed = box_pose((*target_point[:2], bin_.bottom_z + height / 2), bin_.yaw)
        draft.throw = dict(target=target_point, grasp=held.grasp, swing=len(draft.steps) - 2, rest_z=landed[2, 3])
        draft.finish = lambda tcp, t: (
            draft.world.with_held(None).with_box(action.box, BoxPlacement(landed, bin_.name, t)), False)

    def _push_geometry(self, draft: _Draft) -> "_PushGeometry | None":
        """Where a push of the draft's box into its bin goes: along the robot's forward axis, through the
        bin's release point (the push lane); a belt box is pushed when it crosses the lane."""
        action = draft.action
        point = self._release_point(draft, self._bin(action.place))
        if point is None:
            return None
        placement = draft.world.boxes[action.box]
        direction = horizontal_unit(self.base[:3, 0])
        lane = np.array([*point, 0.0])
        # push_wait with arrival time 0 is the time the box crosses the lane.
        crossing = push_wait(placement.pose[:3, 3], placement.time, lane, placement.velocity, 0.0) if placement.moving else None
        arrival = placement.pose_at(draft.robot.time if crossing is None else crossing)[:3, 3]
        final = arrival + ((lane - arrival)[:2] @ direction[:2]) * direction
        size = self.scene.box(action.box).size
        corners = np.array([[sx * size[0], sy * size[1], 0.0] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5)])
        half_depth = float((corners @ placement.pose[:3, :3].T @ direction).max())
        return _PushGeometry(direction, arrival, final, half_depth, crossing)

    def _contact_point(self, draft: _Draft, centre: np.ndarray, direction: np.ndarray, back: float) -> np.ndarray:
        """The TCP ``back`` behind a box centre along the push, at the configured contact height."""
        height = self.scene.box(draft.action.box).size[2]
        z = centre[2] - height / 2 + self.config.push.contact_height * height
        return np.array([*(centre - back * direction)[:2], z])

    def _sketch_pre_push(self, draft: _Draft) -> None:
        action, gripper, config = draft.action, self.config.gripper, self._section("push", draft)
        if config is None or self._section("bin", draft) is None:
            return
        geometry = self._push_geometry(draft)
        if geometry is None:
            return
        start = transform(level_gripper(geometry.direction),
                          self._contact_point(draft, geometry.arrival, geometry.direction, geometry.half_depth + config.standoff))
        self._lift(draft, "free", gripper.push_width)
        draft.steps.append(self._step("pre-push", config.durations[0], "free", gripper.push_width,
                                      translated(start, config.approach * Z), transfer=True))
        draft.steps.append(self._step("push-start", config.durations[1], "free", gripper.push_width, start))
        crossing = geometry.crossing
        if crossing is not None:
            def wait_for_box() -> list[_Step]:
                """Wait at the stroke start until the box crosses the push lane."""
                arrival = draft.motion_end_time
                self._set_wait(draft, crossing - arrival, None, gripper.push_width)
                if draft.wait < 0:
                    draft.fail(f"{action.box} crosses the push lane at t = {crossing:.2f} s, {-draft.wait:.2f} s before "
                               f"the gripper is in place at t = {arrival:.2f} s")
                return []

            wait_for_box()
            draft.sync = wait_for_box
        draft.finish = lambda tcp, t: (draft.world, True)

    def _sketch_push(self, draft: _Draft) -> None:
        action, gripper, config = draft.action, self.config.gripper, self._section("push", draft)
        if config is None or self._section("bin", draft) is None:
            return
        geometry = self._push_geometry(draft)
        if geometry is None:
            return
        direction, final, half_depth = geometry.direction, geometry.final, geometry.half_depth
        centre = draft.world.box_pose(action.box, draft.robot.time)[:3, 3]
        ahead = float((centre - draft.tcp[:3, 3]) @ direction)
        aside = float(np.linalg.norm((centre - draft.tcp[:3, 3] - ahead * direction)[:2]))
        if not (half_depth - _CONTACT_TOLERANCE <= ahead <= half_depth + config.standoff + _CONTACT_TOLERANCE) \
                or aside > _CONTACT_TOLERANCE:
            draft.fail(f"{action.box} is not in front of the gripper at t = {draft.robot.time:.2f} s "
                       f"({ahead:.3f} m ahead, {aside:.3f} m aside)")
            return
        end = transform(level_gripper(direction), self._contact_point(draft, final, direction, half_depth))
        draft.steps.append(self._step("stroke", config.stroke_duration, "push", gripper.push_width, end))
        bin_ = self._bin(action.place)
        height = self.scene.box(action.box).size[2]
        yaw = math.atan2(*draft.world.boxes[action.box].pose[[1, 0], 0])
        landed = box_pose((*final[:2], bin_.bottom_z + height / 2), yaw)
        draft.finish = lambda tcp, t: (draft.world.with_box(action.box, BoxPlacement(landed, bin_.name, t)), True)

    # -- look-ups ------------------------------------------------------------------------------
    def _grasp_config(self, mode: str):
        return self.config.top_grasp if mode == "top" else self.config.side_grasp

    def _section(self, name: str, draft: _Draft):
        section = getattr(self.config, name)
        if section is None:
            draft.fail(f"the query config has no {name!r} section, which this action needs")
        return section

    def _table(self, name: str | None) -> Table:
        for table in self.scene.tables:
            if table.name == name:
                return table
        raise QueryError(f"scene {self.scene.name!r} has no table {name!r}")

    def _bin(self, name: str | None) -> Bin:
        for bin_ in self.scene.bins:
            if bin_.name == name:
                return bin_
        raise QueryError(f"scene {self.scene.name!r} has no bin {name!r}")

    def _release_point(self, draft: _Draft, bin_: Bin) -> np.ndarray | None:
        key = (bin_.name, draft.action.box)
        if key not in self._release_points:
            config = self.config.bin
            half_extent = max(self.scene.box(draft.action.box).size[:2]) / 2
            self._release_points[key] = bin_release_point(self.scene, bin_, half_extent, config.wall_margin,
                                                          config.surface_clearance)
        point = self._release_points[key]
        if point is None:
            draft.fail(f"{bin_.name} has no open area for {draft.action.box} (walls and overhanging surfaces cover it)")
        return point

    # -- IK across all children ----------------------------------------------------------------
    def _solve_waypoints(self, drafts: list[_Draft], pending: dict[int, list[_Step]] | None = None) -> None:
        """One batched IK call per waypoint level; a child whose waypoint fails is pruned. ``pending``: the
        steps to solve per draft index (default: every waypoint of every draft). A step is seeded with its
        previous solution if it has one, else with the one before it (level 0: the parent's q). A transit is
        solved after the pre-pose below it, from that solution, and seeds nothing: the pre-pose and what
        follows are solved as without it."""
        ik = self.config.ik
        current = {i: draft.robot.q for i, draft in enumerate(drafts)}
        if pending is None:
            pending = {i: [step for step in draft.steps if step.target is not None] for i, draft in enumerate(drafts)}
        pending = {i: self._ik_order(steps) for i, steps in pending.items()}
        level, retry = 0, {}
        while True:
            members = [(i, steps[level]) for i, steps in pending.items()
                       if drafts[i].failure is None and level < len(steps)]
            if not members:
                break
            targets = torch.as_tensor(np.stack([self.base_inverse @ step.target for _, step in members]),
                                      dtype=self.robot.dtype, device=self.robot.device)
            seeds = torch.stack([current[i] if step.q is None else step.q for i, step in members])
            result = inverse_kinematics(self._ik_robot, targets, frame=ik.frame, q_seed=seeds, n_seeds=ik.n_seeds,
                                        position_tolerance=ik.position_tolerance, rotation_tolerance=ik.rotation_tolerance,
                                        max_iterations=ik.max_iterations, seed=ik.seed + level)
            for j, (i, step) in enumerate(members):
                if bool(result.success[j]):
                    step.q = result.q[j]
                    if not step.optional:
                        current[i] = step.q
                    continue
                if step.optional:  # a transit out of reach: try the next one, else go straight to the pre-pose
                    if step.candidate + 1 < len(self._transit_candidates(drafts[i], step)):
                        step.candidate += 1
                        step.target = self._transit_target(drafts[i], step)
                        retry[i] = [step]
                    else:
                        self._drop_transit(drafts[i], step)
                    continue
                position_error, rotation_error = float(result.position_error[j]), float(result.rotation_error[j])
                xyz = ", ".join(f"{v:.3f}" for v in step.target[:3, 3])
                drafts[i].fail(
                    f"no IK solution for waypoint {step.name!r} at world ({xyz}), approach axis "
                    f"{np.round(step.target[:3, 0], 3).tolist()}: residual {position_error:.4f} m / {rotation_error:.4f} rad "
                    f"(tolerance {ik.position_tolerance} m / {ik.rotation_tolerance} rad)",
                    waypoint=step.name, pose=step.target, position_error=position_error, rotation_error=rotation_error)
                logger.debug("pruned %s", drafts[i].failure)
            level += 1
        for i, (transit,) in retry.items():  # IK starts from where the move starts (the transit is there)
            steps = drafts[i].steps
            transit.q = next((s.q for s in reversed(steps[:steps.index(transit)]) if s.q is not None), drafts[i].robot.q)
        if retry:
            self._solve_waypoints(drafts, retry)

    @staticmethod
    def _ik_order(steps: list[_Step]) -> list[_Step]:
        """The steps with each transit moved after the pre-pose it precedes (when that is solved too)."""
        ordered = []
        for step in steps:
            if step.optional and any(other.transit is step for other in steps):
                continue
            ordered.append(step)
            if step.transit is not None and step.transit in steps:
                ordered.append(step.transit)
        return ordered

    # -- transits and clearance ------------------------------------------------------------------
    def _wants_transit(self, draft: _Draft, step: _Step) -> bool:
        """Whether a transfer move needs a transit by the rules of ``TransitConfig`` (the approach axis's
        elevation changes by more than ``min_turn``, e.g. a top grasp to a level gripper, or the TCP travels
        farther than ``min_distance``)."""
        config = self.config.transit
        if config is None or step.target is None:
            return False
        index = draft.steps.index(step)
        start = next((s.target for s in reversed(draft.steps[:index]) if s.target is not None), draft.tcp)
        if abs(elevation(start) - elevation(step.target)) > config.min_turn:
            return True
        distance = float(np.linalg.norm(step.target[:2, 3] - start[:2, 3]))
        return config.min_distance is not None and distance > config.min_distance

    def _transit_candidates(self, draft: _Draft, transit: _Step) -> list[np.ndarray]:
        """Where a transit may go, in order of preference: the pre-pose raised by ``transit.rise`` (travel,
        then turn and lower onto it), else the start position with the pre-pose's orientation (turn where
        the move starts, lifted off its contact, then travel): a level gripper raised over a box near the
        base folds the arm beyond its elbow limit; else the same raised by ``transit.rise`` (turning right
        above the start can still sweep the fingers over its table: clutter, box_1's side pre-grasp after
        a top release on the free table)."""
        pre = next(s for s in draft.steps if s.transit is transit).target
        rise = self.config.transit.rise * Z
        turn_at_start = transform(pre[:3, :3], transit.start_pose[:3, 3])
        return [translated(pre, rise), turn_at_start, translated(turn_at_start, rise)]

    def _transit_target(self, draft: _Draft, transit: _Step) -> np.ndarray:
        return self._transit_candidates(draft, transit)[transit.candidate]

    def _insert_transit(self, draft: _Draft, step: _Step) -> _Step:
        """Put a transit before the transfer ``step``: it takes the step's timing, mode and finger command and
        the step becomes the descent onto its pre-pose."""
        config = self.config.transit
        index = draft.steps.index(step)
        start = next((s.target for s in reversed(draft.steps[:index]) if s.target is not None), draft.tcp)
        transit = _Step("transit", step.mode, step.N, step.dt, step.gripper_width, None,
                        nominal=step.nominal, checked=True, optional=True, start_pose=start)
        step.N, step.dt = self._knots(config.descent_duration, True, round)
        step.nominal = (step.N, step.dt)
        step.transit = transit
        draft.steps.insert(index, transit)
        transit.target = self._transit_target(draft, transit)
        return transit

    @staticmethod
    def _drop_transit(draft: _Draft, transit: _Step) -> None:
        """Remove an unreachable transit; the move it preceded gets its timing back."""
        step = next(s for s in draft.steps if s.transit is transit)
        step.N, step.dt = transit.N, transit.dt
        step.nominal = transit.nominal
        step.transit, step.transit_dropped = None, True
        draft.steps.remove(transit)
        logger.debug("%s: transit out of reach, dropped", draft.action.name)

    def _clear_paths(self, drafts: list[_Draft]) -> None:
        """Give a transit to every transfer move whose path fails the clearance check, or move a transit that
        still fails to its next candidate (`_transit_candidates`), and solve them, until the paths clear or
        the candidates run out (`_check_clearance` then prunes)."""
        if self.config.transit is None:
            return
        for _ in range(_CLEARANCE_ROUNDS):
            pending = {}
            for i, (step, *_rest) in self._clearance_violations(drafts).items():
                draft = drafts[i]
                transit = step if step.optional else step.transit
                if transit is None:
                    if not step.transfer or step.transit_dropped or step.target is None:
                        continue
                    transit = self._insert_transit(draft, step)
                    transit.q = step.q  # IK starts from the pre-pose's solution (same orientation)
                elif transit.candidate + 1 < len(self._transit_candidates(draft, transit)):
                    transit.candidate += 1
                    transit.target = self._transit_target(draft, transit)
                else:
                    continue
                moved = draft.sync() if draft.sync is not None else []  # re-timed: belt targets move
                pending[i] = [s for s in draft.steps if s is transit or s in moved]
            if not pending:
                return
            self._solve_waypoints(drafts, pending)

    def _check_clearance(self, drafts: list[_Draft]) -> None:
        """Prune the children whose transfer moves still pass too close to a surface or a box."""
        margin = self.config.clearance.margin if self.config.clearance is not None else 0.0
        for i, (step, gap, obstacle, point, part) in self._clearance_violations(drafts).items():
            xyz = ", ".join(f"{v:.3f}" for v in point)
            drafts[i].fail(
                f"the {step.mode} move to waypoint {step.name!r} passes {part} {gap * 1000:.0f} mm above {obstacle} "
                f"at world ({xyz}) (clearance margin {margin * 1000:.0f} mm, straight joint-space path)",
                waypoint=step.name, pose=step.target)
            logger.debug("pruned %s", drafts[i].failure)

    def _clearance_violations(self, drafts: list[_Draft]) -> dict[int, tuple]:
        """Per draft with a violation: (step, clearance, obstacle, world point, 'the gripper' | box name) of its
        worst checked move, sampled along the straight joint-space path from the previous waypoint."""
        config = self.config.clearance
        if config is None:
            return {}
        rows, paths = [], []
        s = torch.linspace(0.0, 1.0, config.samples, dtype=self.robot.dtype, device=self.robot.device)[:, None]
        for i, draft in enumerate(drafts):
            if draft.failure is not None:
                continue
            q, t = draft.robot.q, draft.robot.time
            for step in draft.steps:
                if step.q is not None and step.checked:
                    rows.append((i, step, t, t + step.duration))
                    paths.append(q + s * (step.q - q))
                if step.q is not None:
                    q = step.q
                t += step.duration
        if not rows:
            return {}
        tcp = self.tcp_pose(torch.cat(paths)).reshape(len(rows), config.samples, 4, 4)
        worst: dict[int, tuple] = {}
        for (i, step, t0, t1), poses in zip(rows, tcp):
            draft = drafts[i]
            held = draft.world.held if step.mode in ("hold", "throw") else None
            gap, obstacle, point, part, _ = self.clearance(poses, draft.world, t0, t1, held, exclude={draft.action.box})
            if gap < config.margin and (i not in worst or gap < worst[i][1]):
                worst[i] = (step, gap, obstacle, point, part)
        return worst

    def clearance(self, poses: np.ndarray, world: WorldState, t0: float, t1: float, held: HeldBox | None = None,
                  exclude=()) -> tuple[float, str | None, np.ndarray | None, str | None, int]:
        """The least clearance of the gripper's hull (``clearance.gripper_min`` .. ``gripper_max`` in the TCP
        frame) and of ``held``'s corners at the TCP ``poses`` ``[K, 4, 4]`` (world) over the obstacles of
        ``world`` during [t0, t1] (`_obstacles`; ``exclude``: boxes left out, besides the held one):
        (clearance m, obstacle, world point, part: "the gripper" or the held box's name, index into
        ``poses``); (inf, None, None, None, -1) when no point lies over an obstacle."""
        config = self.config.clearance
        lo, hi = np.asarray(config.gripper_min), np.asarray(config.gripper_max)
        parts = [("the gripper", box_corners(hi - lo) + (hi + lo) / 2)]  # [8, 3] in the TCP frame
        if held is not None:
            parts.append((held.name, box_corners(self.scene.box(held.name).size, held.grasp)))
        obstacles = self._obstacles(world, t0, t1, exclude={*exclude, held.name if held is not None else None})
        best: tuple = (math.inf, None, None, None, -1)
        for part, local in parts:
            points = (poses[:, None, :3, :3] @ local[None, :, :, None])[..., 0] + poses[:, None, :3, 3]
            gap, index, obstacle = lowest_clearance(points.reshape(-1, 3), obstacles)
            if gap < best[0]:
                best = (gap, obstacle, points.reshape(-1, 3)[index], part, index // len(local))
        return best

    def _obstacles(self, world: WorldState, t0: float, t1: float, exclude) -> list[tuple]:
        """What a transfer move must clear: table tops, the belt, bin rims, and every other box's top where
        it is at the move's start and end (belt boxes move)."""
        obstacles = [(s.name, s.centre, np.array(s.size) / 2, s.yaw, s.top_z) for s in self.scene.surfaces()]
        obstacles += [(b.name, b.centre, np.array(b.size[:2]) / 2, b.yaw, b.rim_z) for b in self.scene.bins]
        for name, placement in world.boxes.items():
            if name in exclude or placement.where == "gripper":
                continue
            size = self.scene.box(name).size
            for t in ((t0, t1) if placement.moving else (t0,)):
                pose = placement.pose_at(t)
                obstacles.append((name, pose[:2, 3], np.array(size[:2]) / 2, yaw_of(pose[:3, :3]), pose[2, 3] + size[2] / 2))
        return obstacles

    def _retime(self, drafts: list[_Draft]) -> None:
        """Stretch the free and hold motions that the IK solutions make too fast, then re-time what depends
        on the end time (``_Draft.sync``): waits shrink or grow, and a belt box's grasp moves to where the box
        is at the new end, which is solved again and may need a longer motion in turn; a child whose timing
        has not settled after ``_RETIME_ROUNDS`` rounds is pruned."""
        active = [i for i, draft in enumerate(drafts) if draft.failure is None]
        for round_ in range(_RETIME_ROUNDS + 1):
            moved = {}
            for i in active:
                draft = drafts[i]
                if self._stretch(draft) and draft.sync is not None:
                    steps = draft.sync()
                    if steps and draft.failure is None:
                        moved[i] = steps
            if not moved:
                return
            if round_ == _RETIME_ROUNDS:
                for i in moved:
                    drafts[i].fail(f"its timing did not settle in {_RETIME_ROUNDS} rounds of stretching motions to the "
                                   f"velocity limits and aiming at the moving box again")
                return
            self._solve_waypoints(drafts, moved)
            active = [i for i in moved if drafts[i].failure is None]

    def _stretch(self, draft: _Draft) -> bool:
        """Time each free or hold motion (a throw's swing and follow-through keep their timing: the release
        is a timed event) to its nominal duration or, if longer, ``velocity_margin`` times
        max_j |Δq_j| / q̇_max,j (from its current IK solutions). Returns whether any duration changed."""
        margin = self.config.timing.velocity_margin
        qd_max = self.robot.planning_limits.qd_max.to(draft.robot.q)
        timed = draft.throw["swing"] if draft.throw is not None else len(draft.steps)
        q, changed = draft.robot.q, False
        for index, step in enumerate(draft.steps):
            if step.q is None:
                continue
            if index < timed and step.mode in ("free", "hold"):
                needed = margin * float(((step.q - q).abs() / qd_max).max())
                nominal_N, nominal_dt = step.nominal
                slow = needed > nominal_N * nominal_dt * (1 + 1e-9)
                N, dt = self._knots(needed, True, _ceil) if slow else step.nominal
                changed |= (N, dt) != (step.N, step.dt)
                step.N, step.dt = N, dt
            q = step.q
        return changed

    def _throw_releases(self, drafts: list[_Draft]) -> None:
        """Each throw's release joint velocity and its wind-up and follow-through in joint space.

        The release velocity is the qd of least *largest* limit-scaled speed, min_qd max_j |qd_j| / qd_max,j
        subject to J_box qd = v_launch (a linear programme): the velocity box bounds each joint
        separately, so this is the release the limits allow most easily (the least 2-norm solution
        needed 1.5-2x the limits on the conveyor scene where this one needs 0.8x). A release above
        ``throw.max_speed_ratio`` of the limits is pruned. The swing accelerates uniformly from rest at
        the wind-up, q_w = q_r - qd_r T_swing / 2, and the follow-through decelerates uniformly to rest at
        q_s = q_r + qd_r T_follow / 2; both must lie inside the joint box. The clearance check then covers
        lift -> wind-up, the swing (with the held box) and the follow-through (`_clearance_violations`)."""
        if not drafts:
            return
        config = self.config.throw
        q = torch.stack([d.steps[d.throw["swing"]].q for d in drafts])
        jacobian = frame_jacobian(self.robot, q, self.config.ik.frame).detach().cpu().numpy()  # base axes
        tcp = self.tcp_pose(q)
        limits = self.robot.planning_limits
        qd_max, q_max = limits.qd_max.detach().cpu().numpy(), limits.q_max.detach().cpu().numpy()
        for draft, jac, pose in zip(drafts, jacobian, tcp):
            info = draft.throw
            # Launch from where the IK solution holds the box (within the IK tolerance of the nominal pose).
            position = (pose @ info["grasp"])[:3, 3]
            launch = ballistic_launch(position, info["target"], config.launch_angle, self.config.gravity)
            if launch is None:
                draft.fail(f"{draft.action.place}'s opening lies above the launch line from the reached release point")
                continue
            info.update(tcp_pose=pose, position=position, velocity=launch[0], flight_time=launch[1])
            lever = self.base_inverse[:3, :3] @ (position - pose[:3, 3])
            box_jacobian = jac[:3] - np.cross(lever, jac[3:].T).T  # v_box = v_tcp + w x r = (J_v - [r]x J_w) qd
            scaled = min_max_solution(box_jacobian * qd_max, self.base_inverse[:3, :3] @ launch[0])
            if scaled is None:
                draft.fail("no joint velocity at the release point gives the box its launch velocity (singular arm)")
                continue
            qd = qd_max * scaled
            info["speed_ratio"] = ratio = float(np.abs(scaled).max())
            if ratio > config.max_speed_ratio:
                draft.fail(f"the throw into {draft.action.place} needs {ratio:.2f}x the joint velocity limits at the "
                           f"release (at most {config.max_speed_ratio:.2f}x allowed): launch speed "
                           f"{np.linalg.norm(launch[0]):.2f} m/s")
                continue
            swing, follow = draft.steps[info["swing"]], draft.steps[info["swing"] + 1]
            windup = draft.steps[info["swing"] - 1]
            q_release = swing.q.detach().cpu().numpy()
            for step, q_step in ((windup, q_release - qd * swing.duration / 2), (follow, q_release + qd * follow.duration / 2)):
                outside = np.flatnonzero(np.abs(q_step) > q_max)
                if outside.size:
                    j = int(outside[0])
                    draft.fail(f"the throw's {step.name} would put joint {j + 1} at {q_step[j]:.3f} rad, outside its "
                               f"limit {q_max[j]:.2f} rad")
                    break
                step.q = torch.as_tensor(q_step, dtype=self.robot.dtype, device=self.robot.device)
                step.target = self.tcp_pose(step.q)  # the pose it reaches, as for IK waypoints
            if draft.failure is None:
                info["qd"] = torch.as_tensor(qd, dtype=self.robot.dtype, device=self.robot.device)
                # The action ends when the box rests in the bin: the arm waits (still) for the rest of the flight.
                vz, drop = float(launch[0][2]), float(position[2] - info["rest_z"])
                landing = (vz + math.sqrt(vz * vz + 2 * self.config.gravity * drop)) / self.config.gravity
                if landing > follow.duration:
                    draft.steps.append(self._step("landing", landing - follow.duration, "free", follow.gripper_width,
                                                  wait=True))

    # -- results -------------------------------------------------------------------------------
    def _assemble(self, drafts: list[_Draft]) -> list[MotionRequest]:
        finals = [self._final_q(d) for d in drafts]
        alive = [i for i, d in enumerate(drafts) if d.failure is None]
        final_tcp = dict(zip(alive, self.tcp_pose(torch.stack([finals[i] for i in alive])))) if alive else {}
        requests = []
        for i, draft in enumerate(drafts):
            if draft.failure is not None:
                requests.append(MotionRequest(draft.action, (), None, None, draft.robot.time, draft.failure, draft.wait))
                continue
            segments, throw = self._segments(draft)
            t_end = draft.end_time
            world, at_contact = draft.finish(final_tcp[i], t_end)
            last = segments[-1]
            robot = RobotState(last.goal_q, last.goal_qd, t_end, last.gripper_width, at_contact)
            requests.append(MotionRequest(draft.action, segments, world, robot, draft.robot.time, None, draft.wait, throw))
        return requests

    @staticmethod
    def _final_q(draft: _Draft) -> torch.Tensor:
        q = draft.robot.q
        for step in draft.steps:
            if step.q is not None:
                q = step.q
        return q

    def _segments(self, draft: _Draft) -> tuple[tuple[Segment, ...], ThrowRelease | None]:
        zero = torch.zeros_like(draft.robot.q)
        throw = None
        if draft.throw is not None:
            info = draft.throw
            release_time = draft.robot.time + sum(step.duration for step in draft.steps[: info["swing"] + 1])
            throw = ThrowRelease(release_time, info["tcp_pose"], info["position"], info["velocity"], info["flight_time"],
                                 info["target"], draft.steps[info["swing"]].q, info["qd"], info["speed_ratio"])
        q, qd, t = draft.robot.q, draft.robot.qd, draft.robot.time
        box = draft.action.box
        segments = []
        for index, step in enumerate(draft.steps):
            goal_q = q if step.q is None else step.q
            goal_qd = throw.qd if throw is not None and index == draft.throw["swing"] else zero
            segments.append(Segment(draft.action.name, step.name, step.mode, q, goal_q, qd, goal_qd, step.N, step.dt, t,
                                    box, step.gripper_width, self.config.gripper.force,
                                    step.q is None, step.target, step.checked))
            q, qd, t = goal_q, goal_qd, t + step.duration
        return tuple(segments), throw


@dataclasses.dataclass(frozen=True)
class SegmentBatch:
    """Segments of one mode and knot count, stacked for one ``OCProblem``: ``x0``/``x_goal`` [B, 2n],
    ``dt`` [B]; ``members[b]`` = (request index, segment index) of row b; ``boxes[b]`` its object."""

    mode: str
    N: int
    x0: torch.Tensor
    x_goal: torch.Tensor
    dt: torch.Tensor
    members: tuple[tuple[int, int], ...]
    boxes: tuple[str | None, ...]

    @property
    def B(self) -> int:
        return len(self.members)


def batch_segments(requests: Sequence[MotionRequest], include_stationary: bool = False) -> list[SegmentBatch]:
    """Group the segments of feasible requests into batches of equal (mode, N), in first-seen order.

    An ``OCProblem`` has one knot count N and one mode, so the segments of all children of a node form one
    problem per (mode, N) pair: ``OCProblem(robot, b.x0, b.x_goal, b.N, b.dt, mode=b.mode)``. With the
    default timing (fixed dt) N follows each segment's duration, and a configuration has only a few
    distinct durations, so there are few groups; ``TimingConfig.knots_per_segment`` fixes N so that every
    mode is a single batch (dt then varies per row, which ``OCProblem`` accepts as a [B] tensor).
    Stationary segments (gripper actions, waits: the arm holds still) are left out unless asked for;
    their trajectory is the constant q. Use :func:`request_totals` to sum per-row results per request.
    """
    groups: dict[tuple[str, int], list[tuple[int, int, Segment]]] = {}
    for r, request in enumerate(requests):
        if not request.feasible:
            continue
        for s, segment in enumerate(request.segments):
            if segment.stationary and not include_stationary:
                continue
            groups.setdefault((segment.mode, segment.N), []).append((r, s, segment))
    batches = []
    for (mode, N), rows in groups.items():
        segments = [segment for _, _, segment in rows]
        batches.append(SegmentBatch(
            mode=mode, N=N,
            x0=torch.stack([segment.x0 for segment in segments]),
            x_goal=torch.stack([segment.x_goal for segment in segments]),
            dt=torch.tensor([segment.dt for segment in segments], dtype=segments[0].start_q.dtype),
            members=tuple((r, s) for r, s, _ in rows),
            boxes=tuple(segment.box for segment in segments),
        ))
    return batches


def request_totals(batches: Sequence[SegmentBatch], values: Sequence[torch.Tensor], n_requests: int) -> torch.Tensor:
    """Sum per-row values (e.g. each batch's trajectory costs [B]) into a total per request [n_requests]."""
    totals = torch.zeros(n_requests, dtype=torch.float64)
    for batch, value in zip(batches, values):
        if value.shape != (batch.B,):
            raise ValueError(f"values for a batch of {batch.B} rows must have shape [{batch.B}], got {tuple(value.shape)}")
        index = torch.tensor([r for r, _ in batch.members])
        totals.index_add_(0, index, value.detach().to(torch.float64).cpu())
    return totals
