"""The bilevel planner (paper §III, Algorithm 1): symbolic search whose edges are costed by trajectory
optimisation, subtask by subtask.

    scene -> PDDL task (sydebo.symbolic) -> causal-graph subtasks, solved in order (sydebo.search)
      expand a node:  geometric query of all children (sydebo.query: waypoints, batched IK)
                      stage 1: ONE batched DDP solve per (mode, N) group of all children's segments
                      g = parent.g + J_path + J_discrete
      at a goal:      stage 2: DDP-ADMM (joint, velocity and torque boxes) of every segment of the path,
                      chained (each segment starts at the refined end of the previous one), warm-started
                      from stage 1; a rejected path sends the search on to the next-best goal
    -> Plan (a sydebo.trajectory.RunData): one Segment per action, costs, subtasks, statistics, timings

Contact modes: the query labels segments free / hold / push / throw. They are optimised as arm-only
motion (``STAND_IN_MODES``; the contact modes of ``sydebo.to`` carry the object's state and are not built
here), but in stage 2 a held box is part of the dynamics: carrying pieces use the arm with the box merged
into its last link (`sydebo.robot.with_payload`), so τ carries the box, and every segment records λ, the
gripper's wrench on the box it holds or pushes (`_wrenches`). `resolve_to_modes` gives the mapping
(``Plan.metadata["to_modes"]``).

Every segment of the path is optimised, the stationary ones (gripper actions, waits) included, so each
action's trajectory is the optimiser's dynamically consistent (x, u) and stage 1 and stage 2 cost the
same segments. See docs/planner.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from sydebo.query import GeometricQuery, MotionRequest, batch_segments, load_query_config, default_query_config
from sydebo.query import Segment as QuerySegment
from sydebo.query import MODES as QUERY_MODES
from sydebo.records import load_rundata, write_run
from sydebo.contact import box_model
from sydebo.dynamics import forward_dynamics, rnea
from sydebo.kinematics import frame_jacobian
from sydebo.robot import RobotModel, load_robot, with_payload
from sydebo.scenes import Scene, scene_to_dict
from sydebo.search import EdgeCost, RefineResult, Root, SearchConfig, SearchResult, Solution, search_chain, search_subtask
from sydebo.symbolic import problem_from_scene
from sydebo.symbolic.errors import SymbolicError
from sydebo.to import MODES as TO_MODES
from sydebo.to.contact_models import ContactConfig, matrix_to_quaternion
from sydebo.to import ADMMOptions, DDPOptions, OCProblem, cubic_warm_start, default_blocks, solve_admm, solve_ddp
from sydebo.trajectory import RunData, Segment

# The TO mode each query mode is optimised as while its own mode cannot be built from a segment.
STAND_IN_MODES = {"free": "free", "hold": "free", "push": "free", "throw": "free"}
# Query modes in which the action's box moves with the gripper.
_CARRYING_MODES = {"hold", "throw"}

ProgressFn = Callable[[str, dict], None]


class PlannerConfigError(ValueError):
    """A planner configuration with an unknown key or a value of the wrong kind."""


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
def _options(cls, data: Mapping[str, Any] | None, name: str, nested: Mapping[str, type] | None = None):
    """A frozen options dataclass from a YAML mapping: unknown keys rejected, lists made tuples."""
    if data is None:
        return cls()
    if not isinstance(data, Mapping):
        raise PlannerConfigError(f"{name} must be a mapping, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise PlannerConfigError(f"unknown {name} keys {unknown}; known: {sorted(known)}")
    values = {}
    for key, value in data.items():
        if nested and key in nested:
            value = _options(nested[key], value, f"{name}.{key}")
        elif isinstance(value, list):
            value = tuple(value)
        values[key] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:
        raise PlannerConfigError(f"{name}: {error}") from None


def _plain(options) -> dict[str, Any]:
    """An options dataclass as plain YAML/JSON values (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(options).items()}


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner settings (YAML: ``PlannerConfig.from_dict(yaml.safe_load(text))`` or ``load(path)``).

    ``search``: the multi-stage search (budgets, look-ahead, α, action preferences; `SearchConfig`).
    ``ddp``: stage 1's batched DDP (`DDPOptions`). ``admm``: stage 2's DDP-ADMM (`ADMMOptions`; its
    ``ddp``/``stage1`` entries are nested mappings). ``refine``: run stage 2 (off: plans keep stage-1
    trajectories, whose segments start at the query's nominal states, so they are not continuous to
    1e-9). ``query``: a query config name or path (None: the scene scenario's built-in one).
    ``dt`` / ``knots_per_segment``: override the query's discretisation (quick runs: dt 0.05).
    """

    search: SearchConfig = SearchConfig()
    ddp: DDPOptions = DDPOptions()
    admm: ADMMOptions = ADMMOptions()
    refine: bool = True
    query: str | None = None
    dt: float | None = None
    knots_per_segment: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.refine, bool):
            raise PlannerConfigError(f"refine must be true or false, got {self.refine!r}")
        if self.dt is not None and not (isinstance(self.dt, (int, float)) and self.dt > 0):
            raise PlannerConfigError(f"dt must be a positive number or null, got {self.dt!r}")
        if self.knots_per_segment is not None and not (isinstance(self.knots_per_segment, int) and self.knots_per_segment >= 1):
            raise PlannerConfigError(f"knots_per_segment must be a positive integer or null, got {self.knots_per_segment!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "PlannerConfig":
        data = dict(data or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise PlannerConfigError(f"unknown planner config keys {unknown}; known: {sorted(known)}")
        try:
            search = SearchConfig.from_dict(data.pop("search", None) or {})
        except (TypeError, ValueError) as error:
            raise PlannerConfigError(f"search: {error}") from None
        ddp = _options(DDPOptions, data.pop("ddp", None), "ddp")
        admm = _options(ADMMOptions, data.pop("admm", None), "admm", {"ddp": DDPOptions, "stage1": DDPOptions})
        return cls(search=search, ddp=ddp, admm=admm, **data)

    @classmethod
    def load(cls, path: str | Path) -> "PlannerConfig":
        import yaml

        return cls.from_dict(yaml.safe_load(Path(path).read_text()))

    def to_dict(self) -> dict[str, Any]:
        admm = _plain(self.admm)
        admm["ddp"], admm["stage1"] = _plain(self.admm.ddp), _plain(self.admm.stage1)
        return {"search": self.search.to_dict(), "ddp": _plain(self.ddp), "admm": admm, "refine": self.refine,
                "query": self.query, "dt": self.dt, "knots_per_segment": self.knots_per_segment}


def resolve_to_modes(robot: RobotModel) -> dict[str, str]:
    """Query mode -> the TO mode it is optimised as: itself when registered with the arm-only state
    (q, qd), else its stand-in (``STAND_IN_MODES``; module docstring)."""
    modes = {}
    for mode in QUERY_MODES:
        spec = TO_MODES.get(mode)
        arm_only = spec is not None and set(spec.state_layout(robot)) == {"q", "qd"}
        modes[mode] = mode if arm_only else STAND_IN_MODES[mode]
    return modes


# ------------------------------------------------------------------------------------------------
# edge payloads
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Payload:
    """A held box merged into the arm: the loaded ``model`` (`with_payload`) and its JSON ``spec`` (box,
    frame, mass, principal inertia, pose in the frame) recorded in the plan."""

    model: RobotModel
    spec: Mapping[str, Any]


@dataclasses.dataclass(frozen=True)
class SegmentSolution:
    """One query segment's optimised trajectory: ``x [N+1, 14]``, ``u [N, 7]``, its J, solver status,
    largest dynamics gap and (stage 2) ADMM iterations and residual histories per block."""

    segment: QuerySegment
    to_mode: str
    x: torch.Tensor
    u: torch.Tensor
    cost: float
    status: str
    defect: float
    admm_iterations: int | None = None
    residuals: Mapping[str, np.ndarray] = dataclasses.field(default_factory=dict)
    limit_excess: Mapping[str, float] = dataclasses.field(default_factory=dict)
    warm_start: str | None = None  # stage 2: "stage1" or "cubic" (`_Planner._refine_segment`)
    payload: "Payload | None" = None  # stage 2 of a carrying piece: the arm with the held box merged in


@dataclasses.dataclass(frozen=True)
class EdgeSolution:
    """The payload of a search edge: the query's request and the optimised trajectory of each of its
    segments (``stage`` 1: batched DDP, 2: DDP-ADMM refinement)."""

    request: MotionRequest
    segments: tuple[SegmentSolution, ...]
    stage: int

    @property
    def cost(self) -> float:
        return float(sum(s.cost for s in self.segments))


# ------------------------------------------------------------------------------------------------
# the plan
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Plan(RunData):
    """A planner result: a `RunData` (one `Segment` per action, in order) plus what the planner knows.

    ``status``: ``"solved"`` or why not (a `SearchStatus` value, or ``"symbolic_error"``);
    ``cost``: the plan's total cost (``total_cost``: Σ J_path + J_discrete, refined where refined);
    ``search_cost``: the same from stage 1; ``subtasks``: per subtask its objects, goals, actions, cost
    and search outcome; ``stats``: search and optimiser counters; ``report``: `explain()`'s text.
    Segment ``info`` holds the subtask index, the stage, J_discrete and each optimised piece (name,
    query mode, TO mode, N, dt, status, cost, defect, ADMM iterations); ``residuals`` the stage-2
    histories, keyed ``"<piece>/<block>"``.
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

    def save(self, directory: str | Path, overwrite: bool = False) -> Path:
        """Write the run folder (``run.mcap``, ``summary.parquet``, ``replay.html``; `sydebo.records`).
        A plan without segments (unsolved) has nothing to record: ValueError with its report."""
        if not self.segments:
            raise ValueError(f"an unsolved plan has no trajectories to save ({self.status}): {self.report}")
        fields = {k: getattr(self, k) for k in ("status", "cost", "search_cost", "subtasks", "stats", "report")}
        run = dataclasses.replace(self, metadata={**self.metadata, "plan": fields})
        return write_run(RunData(**{f.name: getattr(run, f.name) for f in dataclasses.fields(RunData)}),
                         directory, overwrite=overwrite)

    @classmethod
    def load(cls, directory: str | Path) -> "Plan":
        """Read a run folder written by `save`."""
        run = load_rundata(directory)
        metadata = dict(run.metadata)
        fields = metadata.pop("plan", None)
        if fields is None:
            raise ValueError(f"{directory} is a run folder but not a plan (no 'plan' metadata)")
        base = {f.name: getattr(run, f.name) for f in dataclasses.fields(RunData)}
        for segment in run.segments:
            # the record pads a segment's residual histories to its longest one with NaN; ours are finite
            segment.residuals = {k: v[: int(np.flatnonzero(np.isfinite(v))[-1]) + 1] if np.isfinite(v).any() else v[:0]
                                 for k, v in segment.residuals.items()}
        return cls(**{**base, "metadata": metadata}, **fields)


# ------------------------------------------------------------------------------------------------
# the planner
# ------------------------------------------------------------------------------------------------
class _Planner:
    """Holds the query, the optimiser settings and the counters of one `plan` call; provides the
    search's ``edge_costs`` (stage 1) and ``refine`` (stage 2)."""

    def __init__(self, scene: Scene, robot: RobotModel, config: PlannerConfig, seed: int, progress: ProgressFn | None):
        query_config = load_query_config(config.query) if config.query else default_query_config(scene.scenario)
        overrides = {k: v for k, v in (("dt", config.dt), ("knots_per_segment", config.knots_per_segment)) if v is not None}
        timing = dataclasses.replace(query_config.timing, **overrides)
        query_config = dataclasses.replace(query_config, timing=timing, ik=dataclasses.replace(query_config.ik, seed=seed))
        self.robot, self.config, self.progress = robot, config, progress
        self.query = GeometricQuery(scene, robot, query_config)
        self.modes = resolve_to_modes(robot)
        self.blocks = default_blocks(robot)
        self.events: list[dict[str, Any]] = []
        self.counts = {"stage1_ddp_calls": 0, "stage1_problems": 0, "stage1_largest_batch": 0, "stage1_diverged": 0,
                       "stage2_admm_calls": 0, "stage2_admm_iterations": 0, "stage2_rejections": 0,
                       "stage2_cubic_restarts": 0}
        self.times = {"query": 0.0, "stage1_ddp": 0.0, "stage2_admm": 0.0}
        self._payloads: dict[tuple[str, bytes], Payload] = {}
        self._searches = 0

    def _emit(self, kind: str, **data) -> None:
        self.events.append({"kind": kind, **data})
        if self.progress is not None:
            self.progress(kind, data)

    # -- stage 1 -------------------------------------------------------------------------------
    def edge_costs(self, parent, operators) -> list[EdgeCost]:
        if parent.parent is None:
            self._searches += 1
            self._emit("search_start", search=self._searches, children=len(operators))
        world, robot_state = parent.world
        started = time.perf_counter()
        requests = self.query.expand(world, robot_state, [op.name for op in operators])
        self.times["query"] += time.perf_counter() - started
        alive = [r for r in requests if r.feasible]
        solved: dict[tuple[int, int], SegmentSolution] = {}
        started = time.perf_counter()
        for batch in batch_segments(alive, include_stationary=True):
            to_mode = self.modes[batch.mode]
            problem = OCProblem(self.robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=to_mode)
            result = solve_ddp(problem, self.config.ddp)
            self.counts["stage1_ddp_calls"] += 1
            self.counts["stage1_problems"] += batch.B
            self.counts["stage1_largest_batch"] = max(self.counts["stage1_largest_batch"], batch.B)
            for row, (r, s) in enumerate(batch.members):
                solved[r, s] = SegmentSolution(alive[r].segments[s], to_mode, result.x[row], result.u[row],
                                               float(result.cost[row]), result.status[row], float(result.defect[row]))
        self.times["stage1_ddp"] += time.perf_counter() - started

        answers, index = [], 0
        for request in requests:
            if not request.feasible:
                answers.append(EdgeCost.infeasible(str(request.failure), request.failure))
                continue
            pieces = tuple(solved[index, s] for s in range(len(request.segments)))
            index += 1
            diverged = [p.segment.name for p in pieces if p.status == "diverged"]
            if diverged:
                self.counts["stage1_diverged"] += 1
                answers.append(EdgeCost.infeasible(f"{request.action.name}: stage-1 DDP diverged on segment(s) {diverged}"))
                continue
            edge = EdgeSolution(request, pieces, stage=1)
            answers.append(EdgeCost.feasible(edge.cost, edge, (request.world, request.robot)))
        self._emit("expand", depth=parent.depth, action=parent.action.name if parent.action else None, g=parent.g,
                   children=len(requests), feasible=len(alive))
        return answers

    # -- stage 2 -------------------------------------------------------------------------------
    def refine(self, path) -> RefineResult:
        """DDP-ADMM of every segment of the path, in order, each starting at the previous refined end."""
        _, start = path[0].world
        x = torch.cat((start.q, start.qd))
        edges, costs = [], []
        started = time.perf_counter()
        try:
            for parent, node in zip(path[:-1], path[1:]):
                stage1: EdgeSolution = node.payload
                carried = node.world[0].held or parent.world[0].held
                pieces = []
                for piece in stage1.segments:
                    short = self._too_short(piece.segment, x)
                    if short:
                        return self._reject(path, f"{stage1.request.action.name}, segment '{piece.segment.name}': "
                                                  f"infeasible: {short}")
                    carrying = carried is not None and piece.segment.mode in _CARRYING_MODES
                    refined = self._refine_segment(piece, x, self._carrying(carried) if carrying else None)
                    if refined.status != "converged":
                        return self._reject(path, f"{stage1.request.action.name}, segment '{piece.segment.name}': "
                                                  f"DDP-ADMM ended {refined.status}")
                    pieces.append(refined)
                    x = refined.x[-1]
                edge = EdgeSolution(stage1.request, tuple(pieces), stage=2)
                edges.append(edge)
                costs.append(edge.cost)
        except ValueError as error:  # a start state outside a limit box: the path cannot be refined
            return self._reject(path, f"{node.action.name}: {error}")
        finally:
            self.times["stage2_admm"] += time.perf_counter() - started
        end_world, end_robot = path[-1].world
        robot = dataclasses.replace(end_robot, q=x[: self.robot.nq].clone(), qd=x[self.robot.nq:].clone())
        self._emit("refine", actions=len(edges), accepted=True, cost=float(sum(costs)))
        return RefineResult(True, costs, edges, world=(end_world, robot))

    def _too_short(self, segment, x0: torch.Tensor) -> str | None:
        """Why the segment cannot meet the velocity box (None if it may): some joint has to move farther
        than qd_max times the duration. ADMM cannot converge on such a segment; it would only spend its
        iteration cap."""
        nq = self.robot.nq
        qd_max = torch.as_tensor(self.robot.planning_limits.qd_max, dtype=x0.dtype)
        needed = ((segment.x_goal[:nq] - x0[:nq]).abs() / qd_max).max(0)
        duration = segment.N * segment.dt
        if float(needed.values) <= duration:
            return None
        joint = int(needed.indices)
        return (f"joint {joint + 1} must move {float((segment.x_goal[joint] - x0[joint]).abs()):.3f} rad in {duration:.2f} s, "
                f"which takes at least {float(needed.values):.2f} s at its velocity limit {float(qd_max[joint]):.2f} rad/s")

    def _refine_segment(self, piece: SegmentSolution, x0: torch.Tensor, payload: "Payload | None" = None) -> SegmentSolution:
        """DDP-ADMM of one segment from x0, warm-started from its stage-1 solution (the paper's choice) and,
        if that does not converge, once more from the cubic joint-space interpolation inside the boxes
        (`sydebo.to.cubic_warm_start`): a stage-1 solution far outside the velocity box can make ADMM diverge.
        ``payload``: the arm with the held box merged into its last link (`_carrying`), for carrying pieces."""
        segment = piece.segment
        robot = payload.model if payload is not None else self.robot
        problem = OCProblem(robot, x0, segment.x_goal, segment.N, segment.dt, mode=piece.to_mode)
        x_init = piece.x.clone()
        x_init[0] = x0  # the stage-1 solution started at the query's nominal state
        result = self._admm(problem, x_init, piece.u)
        warm_start = "stage1"
        if result.status[0] != "converged" and set(problem.state_layout) == {"q", "qd"}:
            self.counts["stage2_cubic_restarts"] += 1
            x_cubic, u_cubic = cubic_warm_start(problem)
            result, warm_start = self._admm(problem, x_cubic[0], u_cubic[0]), "cubic"
        residuals = {name: history[:, 0].detach().cpu().numpy() for name, history in result.residuals.items()}
        return SegmentSolution(segment, piece.to_mode, result.x[0], result.u[0], float(result.cost[0]), result.status[0],
                               float(result.defect[0]), int(result.admm_iterations[0]), residuals,
                               self._limit_excess(result.x[0], result.u[0]), warm_start, payload)

    def _carrying(self, held) -> "Payload":
        """The arm with ``held`` (a `HeldBox`) merged into the link carrying the TCP (`with_payload`): the
        rigid grasp as a composite body. Box mass and inertia: the notes' box models, matched by size
        (`sydebo.contact.box_model`; other sizes: a uniform box)."""
        key = (held.name, held.grasp.tobytes())
        if key not in self._payloads:
            box = box_model(self.query.scene.box(held.name).size)
            frame = self.query.config.ik.frame
            model = with_payload(self.robot, frame, np.array(held.grasp), box.mass, box.inertia)
            spec = {"box": held.name, "frame": frame, "mass": box.mass, "inertia": list(box.inertia),
                    "pose": np.asarray(held.grasp).tolist()}
            self._payloads[key] = Payload(model, spec)
        return self._payloads[key]

    def _admm(self, problem: OCProblem, x_init: torch.Tensor, u_init: torch.Tensor):
        result = solve_admm(problem, self.blocks, self.config.admm, x_init=x_init[None], u_init=u_init[None])
        self.counts["stage2_admm_calls"] += 1
        self.counts["stage2_admm_iterations"] += int(result.admm_iterations[0])
        return result

    def _limit_excess(self, x: torch.Tensor, u: torch.Tensor) -> dict[str, float]:
        """How far the dynamics-consistent (x, u) leaves each box, relative to its bound (0: inside).
        ADMM keeps x̄, ū inside and x within its primal tolerance of them, so x may leave by that much."""
        limits, nq = self.robot.planning_limits, self.robot.nq
        pairs = {"q": (x[:, :nq], limits.q_max), "qd": (x[:, nq:], limits.qd_max), "tau": (u, limits.tau_max)}
        return {name: float(((value.abs() - bound) / bound).clamp_min(0).max()) for name, (value, bound) in pairs.items()}

    def _reject(self, path, reason: str) -> RefineResult:
        self.counts["stage2_rejections"] += 1
        self._emit("refine", actions=len(path) - 1, accepted=False, reason=reason)
        return RefineResult(False, reason=reason)


def _action_segment(edge: EdgeSolution, parent_world, gripper_start: float, subtask: int, discrete_cost: float,
                    planner: "_Planner") -> Segment:
    """The optimised pieces of one action joined into one `Segment` (shared boundary knots once), with the
    boxes it moves (``object_poses``) and the contact wrench per interval (``lam``, `_wrenches`).

    The box in the gripper during the action (held after it, or before it for a release) is recorded at
    every knot: its pose = TCP(q_k) ∘ grasp, the query's grasp transform, so a placed box is recorded where
    the refined trajectory left it, not at the query's nominal slot. During a grasp it stands at its pose
    when the fingers have closed, during a release at its pose when they open (the arm is not exactly
    still in those stationary segments: ~1 mm); a thrown box flies ballistically after the release; a
    pushed box keeps its pose relative to the TCP from the stroke's start (`parent_world`: the world before
    the action)."""
    t, x, u, gripper, residuals, pieces, wrenches = [], [], [], [], {}, [], []
    width = gripper_start
    for i, piece in enumerate(edge.segments):
        s = piece.segment
        first = 0 if i == 0 else 1
        t.append(s.t_start + np.arange(s.N + 1)[first:] * s.dt)
        x.append(piece.x.detach().cpu().numpy()[first:])
        u.append(piece.u.detach().cpu().numpy())
        wrenches.append(_wrenches(piece, parent_world, planner))
        # the finger command moves linearly from the previous opening to this piece's over the piece
        gripper.append(np.linspace(width, s.gripper_width, s.N + 1)[first:])
        width = s.gripper_width
        residuals.update({f"{s.name}/{block}": history for block, history in piece.residuals.items()})
        pieces.append({"name": s.name, "mode": s.mode, "to_mode": piece.to_mode, "N": s.N, "dt": s.dt,
                       "status": piece.status, "cost": piece.cost, "defect": piece.defect,
                       "admm_iterations": piece.admm_iterations, "warm_start": piece.warm_start,
                       "payload": None if piece.payload is None else dict(piece.payload.spec),
                       "limit_excess": dict(piece.limit_excess)})
    x = np.concatenate(x)
    statuses = {p["status"] for p in pieces}
    request = edge.request
    carrying = any(p.segment.mode in _CARRYING_MODES for p in edge.segments)
    nq = x.shape[1] // 2
    tcp = planner.query.tcp_pose(torch.from_numpy(x[:, :nq]))
    held_before, held_after = parent_world.held, request.world.held
    held = held_after or held_before
    boxes = {}
    if held is not None:
        box = tcp @ held.grasp
        if held_before is None:  # a grasp: the box stands still until the fingers have closed
            box = np.broadcast_to(box[-1], box.shape)
        elif request.throw is not None:  # carried to the release, then ballistic
            box = _thrown(box, x, t, edge, held, request.world.boxes[held.name].pose[2, 3], planner.query.tcp_pose)
        elif held_after is None:  # a release: the box stays where the hand put it down
            box = np.broadcast_to(box[0], box.shape)
        boxes[held.name] = box
    elif request.action.verb == "push":
        name = request.action.box
        start = parent_world.box_pose(name, edge.segments[0].segment.t_start)
        boxes[name] = tcp @ (np.linalg.inv(tcp[0]) @ start)
    object_poses = {}
    for name, box in boxes.items():
        quaternion = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(box[:, :3, :3]))).numpy()
        object_poses[name] = np.concatenate((box[:, :3, 3], quaternion), 1)
    return Segment(action=request.action.name, t=np.concatenate(t), q=x[:, :nq], qd=x[:, nq:], tau=np.concatenate(u),
                   lam=np.concatenate(wrenches), gripper=np.concatenate(gripper),
                   held_object=request.action.box if carrying else None, object_poses=object_poses,
                   cost=edge.cost, status="converged" if statuses == {"converged"} else ",".join(sorted(statuses)),
                   residuals=residuals,
                   info={"subtask": subtask, "stage": edge.stage, "discrete_cost": discrete_cost, "wait": request.wait,
                         "pieces": pieces})


