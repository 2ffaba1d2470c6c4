"""Executing a plan in a world that does not behave as predicted: observe, believe, correct.

`execute(plan)` runs the plan on the MuJoCo plant (`Simulation`, 1 kHz, the tracking controller) in the
true world a `Disturbance` describes, and judges the result on the simulated state (`Outcome`).

**Observing.** At ``observation_rate`` the executor sees every box's pose, as the disturbance's
sensor gives it (``observation_noise``, ``observation_delay``: `BoxObserver`), and keeps a `Belief`:
the boxes where they were seen, and the belt's velocity estimated from the boxes riding on it.

**Deciding.** After every observation the executor predicts, for the next contact event of the plan --
the next grasp or push stroke -- where its box will be when the event begins, and compares that with
where the plan expects it (the box pose the plan records for that event). While a box rides the belt it
decides only once the belt's velocity is known (fitted over a full ``belief_window`` with the belt
running steadily: `Belief.belt_settled`). When the prediction is off by more than ``event_tolerance``, with ``replan=True``
(``replan=False`` runs the plan open loop) it corrects, the cheapest way first:

* **retime** -- the part of the error along the belt is a box early or late: the wait before its
  approach (or before its push stroke) is shortened or lengthened by the time the box needs to reach
  the planned point at the believed belt velocity, or, for a late box with no wait ahead, the arm holds
  still at its next rest point for as long; everything after moves by as much (the joint trajectory is
  unchanged). Only waits and rest points after the previous grasp or push count: holding before that
  one would make its own box, riding on, arrive early;
* **bend** -- what remains of a grasp's error (up to ``deform_limit``) moves the grasp: the approach
  bends toward the new grasp pose before its final descent and the lift bends back to the plan
  (`Deformer`), if the bent motion stays within the robot's limits and no closer to the believed scene
  than the planned one (or the query's clearance margin);
* **replan** -- otherwise, the actions from the next rest point of the arm through the end of the box's
  episode (its release, throw or push) are planned again from the believed world (`Replanner`: the
  geometric query, then stage 2 warm-started from the current solution shifted in time);
* **retry** -- when a grasp misses (the simulator welds no box: the gripper's centre was not inside
  it), the symbolic situation has changed: the box is still where it stood and the gripper is empty.
  The box's actions are planned again from the observed state at once: approach, grasp and the rest
  of its episode, then the plan continues;
* **resequence** -- a box that waits on a surface is seen elsewhere for a while (knocked off the belt
  or a table, tipped over, into a bin), or a grasp missed a box no longer where its approach left it:
  the symbolic search runs again from the observed state (`sydebo.sim.situation`: unreachable goals
  reported, the actions of a box left with no goal dropped, subtasks whose planned actions no longer
  apply searched again), and what changed is planned from the next rest point, with the kept box
  episodes after it until the new motion joins the rest of the plan (`Replanner.join`).

**Latency.** Corrections run in simulated time: the wall-clock time each takes is charged to the
simulation, and the arm carries on with the schedule it has until a correction takes effect; no new
decision is taken while one is being computed. A retiming
changes the schedule from ``RETIME_LEAD`` ahead, a bend from ``BEND_LEAD`` or 1.5 times the slowest
bend so far ahead (computed again 2.5 times its latency ahead when it took longer than that). A replan
takes over at a rest point of the arm (the start of an action, or during a wait) at least
``latency_budget`` ahead (the larger of the configured one and 1.5 times the slowest replan so far);
while the planner computes, the arm carries on with its current plan and, when a replan is not ready at
its hand-over point, holds its pose there until it is (the new plan starting that much later). A retry
holds the arm still from the missed grasp on.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np
import pandas as pd
import torch

from ..config import setting, validate
from ..query.clearance import CLEARANCE_TOLERANCE
from ..robot import load_robot
from ..symbolic import fact_arguments, fact_predicate
from ..threads import on_library_threads
from ..trajectory import RunData, Segment, as_rundata
from .belief import Belief
from .disturbance import BoxObserver, Disturbance, SampleRanges
from .errors import SimError
from .outcome import Outcome, evaluate_outcome
from .plant import FINGERTIPS, SimConfig
from .deform import Deformer
from .replan import Replanned, Replanner
from .situation import PlaceChange, SymbolicSituation
from .simulation import Simulation
from .tracking import resolve_scene, _world_from_base, hold_end, reference

REPLAN_COLUMNS = ("t", "reason", "latency", "actions_replaced", "status")
EPISODE_ENDS = ("release", "throw", "push")  # the actions that end a box's episode
GRIPPER_PIECES = ("close", "open")  # pieces in contact with a box: no hand-over there
FRAME_RATE = 50.0  # Hz: the frames of the arm and the boxes kept for replay
RETIME_LEAD = 0.1  # s: a retiming changes the schedule from this far ahead (it takes about 10 ms)
BEND_LEAD = 0.5  # s: a bend begins at least this far ahead (it takes 0.2-1 s), or 1.5 times the slowest so far
MIN_RETIME = 0.02  # s: a smaller change of a wait is not worth making (the box moves < 1 mm meanwhile)
MIN_WAIT_KNOT = 0.002  # s: a shortened wait keeps its knots at least this far apart (two simulator steps)
REST_SPEED = 0.05  # rad/s: a knot this slow is at rest (a refined piece ends within ADMM's tolerance of rest)


@dataclasses.dataclass(frozen=True)
class ExecutionConfig:
    """Executor settings (YAML: `sydebo.config.load`). ``sim``: the plant and controller;
    ``observation_rate`` (Hz) of the box sensor; ``event_tolerance`` (m): how far a box may be predicted
    from where the plan expects it at its grasp or push before the executor replans; ``deform_limit``
    (m): the largest grasp correction made by bending the plan (larger ones are replanned);
    ``push_tolerance`` (m): how far a belt box may be off across the belt at its push (the stroke starts
    behind its face: the query's ``push.standoff``, 6 cm on the conveyor) before that counts; ``belief_window``
    (s): the observations the belt velocity is fitted over; ``latency_budget`` (s): how far ahead a
    replan's hand-over is set at least; ``max_replans``: a cap per execution; ``observation_seed``: the
    sensor noise's generator."""

    sim: SimConfig = SimConfig()
    observation_rate: float = setting("positive", default=20.0)
    # m: the gripper opens 100 mm around boxes up to 65 mm wide: a grasp 12 mm off still closes around its
    # box with 5 mm to spare on each side (a correction of less is not needed)
    event_tolerance: float = setting("positive", default=0.012)
    deform_limit: float = setting("positive", default=0.25)
    push_tolerance: float = setting("non_negative", default=0.03)
    belief_window: float = setting("positive", default=1.0)
    latency_budget: float = setting("non_negative", default=1.0)
    max_replans: int = setting("at_least_one", default=40)
    observation_seed: int = 0

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass
class ExecutionReport:
    """What `execute` measured. ``success``: every goal holds on the simulated state, no box the plan
    does not move was disturbed and no unintended contact is deeper than 1 mm (`Outcome`). Tables:
    ``goals`` (goal, satisfied, detail), ``boxes`` (box, planned_x/y/z, sim_x/y/z, error, ...),
    ``contacts`` (the unintended ones: t, geom_a, geom_b, depth, force, ...), ``replans`` (t, reason,
    latency, actions_replaced, status). Tracking errors (commanded minus simulated, of the plan as it
    was executed: ``run``): ``fingertip_error_mean``/``max`` (m), ``joint_error_max`` (rad). Kept for plots
    and replay: ``t``, ``q_ref``, ``q`` at every simulator step, and the frames ``frame_t``, ``frame_q``
    ``[F, 7]`` and ``frame_boxes`` (box name -> ``[F, 7]`` position and quaternion w, x, y, z) at
    ``FRAME_RATE``, the last one after the settling time."""

    success: bool
    goals: pd.DataFrame
    boxes: pd.DataFrame
    contacts: pd.DataFrame
    replans: pd.DataFrame
    fingertip_error_mean: float
    fingertip_error_max: float
    joint_error_max: float
    run: RunData
    outcome: Outcome
    disturbance: Disturbance
    t: np.ndarray
    q_ref: np.ndarray
    q: np.ndarray
    frame_t: np.ndarray
    frame_q: np.ndarray
    frame_boxes: dict[str, np.ndarray]
    wall_time: float

    def summary(self) -> dict[str, Any]:
        latency = self.replans.loc[self.replans["status"] != "skipped", "latency"]
        return {"success": self.success, "goals_satisfied": int(self.goals["satisfied"].sum()),
                "goals": len(self.goals), "unintended_contacts": int((self.contacts["depth"] > 1e-3).sum())
                if len(self.contacts) else 0, "replans": int((self.replans["status"] != "skipped").sum()),
                "replan_latency_median": float(latency.median()) if len(latency) else math.nan,
                "replan_latency_max": float(latency.max()) if len(latency) else math.nan,
                "fingertip_error_mean": self.fingertip_error_mean, "fingertip_error_max": self.fingertip_error_max,
                "duration": self.run.duration, "wall_time": self.wall_time}


# ------------------------------------------------------------------------------------------------
# The schedule: the plan as it is being executed
# ------------------------------------------------------------------------------------------------
def _verb(action: str) -> str:
    return fact_predicate(action)


def _box(action: str) -> str | None:
    arguments = fact_arguments(action)
    return arguments[1] if len(arguments) > 1 else None


class _Schedule:
    """The segments being executed, each with the index of the plan action it performs (a replanned
    action may be split: its executed part, then its new remainder)."""

    def __init__(self, run: RunData):
        self.segments = list(run.segments)
        self.actions = list(range(len(self.segments)))
        self._hint = 0

    @property
    def end(self) -> float:
        return self.segments[-1].t_end

    def index_at(self, t: float) -> int | None:
        """The segment running at ``t`` (None between segments and after the last)."""
        hint = self._hint
        if hint < len(self.segments) and self.segments[hint].t_start <= t + 1e-9 <= self.segments[hint].t_end + 2e-9 \
                and (hint + 1 == len(self.segments) or self.segments[hint + 1].t_start > t + 1e-9):
            return hint  # the stepping loop asks about consecutive times
        starts = [segment.t_start for segment in self.segments]
        i = int(np.searchsorted(starts, t + 1e-9, side="right")) - 1
        if i >= 0 and t <= self.segments[i].t_end + 1e-9:
            self._hint = i
            return i
        return None

    def latest(self) -> dict[int, Segment]:
        """The last segment of each plan action."""
        return {action: segment for action, segment in zip(self.actions, self.segments)}

    def shift_after(self, index: int, delta: float) -> None:
        """Move every segment after ``index`` by ``delta`` seconds."""
        for i in range(index + 1, len(self.segments)):
            self.segments[i] = _shifted(self.segments[i], delta)

    def hold(self, index: int, knot: int, duration: float) -> None:
        """Hold the arm still for ``duration`` at knot ``knot`` of segment ``index`` (a rest point): the
        segment is split there, and everything after moves by ``duration``."""
        segment = self.segments[index]
        if 0 < knot < segment.n_intervals:
            head, tail = _truncated(segment, float(segment.t[knot])), _tail(segment, knot)
            self.segments[index: index + 1] = [head, tail]
            self.actions[index: index + 1] = [self.actions[index]] * 2
            self.shift_after(index, duration)
        else:
            self.shift_after(index - (knot == 0), duration)

    def splice(self, t_h: float, first: int, last: int, new: tuple[Segment, ...]) -> None:
        """Replace plan actions ``first`` .. ``last`` from ``t_h`` on by ``new`` (one segment per action:
        as many as replaced, or another number after a symbolic replan); later segments move by the
        change of the end time and their actions' indices by the change of count."""
        keep, keep_actions, old_end, after = [], [], t_h, []
        for segment, action in zip(self.segments, self.actions):
            if first <= action <= last:
                old_end = segment.t_end
                if int(np.count_nonzero(segment.t <= t_h + 1e-9)) >= 2:  # its executed part stays
                    keep.append(_truncated(segment, t_h))
                    keep_actions.append(action)
            elif action > last:
                after.append((segment, action))
            else:
                keep.append(segment)
                keep_actions.append(action)
        delta = new[-1].t_end - old_end if new else t_h - old_end
        moved = len(new) - (last - first + 1)
        self.segments = keep + list(new) + [_shifted(s, delta) for s, _ in after]
        self.actions = keep_actions + list(range(first, first + len(new))) + [a + moved for _, a in after]

    def first_segment(self, action: int) -> int:
        """The schedule index of plan action ``action``'s first segment."""
        return self.actions.index(action)


def _is_event(action: str) -> bool:
    """Whether ``action`` is a contact event the executor predicts: a grasp or a push stroke."""
    verb = _verb(action)
    return verb.startswith("grasp") or verb == "push"


def _episode_length(actions) -> int:
    """How many of ``actions`` make up the first box's episode (through its release, throw or push)."""
    for i, action in enumerate(actions):
        if _verb(action) in EPISODE_ENDS:
            return i + 1
    return len(actions)


def _common_ends(old, new) -> tuple[int, int]:
    """(how many actions ``old`` and ``new`` begin with alike, how many of the rest they end with alike)."""
    same = 0
    while same < min(len(old), len(new)) and old[same] == new[same]:
        same += 1
    tail = 0
    while tail < min(len(old), len(new)) - same and old[-1 - tail] == new[-1 - tail]:
        tail += 1
    return same, tail


def _shifted(segment: Segment, delta: float) -> Segment:
    if delta == 0.0:
        return segment
    return dataclasses.replace(segment, t=segment.t + delta)


def _truncated(segment: Segment, t_h: float) -> Segment:
    """The part of ``segment`` up to the knot at ``t_h`` (pieces cut to match)."""
    k = int(np.flatnonzero(segment.t <= t_h + 1e-9)[-1])
    pieces, knot = [], 0
    for piece in segment.info.get("pieces", []):
        if knot >= k:
            break
        pieces.append({**piece, "N": min(piece["N"], k - knot)})
        knot += piece["N"]
    poses = {name: pose[: k + 1] for name, pose in segment.object_poses.items()}
    return dataclasses.replace(segment, t=segment.t[: k + 1], q=segment.q[: k + 1], qd=segment.qd[: k + 1],
                               tau=segment.tau[:k], lam=None if segment.lam is None else segment.lam[:k],
                               gripper=None if segment.gripper is None else segment.gripper[: k + 1],
                               object_poses=poses, info={**segment.info, "pieces": pieces})


def _tail(segment: Segment, knot: int) -> Segment:
    """The part of ``segment`` from knot ``knot`` on (pieces cut to match)."""
    pieces, start = [], 0
    for piece in segment.info.get("pieces", []):
        end = start + piece["N"]
        if end > knot:
            pieces.append({**piece, "N": end - max(start, knot)})
        start = end
    poses = {name: pose[knot:] for name, pose in segment.object_poses.items()}
    return dataclasses.replace(segment, t=segment.t[knot:], q=segment.q[knot:], qd=segment.qd[knot:],
                               tau=segment.tau[knot:], lam=None if segment.lam is None else segment.lam[knot:],
                               gripper=None if segment.gripper is None else segment.gripper[knot:],
                               object_poses=poses, info={**segment.info, "pieces": pieces})


def _retimed(segment: Segment, piece_name: str, delta: float, now: float) -> tuple[Segment, float] | None:
    """``segment`` with its stationary piece ``piece_name`` lasting ``delta`` longer (its knots still
    ahead of ``now`` spread again over the new span), the knots after it moved as much, and that change:
    a shortening is cut to leave the knots ahead `MIN_WAIT_KNOT` apart. None when the piece is over or
    the change would be under `MIN_RETIME`."""
    knot = 0
    for piece in segment.info.get("pieces", []):
        start, end = knot, knot + piece["N"]
        knot = end
        if piece["name"] != piece_name:
            continue
        first = max(start + 1, int(np.searchsorted(segment.t, now + 1e-6)))
        if first > end:
            return None
        t = segment.t.copy()
        delta = max(delta, t[first - 1] + MIN_WAIT_KNOT * (end - first + 1) - t[end])
        if abs(delta) < MIN_RETIME:
            return None  # nothing left to shorten
        new_end = t[end] + delta
        t[first:end + 1] = np.linspace(t[first - 1], new_end, end - first + 2)[1:]
        t[end + 1:] += delta
        return dataclasses.replace(segment, t=t), delta
    return None


# ------------------------------------------------------------------------------------------------
# The executor
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Pending:
    """A replan waiting for its hand-over ``t_h``: ``segments`` in place of plan actions ``first`` ..
    ``last``; after a symbolic replan also the new ``actions``, the states ``before`` them and the place
    ``changes`` they answer."""

    t_h: float
    first: int
    last: int
    segments: tuple[Segment, ...]
    actions: tuple[str, ...] | None = None
    before: tuple = ()
    changes: tuple[PlaceChange, ...] = ()


class _Executor:
    """One execution: the simulation, the schedule, the sensor, the belief and the replanner."""

    def __init__(self, plan, scene, disturbance: Disturbance, replan: bool, config: ExecutionConfig):
        self.run = as_rundata(plan)
        if not self.run.segments:
            raise SimError("the plan has no segments to execute")
        self.scene, self.config, self.disturbance = scene, config, disturbance
        self.robot = load_robot(scene.robot.model)
        first = self.run.segments[0]
        self.sim = Simulation(scene, config.sim, disturbance, self.robot, q0=first.q[0], qd0=first.qd[0],
                              t0=first.t_start)
        self.schedule = _Schedule(self.run)
        self.observer = BoxObserver(disturbance, np.random.default_rng(config.observation_seed))
        self.belief = Belief(scene, config.belief_window)
        self.replanner = Replanner(plan, scene, self.robot, seed=self.run.seed or 0) if replan else None
        self.situation = SymbolicSituation(scene) if replan else None
        if self.situation is not None:  # refuses a plan whose actions do not replay in the scene's task
            self.situation.state(self.replanner.actions, len(self.replanner.actions))
        self.deformer = Deformer(self.robot, scene)
        self.replans: list[dict[str, Any]] = []
        self.pending: _Pending | None = None  # a replan waiting for its hand-over
        self.settled_events: set[tuple[int, str]] = set()  # (plan action, box) events given up on
        self._references: dict[int, Any] = {}
        self.slowest = 0.0  # s: the slowest replan so far
        self.slowest_bend = 0.0  # s: the slowest bend so far
        self.busy_until = -math.inf  # s: a correction is being computed until then (no new decision before)

    # -- the reference --------------------------------------------------------------------------
    def _reference(self, segment: Segment):
        """The segment's reference at the simulator's steps (cached while the segment is scheduled)."""
        cached = self._references.get(id(segment))
        if cached is None or cached[0] is not segment:
            live = {id(s) for s in self.schedule.segments}
            self._references = {k: v for k, v in self._references.items() if k in live}
            cached = (segment, reference(RunData([segment]), self.config.sim.timestep, self.robot))
            self._references[id(segment)] = cached
        return cached[1]

    def command_at(self, t: float):
        """(q_ref, qd_ref, qdd_ff, held box) at time ``t``: the running segment's reference, or between
        segments the last state held still."""
        index = self.schedule.index_at(t)
        if index is None:
            before = [s for s in self.schedule.segments if s.t_end <= t + 1e-9]
            last = before[-1] if before else self.schedule.segments[0]
            nxt = next((s for s in self.schedule.segments if s.t_start > t), None)
            # the box held on both sides of the gap stays held: the one the last segment holds or grasps
            gripped = last.held_object or (_box(last.action) if _verb(last.action).startswith("grasp") else None)
            held = gripped if nxt is not None and gripped is not None and nxt.held_object == gripped else None
            zero = np.zeros_like(last.q[-1])
            return (last.q[-1] if before else last.q[0]), zero, zero, held
        segment = self.schedule.segments[index]
        ref = self._reference(segment)
        k = min(int(round((t - ref.t[0]) / self.config.sim.timestep)), ref.t.size - 1)
        held = segment.held_object if t < hold_end(segment) - 1e-9 or self._holds_on(index) else None
        return ref.q[k], ref.qd[k], ref.qdd_dynamics[k], held

    def _holds_on(self, index: int) -> bool:
        """Whether segment ``index`` holds its box to its end and the next one holds the same box (a hold
        split it, or a correction joined there): the box is not let go between them."""
        segment = self.schedule.segments[index]
        if segment.held_object is None or hold_end(segment) < segment.t_end - 1e-9 or index + 1 >= len(self.schedule.segments):
            return False
        return self.schedule.segments[index + 1].held_object == segment.held_object

    # -- deciding -------------------------------------------------------------------------------
    def next_event(self, t: float) -> tuple[int, str, float, np.ndarray] | None:
        """The next grasp or push not begun: (schedule index, box, start time, expected box position)."""
        for i, segment in enumerate(self.schedule.segments):
            if segment.t_start <= t:
                continue
            if _is_event(segment.action):
                box = _box(segment.action)
                if box in segment.object_poses:
                    return i, box, segment.t_start, segment.object_poses[box][0, :3]
        return None

    def decide(self, t: float) -> None:
        if t < self.busy_until or self._watch_symbols(t):
            return
        event = self.next_event(t)
        if event is None:
            return
        index, box, t_event, expected = event
        action = self.schedule.actions[index]
        if (action, box) in self.settled_events or not self.belief.seen(box) or self.situation.away(box):
            return  # a box seen off its place is left to the symbolic watch until that is confirmed or gone
        if self.belief.rides(box) and not self.belief.belt_settled():
            return  # the belt's velocity is not known yet: keep watching
        error = (self.belief.position(box, t_event) - expected)[:2]
        if _verb(self.schedule.segments[index].action) == "push":
            error = self._push_error(box, error)
        if np.linalg.norm(error) <= self.config.event_tolerance:
            return
        if len(self.replans) >= self.config.max_replans:
            return
        reason = f"{box} predicted {100 * np.linalg.norm(error):.1f} cm from where the plan meets it at t = {t_event:.2f} s"
        if not (self._retime(t, index, box, error, reason) or self._deform(t, index, box, error, reason)):
            self._replan(t, index, box, reason)

    def _along_belt(self, box: str, error: np.ndarray) -> tuple[float, np.ndarray] | None:
        """(the part of ``error`` along the believed belt velocity, in seconds of belt travel; that part as
        a vector), or None when ``box`` does not ride a moving belt."""
        velocity = self.belief.belt_velocity()[:2]
        speed2 = float(velocity @ velocity)
        if not self.belief.rides(box) or speed2 <= 0:
            return None
        seconds = float(error @ velocity) / speed2
        return seconds, seconds * velocity

    def _push_error(self, box: str, error: np.ndarray) -> np.ndarray:
        """The part of a push's error that matters: a box on the belt off across it (along the stroke)
        by up to ``push_tolerance`` is still met by the stroke, which starts behind its face."""
        split = self._along_belt(box, error)
        if split is None:
            return error
        along = split[1]
        return along if np.linalg.norm(error - along) <= self.config.push_tolerance else error

    def _retime(self, t: float, index: int, box: str, error: np.ndarray, reason: str) -> bool:
        """Shift the event in time, if the error lies along the belt (module docstring): a wait before it
        shrinks or grows, or, for a late box, the arm holds at its next rest point before the event."""
        started = time.perf_counter()
        split = self._along_belt(box, error)
        if split is None:
            return False
        along, along_vector = split
        if np.linalg.norm(along_vector) <= self.config.event_tolerance:
            return False  # what is off lies across the belt: the grasp moves instead (`_deform`)
        delta = -along  # the box reaches the planned point this much later (across it, `_deform` follows)
        for j in range(index - 1, self._after_previous_event(index) - 1, -1):  # a wait since the last event
            segment = self.schedule.segments[j]
            if segment.t_end <= t:
                break
            if any(p["name"] == "wait" for p in segment.info.get("pieces", [])):
                retimed = _retimed(segment, "wait", delta, t + RETIME_LEAD)
                if retimed is not None:  # all of the shift, or as much as the wait has (a bend does the rest)
                    self.schedule.segments[j], applied = retimed
                    self.schedule.shift_after(j, applied)
                    self._record(t, f"{reason}: the wait moved by {applied:+.2f} s", time.perf_counter() - started, 0,
                                 "retimed")
                    return True
        if delta <= 0:
            return False
        rest = [p for p in self._rest_points(t + RETIME_LEAD, index) if not self._final_approach(*p[1:], index)]
        if not rest:
            return False
        t_hold, j, k = rest[0]
        self.schedule.hold(j, k, delta)
        self._record(t, f"{reason}: the arm holds {delta:.2f} s at t = {t_hold:.2f} s", time.perf_counter() - started,
                     0, "retimed")
        return True

    def _deform(self, t: float, index: int, box: str, error: np.ndarray, reason: str) -> bool:
        """Move the grasp of event ``index`` by ``error`` (module docstring): the approach bends toward the
        new grasp pose before its final descent, the grasp and the lift move with it, and the next piece
        bends back to the plan."""
        started = time.perf_counter()
        if not _verb(self.schedule.segments[index].action).startswith("grasp") or index == 0 \
                or index + 1 >= len(self.schedule.segments) or np.linalg.norm(error) > self.config.deform_limit:
            return False
        lead = max(BEND_LEAD, 1.5 * self.slowest_bend)  # the bend starts once it is computed
        deformed = self.deformer.bend(self.schedule.segments[index - 1: index + 2], t + lead, np.append(error, 0.0))
        latency = time.perf_counter() - started
        self.slowest_bend = max(self.slowest_bend, latency)
        if deformed is not None and latency > lead:  # slower than foreseen: begin it later
            deformed = self.deformer.bend(self.schedule.segments[index - 1: index + 2], t + 2.5 * latency,
                                          np.append(error, 0.0))
        if deformed is None or self._too_close(t, index, deformed[0]):
            return False
        self.schedule.segments[index - 1: index + 2] = deformed
        self._record(t, f"{reason}: the grasp moved by {100 * np.linalg.norm(error):.1f} cm",
                     time.perf_counter() - started, 0, "deformed")
        return True

    def _too_close(self, t: float, index: int, bent: Segment) -> bool:
        """Whether the bent approach to event ``index`` passes closer to the believed scene than the
        planned one does, where that is within the query's clearance margin (`GeometricQuery.clearance`)."""
        query = self.replanner.query
        if query.config.clearance is None:
            return False
        planned = self.schedule.segments[index - 1]
        world = self.replanner.believed_world(self.schedule.actions[index - 1], self.belief, t)
        ahead = planned.t > t
        if not ahead.any():
            return False
        t0, box = float(planned.t[ahead][0]), _box(planned.action)

        def gap(q: np.ndarray) -> float:
            poses = query.tcp_pose(torch.from_numpy(np.ascontiguousarray(q[ahead])))
            return query.clearance(poses, world, t0, planned.t_end, exclude={box})[0]

        return gap(bent.q) < min(query.config.clearance.margin, gap(planned.q)) - CLEARANCE_TOLERANCE

    def _rest_points(self, earliest: float, index: int) -> list[tuple[float, int, int]]:
        """(time, schedule index, knot) of every point before schedule segment ``index`` and from
        ``earliest`` on where the arm is at rest and free of contact: the ends of motion pieces, the
        start of a segment, and every knot of a wait; all after the contact event before ``index`` (a
        grasp or push): holding the arm before that one would make its box, riding on, arrive early."""
        points = []
        for j in range(self._after_previous_event(index), index):
            segment = self.schedule.segments[j]
            if segment.t_end < earliest:
                continue
            knot = 0
            for piece in segment.info.get("pieces", []):
                start, end = knot, knot + piece["N"]
                knot = end
                if piece["name"] in GRIPPER_PIECES:
                    continue
                knots = range(start, end + 1) if piece["name"] == "wait" else (start, end)
                for k in knots:
                    if segment.t[k] >= earliest - 1e-9 and np.abs(segment.qd[k]).max() < REST_SPEED:
                        points.append((float(segment.t[k]), j, k))
        return sorted(set(points))

    def _after_previous_event(self, index: int) -> int:
        """The schedule index after the last grasp or push segment before ``index`` (0: none)."""
        for j in range(index - 1, -1, -1):
            if _is_event(self.schedule.segments[j].action):
                return j + 1
        return 0

    def _handover(self, t: float, index: int) -> tuple[float, int, int] | None:
        """The earliest rest point at least the latency budget ahead, before event ``index``'s final
        approach (the last motion piece before it): (time, schedule index, knot)."""
        points = [p for p in self._rest_points(t + self._latency_budget(), index)
                  if not self._final_approach(*p[1:], index)]
        return points[0] if points else None

    def _latency_budget(self) -> float:
        """How far ahead (s) a replan's hand-over lies at least: the configured budget, or 1.5 times the
        slowest replan so far."""
        return max(self.config.latency_budget, 1.5 * self.slowest)

    def _final_approach(self, j: int, k: int, index: int) -> bool:
        """Whether knot ``k`` of schedule segment ``j`` lies after the start of the last motion piece
        before event ``index`` (replanning from there cannot change how the gripper meets the box)."""
        if j != index - 1:
            return False
        pieces = self.schedule.segments[j].info.get("pieces", [])
        return k > sum(p["N"] for p in pieces[:-1]) if pieces else False

    def _episode_end(self, action: int, box: str) -> int:
        """The plan action that ends ``box``'s episode from ``action`` on."""
        actions = self.replanner.actions
        for i in range(action, len(actions)):
            if _verb(actions[i]) in EPISODE_ENDS and _box(actions[i]) == box:
                return i
        return len(actions) - 1

    def _resumes_at(self, last: int) -> np.ndarray | None:
        """The configuration the schedule resumes from after plan action ``last`` (None: it ends there)."""
        after = [s for s, a in zip(self.schedule.segments, self.schedule.actions) if a > last]
        return after[0].q[0] if after else None

    def _replan(self, t: float, index: int, box: str, reason: str) -> None:
        if self.replanner is None:
            return
        handover = self._handover(t, index)
        event = (self.schedule.actions[index], box)
        if handover is None:
            self.settled_events.add(event)
            self._record(t, f"{reason}: no rest point before its final approach to replan at", 0.0, 0, "skipped")
            return
        t_h, j, k = handover
        segment = self.schedule.segments[j]
        self._plan(t, t_h, self.schedule.actions[j], self._episode_end(event[0], box), segment.q[k], segment.qd[k],
                   k == 0, reason, event)

    def retry(self, t: float, box: str) -> None:
        """A missed grasp of ``box``: plan its approach, grasp and episode again from now, or, when the box
        is no longer on the surface its approach left it on, search the task again (module docstring)."""
        if self.replanner is None or len(self.replans) >= self.config.max_replans:
            return
        index = self.schedule.index_at(t)
        action = self.schedule.actions[index if index is not None else -1]
        actions = self.replanner.actions
        approach = max(i for i in range(action + 1) if _verb(actions[i]).startswith("move-to-object")
                       and _box(actions[i]) == box)
        expected = self.situation.places(self.situation.state(actions, approach)).get(box)
        if expected is not None and self.belief.seen(box):
            change = self.situation.change(box, expected, self.belief.last(box)[1])
            if change is not None:
                self._resequence(t, [change], (t, action, self.sim.q_ref, np.zeros_like(self.sim.q_ref), False),
                                 f"grasp of {box} missed", at_contact=True)
                return
        self._plan(t, t, approach, self._episode_end(action, box), self.sim.q_ref, np.zeros_like(self.sim.q_ref), False,
                   f"grasp of {box} missed: the symbolic state went back to before its approach", (action, box),
                   retry=True)

    # -- the symbolic situation -----------------------------------------------------------------
    def _actions_done(self, t: float) -> int:
        """How many plan actions are over at ``t`` (the running one is not)."""
        index = self.schedule.index_at(t)
        if index is not None:
            return self.schedule.actions[index]
        ended = [a for s, a in zip(self.schedule.segments, self.schedule.actions) if s.t_end <= t + 1e-9]
        return max(ended) + 1 if ended else 0

    def _watch_symbols(self, t: float) -> bool:
        """Check the places of the waiting boxes (`SymbolicSituation.watch`) and search the task again
        when one changed; whether a replan was started."""
        if self.situation is None or len(self.replans) >= self.config.max_replans:
            return False
        state = self.situation.state(self.replanner.actions, self._actions_done(t))
        poses = {name: self.belief.last(name)[1] for name in self.situation.boxes if self.belief.seen(name)}
        changes = self.situation.watch(t, state, poses)
        if not changes:
            return False
        handover = self._symbolic_handover(t)
        if handover is None:
            return False  # no rest point ahead yet: look again at the next observation
        t_h, j, k = handover
        segment = self.schedule.segments[j]
        return self._resequence(t, changes, (t_h, self.schedule.actions[j], segment.q[k], segment.qd[k], k == 0),
                                "the symbolic situation changed")

    def _symbolic_handover(self, t: float) -> tuple[float, int, int] | None:
        """The earliest rest point of the arm at least the latency budget ahead (`_rest_points`, between
        any two contact events; a final approach counts: the symbolic replan may abandon its event)."""
        earliest = t + self._latency_budget()
        events = [i for i, segment in enumerate(self.schedule.segments)
                  if segment.t_end > t and _is_event(segment.action)]
        for index in [*events, len(self.schedule.segments)]:
            points = self._rest_points(earliest, index)
            if points:
                return points[0]
        return None

    def _resequence(self, t: float, changes: list[PlaceChange], handover: tuple, reason: str,
                    at_contact: bool = False) -> bool:
        """Search the task again from the observed state before the hand-over's action
        (`SymbolicSituation.resequence`) and plan what changed: the new actions, then the box episodes
        kept after them, one by one, until the new motion ends where the rest of the plan resumes
        (`Replanner.join`: the first of them starts from elsewhere now); the rest is kept.
        ``handover``: (time, plan action, q, qd, at the action's start); ``at_contact``: the gripper is at
        a box (a missed grasp)."""
        started = time.perf_counter()
        t_h, first, q, qd, at_start = handover
        actions = self.replanner.actions
        what = "; ".join(change.describe() for change in changes)
        try:
            result = self.situation.resequence(self.situation.state(actions, first), actions[first:], changes)
        except SimError as error:
            self.situation.acted_on(first, changes)
            self._record(t, f"{reason}: {what}: {error}", time.perf_counter() - started, 0, "failed")
            return True
        remaining, new = actions[first:], list(result.actions)
        same, tail = _common_ends(remaining, new)  # both stay, but for the first episode after the change
        summary = f"{reason}: {what}: {result.describe()}"
        if same == len(remaining) == len(new):
            self.situation.acted_on(first, changes)
            self._record(t, summary, time.perf_counter() - started, 0, "resequenced")
            return True
        if same:  # the change begins later: hand over at the start of its first action
            first += same
            start = self.schedule.segments[self.schedule.first_segment(first)]
            t_h, q, qd, at_start = start.t_start, start.q[0], start.qd[0], True
        kept = remaining[len(remaining) - tail:]
        world = self._observed_world(first, t, changes)
        robot = self.replanner.robot_state(first, q, qd, t_h, at_start)
        if at_contact:
            robot = dataclasses.replace(robot, at_contact=True)
        bridged, chain = 0, None
        while chain is None:  # bridge episode by episode until the new motion ends where the kept plan resumes
            bridged += _episode_length(kept[bridged:])
            to_plan = new[same: len(new) - tail] + kept[:bridged]
            chain = self.replanner.query_chain(to_plan, world, robot)
            if isinstance(chain, str) or bridged == len(kept):
                break
            resumes = self.schedule.segments[self.schedule.first_segment(first + len(remaining) - same - tail
                                                                         + bridged)]
            chain = self.replanner.join(chain, resumes.q[0])
        replaced = len(remaining) - same - tail + bridged
        latest = {segment.action: segment for segment in self.schedule.segments}
        planned = Replanned((), chain, 0.0) if isinstance(chain, str) else \
            self.replanner.refine(chain, world, robot, [latest.get(a) for a in to_plan], started)
        latency = time.perf_counter() - started
        self.slowest = max(self.slowest, latency)
        if planned.failure is not None:
            self.situation.acted_on(first, changes)
            self._record(t, f"{summary}: {planned.failure}", latency, 0, "failed")
            return True
        late = max(0.0, t + latency - t_h)
        segments = tuple(_shifted(s, late) for s in planned.segments)
        self.pending = _Pending(t_h, first, first + replaced - 1, segments, tuple(to_plan), planned.before,
                                tuple(changes))
        self._record(t, summary, latency, replaced, "resequenced")
        return True

    def _observed_world(self, index: int, t: float, changes: list[PlaceChange]):
        """The believed world before action ``index`` with every changed box where it was seen."""
        world = self.replanner.believed_world(index, self.belief, t)
        boxes = dict(world.boxes)
        for change in changes:
            boxes[change.box] = dataclasses.replace(boxes[change.box], where=change.observed, slot=None)
        return dataclasses.replace(world, boxes=boxes)

    def _plan(self, t: float, t_h: float, first: int, last: int, q: np.ndarray, qd: np.ndarray, at_start: bool,
              reason: str, event: tuple[int, str], retry: bool = False) -> None:
        world = self.replanner.believed_world(first, self.belief, t)
        robot = self.replanner.robot_state(first, q, qd, t_h, at_start)
        if retry:
            robot = dataclasses.replace(robot, at_contact=True)
        result = self.replanner.replan(first, last, world, robot, self.schedule.latest(), self._resumes_at(last))
        self.slowest = max(self.slowest, result.latency)
        if result.failure is not None:
            self._record(t, f"{reason}: {result.failure}", result.latency, 0, "failed")
            self.settled_events.add(event)
            return
        late = max(0.0, t + result.latency - t_h)
        segments = tuple(_shifted(s, late) for s in result.segments)
        self.pending = _Pending(t_h, first, last, segments)
        self._record(t, reason, result.latency, last - first + 1, "retried" if retry else "replanned")

    def apply_pending(self, t: float) -> None:
        pending = self.pending
        if pending is not None and t >= pending.t_h - 1e-9:
            self.schedule.splice(pending.t_h, pending.first, pending.last, pending.segments)
            if pending.actions is not None:
                self.replanner.resequence(pending.first, pending.last, pending.actions, pending.before)
                self.situation.acted_on(pending.first, pending.changes)
            self.pending = None

    def _record(self, t, reason, latency, replaced, status):
        self.busy_until = t + latency
        self.replans.append({"t": float(t), "reason": reason, "latency": float(latency),
                             "actions_replaced": int(replaced), "status": status})


@on_library_threads
def execute(plan, scene=None, disturbance: Disturbance | None = None, replan: bool = True,
            config: ExecutionConfig = ExecutionConfig()) -> ExecutionReport:
    """Execute ``plan`` (a planner `Plan` or a run folder's `RunData`) on MuJoCo in the world
    ``disturbance`` describes against ``scene`` (None: the plan's own), observing, believing and, with
    ``replan``, replanning (module docstring). Returns the `ExecutionReport`."""
    started = time.perf_counter()
    run = as_rundata(plan)
    scene = resolve_scene(run, scene)
    if scene is None:
        raise SimError("execute needs the plan's scene (the plan names none)")
    _check_scene(run, scene)
    disturbance = disturbance or Disturbance()
    disturbance.check_scene(scene)
    executor = _Executor(plan, scene, disturbance, replan, config)
    series = _run(executor)
    sim = executor.sim
    settled = sim.settled_state(config.sim.settle_time)
    series[3].append(_frame(sim))
    executed = dataclasses.replace(executor.run, segments=executor.schedule.segments)
    outcome = evaluate_outcome(executed, scene, settled, sim.contact_log(), sim.plant.free_box_position)
    tip_error, joint_error = _tracking_errors(executor, *series[:3])
    frame_t = np.array([f[0] for f in series[3]])
    return ExecutionReport(
        success=outcome.success, goals=outcome.goals, boxes=outcome.boxes, contacts=outcome.contacts,
        replans=pd.DataFrame(executor.replans, columns=list(REPLAN_COLUMNS)),
        fingertip_error_mean=float(tip_error.mean()), fingertip_error_max=float(tip_error.max()),
        joint_error_max=float(joint_error.max()), run=executed, outcome=outcome, disturbance=disturbance,
        t=series[0], q_ref=series[1], q=series[2], frame_t=frame_t, frame_q=np.array([f[1] for f in series[3]]),
        frame_boxes={name: np.array([f[2][name] for f in series[3]]) for name in sim.plant.boxes},
        wall_time=time.perf_counter() - started)


def _check_scene(run: RunData, scene) -> None:
    """Refuse a plan whose actions name objects the scene lacks (a plan made for another scene)."""
    known = {scene.robot.name, *(b.name for b in scene.boxes), *(t.name for t in scene.tables),
             *(b.name for b in scene.bins), *([scene.belt.name] if scene.belt is not None else [])}
    named = {name for segment in run.segments for name in fact_arguments(segment.action)}
    missing = sorted(named - known)
    if missing:
        raise SimError(f"the plan was made for scene {run.scene or 'unnamed'!r}: its actions name "
                       f"{', '.join(missing)}, which scene {scene.name!r} lacks")


def _run(executor: _Executor):
    """The stepping loop: command, step, observe, decide, retry missed grasps. Returns the commanded and
    simulated joints at every step and the frames (the arm and every box's pose) at ``FRAME_RATE``."""
    sim, config = executor.sim, executor.config
    dt = config.sim.timestep
    every = max(1, int(round(1.0 / (config.observation_rate * dt))))
    every_frame = max(1, int(round(1.0 / (FRAME_RATE * dt))))
    times, q_ref_log, q_log, frames = [], [], [], []
    step = 0
    while sim.t <= executor.schedule.end + 1e-9:
        t = sim.t
        executor.apply_pending(t)
        q_ref, qd_ref, qdd_ff, held = executor.command_at(t)
        attempt = sim.command(q_ref, qd_ref, qdd_ff, held)
        times.append(t)
        q_ref_log.append(sim.q_ref)
        q_log.append(sim.q)
        if step % every_frame == 0:
            frames.append(_frame(sim))
        if attempt is not None and not attempt.grasped:
            executor.retry(t, attempt.box)
        sim.step()
        if step % every == 0:
            state = sim.state()
            seen_at = max(0.0, t - executor.disturbance.observation_delay)
            executor.belief.update(seen_at, executor.observer.observe(t, state.box_poses))
            if executor.replanner is not None and executor.pending is None:
                executor.decide(t)
        step += 1
    return np.array(times), np.array(q_ref_log), np.array(q_log), frames


def _frame(sim: Simulation) -> tuple[float, np.ndarray, dict[str, np.ndarray]]:
    return sim.t, sim.q, {name: sim.data.qpos[box["qpos"]: box["qpos"] + 7].copy() for name, box in sim.plant.boxes.items()}


def _tracking_errors(executor: _Executor, t, q_ref, q):
    from ..kinematics import frame_pose

    with torch.no_grad():
        tips_ref = np.stack([frame_pose(executor.robot, torch.from_numpy(q_ref), name)[:, :3, 3].numpy()
                             for name in FINGERTIPS], 1)
        tips = np.stack([frame_pose(executor.robot, torch.from_numpy(q), name)[:, :3, 3].numpy()
                         for name in FINGERTIPS], 1)
    tips_ref, tips = _world_from_base(executor.sim.plant, tips_ref), _world_from_base(executor.sim.plant, tips)
    return np.linalg.norm(tips_ref - tips, axis=2).max(axis=1), np.abs(q_ref - q)


# ------------------------------------------------------------------------------------------------
# Seeded episodes
# ------------------------------------------------------------------------------------------------
def episode_disturbance(scene, episode_seed: int, magnitude: float | None = None,
                        disturbance: Disturbance | None = None, ranges: SampleRanges = SampleRanges()) -> Disturbance:
    """The world of one episode: ``disturbance`` as given, else one drawn at ``magnitude`` from the
    episode's seed within ``ranges`` (`Disturbance.sample`), else none."""
    if disturbance is not None:
        return disturbance
    if magnitude is None:
        return Disturbance()
    return Disturbance.sample(magnitude, np.random.default_rng(episode_seed), scene, ranges)


def episode_row(episode: int, seed: int, magnitude: float | None, replan: bool, report: ExecutionReport) -> dict:
    """One row of an episode table: the episode, its world and what the execution measured."""
    disturbance = report.disturbance
    offsets = np.array([o[:2] for o in disturbance.box_offsets.values()]) if disturbance.box_offsets else np.zeros((0, 2))
    return {"episode": episode, "seed": seed, "magnitude": math.nan if magnitude is None else magnitude,
            "mode": "reactive" if replan else "open loop", "belt_speed_scale": disturbance.belt_speed_scale,
            "belt_delay": disturbance.belt_delay,
            "largest_box_offset": float(np.linalg.norm(offsets, axis=1).max()) if len(offsets) else 0.0,
            **report.summary()}

