"""The in-progress records that the query's steps pass along: a `Draft` per child, its `Step`s (segments
before IK), a throw's `ThrowDraft`, and how a duration becomes knots (N, dt) by the timing config.

Every step of `GeometricQuery.evaluate` edits drafts in place: sketching appends steps, IK fills in their
joint goals, the throw step places the wind-up and follow-through, clearance adds transits, retiming
stretches durations; assembling turns the surviving drafts into `MotionRequest`s.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np
import torch

from .actions import ParsedAction
from .config import TimingConfig
from .segments import Infeasibility
from .state import RobotState, WorldState


def ceil_knots(ratio: float) -> int:
    """Knots that cover a duration (a waiting box has arrived, a stretched motion is slow enough)."""
    return math.ceil(ratio - 1e-9)


def knots(timing: TimingConfig, duration: float, motion: bool, rounding: Callable[[float], int]) -> tuple[int, float]:
    """(N, dt) for a segment of ``duration``: the fixed knot count for motions if configured, else
    N = rounding(T / dt)."""
    if timing.knots_per_segment is not None and motion:
        return timing.knots_per_segment, duration / timing.knots_per_segment
    return max(1, rounding(duration / timing.dt)), timing.dt


# Steps are told apart by identity (a draft's step names are unique; their arrays do not compare).
@dataclasses.dataclass(eq=False)
class Step:
    """A segment before IK: its waypoint (world TCP pose) or None for a stationary one; ``q``: its IK
    solution (or, for a joint step, its joint goal); ``nominal``: its configured (N, dt), which
    `sydebo.query.timing.stretch` may lengthen. ``checked``: a motion whose path the clearance check
    covers (transfer moves, transits, the throw's wind-up, swing and follow-through); ``transfer``: one
    that may be given a transit (``transit``: the one inserted before it; ``transit_dropped``: IK could
    not reach it); ``optional``: a transit, dropped rather than pruning its child when IK fails.
    ``clears_own_box``: the check covers the action's own box too (`sydebo.query.clearance.left_out`)."""

    name: str
    interaction: str
    N: int
    dt: float
    gripper_width: float
    target: np.ndarray | None = None
    q: torch.Tensor | None = None
    nominal: tuple[int, float] = (0, 0.0)
    checked: bool = False
    transfer: bool = False
    transit: "Step | None" = None
    transit_dropped: bool = False
    optional: bool = False
    start_pose: np.ndarray | None = None  # a transit's: the TCP pose the move starts from
    candidate: int = 0  # a transit's: which of `sydebo.query.transits.transit_candidates` it aims at
    clears_own_box: bool = False

    @property
    def duration(self) -> float:
        return self.N * self.dt


def timed_step(timing: TimingConfig, name: str, duration: float, interaction: str, width: float,
               target: np.ndarray | None = None, wait: bool = False, transfer: bool = False) -> Step:
    """A segment of ``duration`` discretised by the timing config: N = round(T / dt) (waits: ceil, so
    the box has arrived), or the fixed ``knots_per_segment`` for motions. ``transfer``: the long move to
    a pre-pose (clearance-checked, may get a transit)."""
    N, dt = knots(timing, duration, target is not None, ceil_knots if wait else round)
    return Step(name, interaction, N, dt, width, target, nominal=(N, dt), checked=transfer, transfer=transfer)


def joint_step(timing: TimingConfig, name: str, duration: float, interaction: str, width: float) -> Step:
    """A motion whose goal is set in joint space later (``step.q``; no IK waypoint): the throw's wind-up
    and follow-through, placed from the release state (`sydebo.query.throw`). Clearance-checked like a
    transfer move (no transit: a throw that fails is pruned)."""
    N, dt = knots(timing, duration, True, round)
    return Step(name, interaction, N, dt, width, None, nominal=(N, dt), checked=True)


@dataclasses.dataclass
class ThrowDraft:
    """A throw being drafted: it aims the box at ``target`` (the bin opening's centre) from the held
    ``grasp`` (box in the TCP frame); ``swing``: the index of the swing among the draft's steps;
    ``rest_z``: the box centre's height once it rests in the bin. `sydebo.query.throw.throw_releases`
    sets the release: ``tcp_pose``, box ``position`` and launch ``velocity`` (world), ``flight_time``,
    the release joint velocity ``qd`` and its ``speed_ratio`` to the limits."""

    target: np.ndarray
    grasp: np.ndarray
    swing: int
    rest_z: float
    tcp_pose: np.ndarray | None = None
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None
    flight_time: float | None = None
    speed_ratio: float | None = None
    qd: torch.Tensor | None = None


# finish(final TCP pose in the world, end time) -> (world after, robot ends at a contact)
Finish = Callable[[np.ndarray, float], tuple[WorldState, bool]]


@dataclasses.dataclass
class Draft:
    """One child in progress: its action, the state it starts from (``tcp``: the TCP pose in the world
    there), its steps, how the world looks after it (``finish``), and why it failed, if it did."""

    action: ParsedAction
    world: WorldState
    robot: RobotState
    tcp: np.ndarray
    steps: list[Step] = dataclasses.field(default_factory=list)
    finish: Finish | None = None
    failure: Infeasibility | None = None
    wait: float = 0.0
    throw: ThrowDraft | None = None
    # Re-times what depends on when the motion ends (waits, belt-box targets) after durations change;
    # returns the steps whose targets moved, to be solved again.
    sync: Callable[[], list[Step]] | None = None
    synced_end: float | None = None  # the end time the last sync aimed at (a dropped transit changes it)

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

    def pose_before(self, step: Step) -> np.ndarray:
        """The TCP pose the move to ``step`` starts from: the last waypoint before it, else the start's."""
        index = self.steps.index(step)
        return next((s.target for s in reversed(self.steps[:index]) if s.target is not None), self.tcp)

    def q_before(self, step: Step) -> torch.Tensor:
        """The joint vector the move to ``step`` starts from: the last solved one before it, else the start's."""
        index = self.steps.index(step)
        return next((s.q for s in reversed(self.steps[:index]) if s.q is not None), self.robot.q)

    @property
    def final_q(self) -> torch.Tensor:
        """The joint vector at the end: the last solved one, else the start's."""
        return next((s.q for s in reversed(self.steps) if s.q is not None), self.robot.q)