def _wrenches(piece: SegmentSolution, parent_world, planner: "_Planner") -> np.ndarray:
    """λ of a piece, ``[N, 6]`` per interval: the wrench (force N; torque N m, about the TCP, world axes)
    the gripper applies to the box it holds or pushes; zeros without contact.

    Carrying (the piece optimised with the box merged into the arm, `_Planner._carrying`): the torques
    beyond the bare arm's inverse dynamics at the same motion, Δτ = τ − RNEA_arm(q, q̇, q̈) with q̈ the
    loaded arm's forward dynamics, are Jᵀ λ for the TCP Jacobian J (6 × 7, full rank away from
    singularities): λ = (Jᵀ)⁺ Δτ, exactly the box's m (a − g) and its torque. Pushing (optimised as free
    arm motion, so τ does not carry it): the force that slides the box with the TCP on its support,
    m a + μ m g v̂ (Coulomb, μ = `ContactConfig.table_friction`, v relative to the support, horizontal).
    """
    s, robot = piece.segment, planner.robot
    lam = np.zeros((s.N, 6))
    nq = robot.nq
    x, u = piece.x.detach(), piece.u.detach()
    rotation = planner.query.base[:3, :3]
    if piece.payload is not None:
        q, qd = x[:-1, :nq], x[:-1, nq:]
        qdd = forward_dynamics(piece.payload.model, q, qd, u)
        extra = u - rnea(robot, q, qd, qdd)
        jacobian = frame_jacobian(robot, q, planner.query.config.ik.frame)  # base axes
        local = torch.linalg.lstsq(jacobian.mT, extra[..., None]).solution[..., 0].cpu().numpy()
        lam = np.concatenate((local[:, :3] @ rotation.T, local[:, 3:] @ rotation.T), 1)
    elif s.mode == "push" and s.box is not None:
        mass = box_model(planner.query.scene.box(s.box).size).mass
        jacobian = frame_jacobian(robot, x[:, :nq], planner.query.config.ik.frame)
        velocity = (jacobian[:, :3] @ x[:, nq:, None])[..., 0].cpu().numpy() @ rotation.T  # TCP = box, world
        velocity[:, 2] = 0.0
        relative = velocity - parent_world.boxes[s.box].velocity  # to the support (the belt moves)
        acceleration = np.diff(velocity, axis=0) / s.dt
        speed = np.linalg.norm(relative[:-1], axis=1, keepdims=True)
        sliding = np.where(speed > 1e-9, relative[:-1] / np.maximum(speed, 1e-300), 0.0)
        lam[:, :3] = mass * (acceleration + ContactConfig().table_friction * planner.query.config.gravity * sliding)
    return lam


