"""What the query answers: per child a `MotionRequest` of `MotionSegment`s (or the `Infeasibility` that
pruned it), a throw's `ThrowRelease`, and the segments of many children batched per (interaction, N) for
the trajectory optimiser (`batch_segments`, `request_totals`).

Every segment starts and ends at rest, except around a throw's release: the swing ends at the nominal
release joint velocity and the follow-through starts from it (``MotionSegment.goal_qd`` / ``start_qd``).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import torch

from .actions import ParsedAction
from .state import RobotState, WorldState

# What the gripper does with the action's box during a segment: "free" (empty, or the box not yet
# attached), "hold" (attached: carrying, releasing, winding up), "push" (the stroke), "throw" (the swing).
# The planner maps each to the optimiser mode of `sydebo.to` it is optimised as.
INTERACTIONS = ("free", "hold", "push", "throw")


@dataclasses.dataclass(frozen=True)
class MotionSegment:
    """One trajectory-optimisation segment: from (start_q, start_qd) to (goal_q, goal_qd) in N steps of dt
    (duration = N * dt, from absolute time ``t_start``). ``interaction``: what the gripper does with the box
    (one of ``INTERACTIONS``); ``box``: the object the action involves (attached to the arm in hold and
    throw, in contact in push, the one being approached in free motion); ``gripper_width`` /
    ``gripper_force``: the finger command during the segment. ``stationary``: the arm holds still (a
    gripper action or a wait); ``target``: the waypoint's TCP pose in the world, None when stationary;
    ``checked``: a motion whose path must keep the clearance margin (transfer moves, transits, the throw's
    pieces: `ClearanceConfig`), not one that ends at or leaves a contact; ``clears_own_box``: that check
    covers ``box`` too (`sydebo.query.clearance.left_out`)."""

    action: str
    name: str
    interaction: str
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
    clears_own_box: bool = False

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
    segments: tuple[MotionSegment, ...]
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
    def motion_segments(self) -> tuple[MotionSegment, ...]:
        return tuple(segment for segment in self.segments if not segment.stationary)


@dataclasses.dataclass(frozen=True)
class SegmentBatch:
    """Segments of one interaction and knot count, stacked for one ``OCProblem``: ``x0``/``x_goal`` [B, 2n],
    ``dt`` [B]; ``members[b]`` = (request index, segment index) of row b; ``boxes[b]`` its object."""

    interaction: str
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
    """Group the segments of feasible requests into batches of equal (interaction, N), in first-seen order.

    An ``OCProblem`` has one knot count N and one mode, so the segments of all children of a node form one
    problem per (interaction, N) pair, optimised in the mode the caller maps the interaction to
    (``sydebo.planner.resolve_to_modes``). With the default timing (fixed dt) N follows each segment's
    duration, and a configuration has only a few distinct durations, so there are few groups;
    ``TimingConfig.knots_per_segment`` fixes N so that every interaction is a single batch (dt then varies
    per row, which ``OCProblem`` accepts as a [B] tensor). Stationary segments (gripper actions, waits: the
    arm holds still) are left out unless asked for; their trajectory is the constant q. Use
    :func:`request_totals` to sum per-row results per request.
    """
    groups: dict[tuple[str, int], list[tuple[int, int, MotionSegment]]] = {}
    for r, request in enumerate(requests):
        if not request.feasible:
            continue
        for s, segment in enumerate(request.segments):
            if segment.stationary and not include_stationary:
                continue
            groups.setdefault((segment.interaction, segment.N), []).append((r, s, segment))
    batches = []
    for (interaction, N), rows in groups.items():
        segments = [segment for _, _, segment in rows]
        batches.append(SegmentBatch(
            interaction=interaction, N=N,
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
