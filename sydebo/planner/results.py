"""What the planner's steps hand each other: the optimised pieces and edges, the plan, and the telemetry.

The lowest module of `sydebo.planner`: stage 1, stage 2, the assembly and `plan` import these records
from here, and nothing here imports a step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import torch

from ..query import MotionRequest, MotionSegment
from ..robot import RobotModel
from ..trajectory import RunData

ProgressFn = Callable[[str, dict], None]
"""``progress(kind, data)``: a search event as it happens (``search_start``, ``expand``, ``refine``,
``subtask_solved``), its ``data`` with the event's ``time`` (s since `plan` started). When one plan is
asked for, ``subtask_solved`` is emitted as each subtask of it is solved (the solution is then final)
and carries that subtask's ``segments`` (`sydebo.trajectory.Segment`s, as the plan will hold them),
which the plan's own ``search_events`` leave out."""


@dataclasses.dataclass(frozen=True)
class Payload:
    """A held box merged into the arm: the loaded ``model`` (`sydebo.robot.with_payload`) and its JSON
    ``spec`` (box, frame, mass, principal inertia, pose in the frame) recorded in the plan."""

    model: RobotModel
    spec: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class PushContact:
    """Stage 2 of a push stroke beyond the arm state (the push mode's box and contact force), robot base
    frame: ``box_position [N+1, 2]`` (the box centre, at height ``box_height``), ``lam [N+1, 3]`` (the
    gripper's force on the box in the contact frame (n, t, z); knot k+1 holds interval k's), ``frame``
    (rows n, t, z in base axes), the largest friction-cone violation over the intervals (N) and the
    record's ``spec`` (the box, the model's parameters, the box target, the arm's end reference)."""

    box_position: torch.Tensor
    box_height: float
    lam: torch.Tensor
    frame: torch.Tensor
    friction_violation: float
    spec: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class SegmentSolution:
    """One query segment's optimised trajectory: ``x [N+1, 14]`` (the arm's), ``u [N, 7]``, its J, solver
    status, largest dynamics gap and (stage 2) ADMM iterations and residual histories per block."""

    segment: MotionSegment
    to_mode: str
    x: torch.Tensor
    u: torch.Tensor
    cost: float
    status: str
    defect: float
    admm_iterations: int | None = None
    residuals: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    limit_excess: Mapping[str, float] = dataclasses.field(default_factory=dict)
    warm_start: str | None = None  # stage 2: "stage1" or "cubic"
    payload: Payload | None = None  # stage 2 of a carrying piece: the arm with the held box merged in
    contact: PushContact | None = None  # stage 2 of a push stroke: the push mode's box and contact force
    clearance: Mapping[str, Any] | None = None  # stage 2: the pair closest to its bound (`stage2._avoiding`)
    collision_cost: float = 0.0  # stage 1: the soft collision cost (`CollisionConfig.stage1_weight`), in the edge's cost


@dataclasses.dataclass(frozen=True)
class EdgeSolution:
    """The payload of a search edge: the query's request and the optimised trajectory of each of its
    segments (``stage`` 1: batched DDP, 2: DDP-ADMM refinement)."""

    request: MotionRequest
    segments: tuple[SegmentSolution, ...]
    stage: int

    @property
    def cost(self) -> float:
        return float(sum(s.cost + s.collision_cost for s in self.segments))


@dataclasses.dataclass
class Telemetry:
    """What one `plan` call counts, times and reports: optimiser ``counts``, ``times`` per phase (s),
    the search ``events`` (kept for the record, each with its ``time`` since ``started``) and the
    caller's ``progress`` callback."""

    progress: ProgressFn | None = None
    started: float = dataclasses.field(default_factory=time.perf_counter)
    events: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    counts: dict[str, int] = dataclasses.field(default_factory=lambda: {
        "stage1_ddp_calls": 0, "stage1_problems": 0, "stage1_largest_batch": 0, "stage1_diverged": 0,
        "stage1_unconverged_edges": 0, "stage1_unconverged_segments": 0,
        "stage2_admm_calls": 0, "stage2_admm_iterations": 0, "stage2_rejections": 0, "stage2_cubic_restarts": 0,
        "stage2_collision_linearisations": 0, "stage2_collision_resolves": 0})
    times: dict[str, float] = dataclasses.field(default_factory=lambda: {"query": 0.0, "stage1_ddp": 0.0, "stage1_collision": 0.0,
                                                                          "stage2_admm": 0.0})
    searches: int = 0

    def emit(self, kind: str, segments: list | None = None, **data) -> None:
        """Record an event and pass it to ``progress``; ``segments`` (a solved subtask's) go to ``progress``
        only, so the recorded events stay JSON."""
        data["time"] = time.perf_counter() - self.started
        self.events.append({"kind": kind, **data})
        if self.progress is not None:
            self.progress(kind, data if segments is None else {**data, "segments": segments})

    @contextlib.contextmanager
    def timed(self, phase: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            self.times[phase] += time.perf_counter() - started


@dataclasses.dataclass
class Plan(RunData):
    """A planner result: a `RunData` (one `Segment` per action, in order) plus what the planner knows.

    ``status``: ``"solved"`` or why not (a `SearchStatus` value, or ``"symbolic_error"``);
    ``cost``: the plan's total cost (``total_cost``: Σ J_path + J_discrete, refined where refined);
    ``search_cost``: the same from stage 1; ``subtasks``: per subtask its objects, goals, actions, cost
    and search outcome; ``stats``: search and optimiser counters; ``report``: `explain()`'s text.
    Segment ``info`` holds the subtask index, the stage, J_discrete and each optimised piece (name,
    interaction, optimiser mode, N, dt, status, cost, defect, ADMM iterations); ``residuals`` the
    stage-2 histories, keyed ``"<piece>/<block>"``. A run folder holds it: `sydebo.records.save_plan`,
    `sydebo.records.load_plan`.
    """

    status: str = "solved"
    cost: float = math.nan
    search_cost: float = math.nan
    subtasks: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    stats: dict[str, Any] = dataclasses.field(default_factory=dict)
    report: str = ""

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    @property
    def total_cost(self) -> float:  # the search's cost, not only the trajectories' (RunData's)
        return self.cost

    def explain(self) -> str:
        return self.report

    def action_table(self) -> str:
        """A human-readable table: one row per action with its times, costs and solver status."""
        rows = [("#", "subtask", "action", "t_start", "t_end", "J_path", "J_discrete", "status")]
        for i, s in enumerate(self.segments):
            rows.append((str(i), str(s.info.get("subtask", "")), s.action, f"{s.t_start:.2f}", f"{s.t_end:.2f}",
                         f"{s.cost:.6g}", f"{s.info.get('discrete_cost', 0.0):.6g}", s.status))
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
        lines.append(f"total cost {self.cost:.6g} (stage 1: {self.search_cost:.6g}), {len(self.segments)} actions, "
                     f"{self.duration:.2f} s, status {self.status}")
        return "\n".join(lines)

    def summary(self) -> dict[str, Any]:
        """The plan without trajectories, as JSON values (what ``plan.json`` holds)."""
        return {"status": self.status, "report": self.report, "actions": self.actions, "total_cost": self.cost,
                "search_cost": self.search_cost, "duration": self.duration, "subtasks": self.subtasks,
                "stats": self.stats, "timings": self.timings,
                "action_costs": [{"action": s.action, "J_path": s.cost, "J_discrete": s.info.get("discrete_cost")}
                                 for s in self.segments]}