def _thrown(box: np.ndarray, x: np.ndarray, t: list, edge: EdgeSolution, held, rest_z: float,
            tcp_pose: Callable[[torch.Tensor], np.ndarray], gravity: float = 9.81) -> np.ndarray:
    """Box poses [K, 4, 4] over a throw: carried (``box``) up to the swing's last knot, then a ballistic
    flight from the refined release state (velocity from TCP(q ± ε q̇) ∘ grasp) until it comes down to
    ``rest_z`` (its centre height in the bin), where it stays."""
    names = [piece.segment.name for piece in edge.segments]
    release = sum(piece.segment.N for piece in edge.segments[: names.index("swing") + 1])
    nq = x.shape[1] // 2
    q, qd, eps = torch.from_numpy(x[release, :nq]), torch.from_numpy(x[release, nq:]), 1e-6
    ahead, behind = (tcp_pose(q + sign * eps * qd) @ held.grasp for sign in (1.0, -1.0))
    velocity = (ahead[:3, 3] - behind[:3, 3]) / (2 * eps)
    times = np.concatenate(t)
    flight = times[release:] - times[release]
    position = box[release, :3, 3] + velocity * flight[:, None]
    position[:, 2] -= 0.5 * gravity * flight**2
    falling = (velocity[2] - gravity * flight) < 0
    landed = np.flatnonzero(falling & (position[:, 2] <= rest_z))
    if landed.size:  # stays where it came down
        position[landed[0]:] = position[landed[0]]
        position[landed[0]:, 2] = rest_z
    out = box.copy()
    out[release:] = box[release]
    out[release:, :3, 3] = position
    return out


def _subtask_entry(task, result: SearchResult | None, solution: Solution | None) -> dict[str, Any]:
    objects = getattr(task, "objects", None) or getattr(task, "boxes", ())
    entry = {"name": task.name, "objects": sorted(objects), "goals": sorted(task.goals)}
    if solution is not None:
        entry.update(actions=solution.actions, cost=solution.cost, search_cost=solution.search_cost,
                     refined=solution.refinement is not None)
    if result is not None:
        entry.update(status=str(result.status), explain=result.explain(),
                     nodes_expanded=result.stats.nodes_expanded, time=result.stats.time_total)
    return entry


def plan(scene: Scene, n_solutions: int = 1, decompose: bool = True, seed: int = 0,
         config: PlannerConfig | None = None, robot: RobotModel | None = None,
         progress: ProgressFn | None = None) -> "Plan | list[Plan]":
    """Plan ``scene``'s task (module docstring). Returns a `Plan`, or the ``n_solutions`` best `Plan`s
    (best first) when ``n_solutions > 1``. ``decompose=False`` searches the whole task at once (the
    scalability baseline). ``seed`` seeds the IK restarts (the only randomness). ``progress(kind,
    data)`` is called on every search event (``search_start``, ``expand``, ``refine``).

    A task that cannot be solved gives a `Plan` without segments whose ``status`` says why the search
    stopped and whose `explain()` names the failing subtask, its goals and the reasons (IK, TO status,
    symbolic dead end, budget). Symbolic errors of the scene's problem (e.g. a goal no action achieves)
    give ``status == "symbolic_error"``.
    """
    if n_solutions < 1:
        raise ValueError(f"n_solutions must be >= 1, got {n_solutions}")
    config = config or PlannerConfig()
    search_config = dataclasses.replace(config.search, n_solutions=n_solutions)
    robot = robot or load_robot(scene.robot.model)
    started = time.perf_counter()
    to_modes = resolve_to_modes(robot)
    metadata = {"to_modes": to_modes, "decompose": decompose, "n_solutions": n_solutions,
                "stand_in_modes": sorted(m for m, t in to_modes.items() if m != t)}
    common = dict(scene=scene.name, config=config.to_dict(), scene_data=scene_to_dict(scene), seed=seed)

    try:
        task = problem_from_scene(scene).load()
    except SymbolicError as error:
        report = f"the scene's symbolic problem cannot be solved: {error}"
        return _failed(common, metadata, "symbolic_error", report, [], {}, {"total": time.perf_counter() - started}, n_solutions)

    planner = _Planner(scene, robot, config, seed, progress)
    edge_costs, refine = planner.edge_costs, (planner.refine if config.refine else None)
    root = Root(planner.query.initial_state())
    if decompose:
        chain = search_chain(task, root, edge_costs, refine, search_config)
        searches = chain.searches
        candidates = [(plan_.subtasks, plan_.solutions, plan_.cost) for plan_ in chain.plans]
        status = str(chain.status)
    else:
        result = search_subtask(task, root, edge_costs, refine, search_config)
        searches = [(task, result)]
        candidates = [((task,), (solution,), solution.cost) for solution in result.solutions]
        status = "solved" if result.solutions else str(result.status)

    stats = dict(planner.counts)
    for key in ("nodes_expanded", "nodes_generated", "edges_pruned", "dead_ends", "goals_found", "refinement_calls",
                "refinement_failures", "lookahead_states"):
        stats[key] = sum(getattr(r.stats, key) for _, r in searches)
    stats["searches"] = len(searches)
    stats["to_calls"] = stats["stage1_ddp_calls"] + stats["stage2_admm_calls"]
    timings = {**planner.times, "lookahead": sum(r.stats.time_lookahead for _, r in searches),
               "search": sum(r.stats.time_total for _, r in searches), "total": time.perf_counter() - started}
    common["search_events"] = planner.events

    if not candidates:
        failed_task, failed_result = next(((t, r) for t, r in searches if not r.solutions), searches[-1])
        index = [t for t, _ in searches].index(failed_task)
        report = (f"subtask {index + 1} of the chain (objects {sorted(getattr(failed_task, 'objects', ()))}, goals "
                  f"{sorted(failed_task.goals)}) failed: {failed_result.explain()}")
        subtasks = [_subtask_entry(t, r, r.best) for t, r in searches]
        return _failed(common, metadata, status, report, subtasks, stats, timings, n_solutions)

    results = {id(t): r for t, r in searches}
    plans = []
    for subtasks, solutions, cost in candidates:
        segments, gripper = [], planner.query.config.gripper.open_width
        for k, solution in enumerate(solutions):
            for parent, node, edge in zip(solution.path[:-1], solution.path[1:], solution.payloads):
                segments.append(_action_segment(edge, parent.world[0], gripper, k, node.discrete_cost, planner))
                gripper = edge.segments[-1].segment.gripper_width
        search_cost = sum(s.search_cost - s.path[0].g for s in solutions)
        entries = [_subtask_entry(t, results.get(id(t)), s) for t, s in zip(subtasks, solutions)]
        report = (f"solved: {len(segments)} actions in {len(subtasks)} subtask(s), total cost {cost:.6g}"
                  f" ({'refined' if config.refine else 'stage 1 only'})")
        plans.append(Plan(segments=segments, metadata=metadata, timings=timings, status="solved", cost=cost,
                          search_cost=search_cost, subtasks=entries, stats=stats, report=report, **common))
    return plans if n_solutions > 1 else plans[0]


def _failed(common, metadata, status, report, subtasks, stats, timings, n_solutions):
    failed = Plan(segments=[], metadata=metadata, timings=timings, status=status, report=report, subtasks=subtasks,
                  stats=stats, **{"search_events": [], **common})
    return [failed] if n_solutions > 1 else failed
