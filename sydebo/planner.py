"""The bilevel planner (paper §III, Algorithm 1): symbolic search whose edges are costed by trajectory
optimisation, subtask by subtask.

    scene -> PDDL task (sydebo.symbolic) -> causal-graph subtasks, solved in order (sydebo.search)
      expand a node:  geometric query of all children (sydebo.query: waypoints, batched IK)
                      stage 1: ONE batched DDP solve per (mode, N) group of all children's segments
                      g = parent.g + J_path + J_discrete
      at a goal:      stage 2: DDP-ADMM (joint, velocity and torque boxes; for a push stroke its contact
                      mode's limits and friction cone) of every segment of the path, chained (each segment
                      starts at the refined end of the previous one), warm-started from stage 1; a rejected
                      path sends the search on to the next-best goal
    -> Plan (a sydebo.trajectory.RunData): one Segment per action, costs, subtasks, statistics, timings

Contact modes: the query labels segments free / hold / push / throw. Stage 1 (the paper's plain DDP edge
costs) optimises every one as arm-only motion (``STAND_IN_MODES``). Stage 2 optimises a push stroke in the
"push" contact mode of ``sydebo.to`` (``STAGE2_CONTACT_MODES``: arm, sliding box and contact force in the
state, friction-cone block; `_Planner._refine_push`), and carrying pieces (hold, throw) as arm-only motion
with the held box merged into the last link (`sydebo.robot.with_payload`), so in both τ carries the box.
Every segment records λ, the gripper's wrench on the box it holds or pushes (`_wrenches`).
`resolve_to_modes(robot, stage)` gives the mapping (``Plan.metadata["to_modes"]``, per stage).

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
from sydebo.query import INTERACTIONS, MotionSegment
from sydebo.dynamics import forward_dynamics, rnea
from sydebo.kinematics import frame_jacobian, frame_pose, inverse_kinematics
from sydebo.ballistics import flight_position
from sydebo.config import load, setting, to_mapping, validate
from sydebo.robot import STANDARD_GRAVITY, PlanningLimits, RobotModel, load_robot, with_payload
from sydebo.scenes import Scene, box_body, scene_to_dict
from sydebo.search import EdgeCost, RefineResult, Root, SearchConfig, SearchResult, Solution, search_chain, search_subtask
from sydebo.symbolic import problem_from_scene
from sydebo.symbolic.errors import SymbolicError
from sydebo.to import MODES as TO_MODES
from sydebo.spatial import matrix_to_quaternion
from sydebo.to.contact import ContactConfig, FrictionConeBlock, contact_blocks, gripper_point, push_problem, solve_contact
from sydebo.to.problem import PAPER_Q, PAPER_QF
from sydebo.to import ADMMOptions, DDPOptions, OCProblem, cubic_warm_start, default_blocks, solve_admm, solve_ddp
from sydebo.trajectory import RunData, Segment

# The TO mode each query mode is optimised as where its own mode is not built: stage 1 batches arm-only
# DDP (the paper's plain DDP edge costs), so there every query mode is free arm motion.
STAND_IN_MODES = {"free": "free", "hold": "free", "push": "free", "throw": "free"}
# Query modes that stage 2 optimises in their own contact mode of `sydebo.to` (built by `sydebo.to.contact`).
# Hold and throw stay arm-only there, with the held box merged into the arm (`_Planner._carrying`).
STAGE2_CONTACT_MODES = ("push",)
# Query modes in which the action's box moves with the gripper.
_CARRYING_MODES = {"hold", "throw"}
# Running weight (N^-2) on the contact force of a push stroke in stage 2 (`_Planner._refine_push`).
PUSH_FORCE_WEIGHT = 1.0
# How far (m) a refined piece may come below its allowed clearance (`_Planner._clearance`): the arm drifts up
# to 2.9 mm while the fingers open on a placed box (measured on the clutter plan's releases).
CLEARANCE_TOLERANCE = 0.005

ProgressFn = Callable[[str, dict], None]


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner settings (YAML: ``PlannerConfig.from_dict(yaml.safe_load(text))`` or ``load(path)``).

    ``search``: the multi-stage search (budgets, look-ahead, α, action preferences; `SearchConfig`).
    ``ddp``: stage 1's batched DDP (`DDPOptions`). ``admm``: stage 2's DDP-ADMM (`ADMMOptions`; its
    ``ddp``/``stage1`` entries are nested mappings). ``refine``: run stage 2 (off: plans keep stage-1
    trajectories, whose segments start at the query's nominal states, so they are not continuous to
    1e-9). ``query``: a query config name or path (None: the scene scenario's built-in one).
    ``dt`` / ``knots_per_segment``: override the query's discretisation (quick runs: dt 0.05).
    ``push_admm_iterations``: stage 2's ADMM iteration cap for push strokes (the rest of ``admm``
    applies): the contact force converges more slowly than free motion (docs/planner.md).
    """

    search: SearchConfig = SearchConfig()
    ddp: DDPOptions = DDPOptions()
    admm: ADMMOptions = ADMMOptions()
    push_admm_iterations: int = setting("at_least_one", default=1000)
    refine: bool = True
    query: str | None = None
    dt: float | None = setting("positive", default=None)
    knots_per_segment: int | None = setting("at_least_one", default=None)

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str | None = None) -> "PlannerConfig":
        return load(cls, data, source)

    @classmethod
    def load(cls, path: str | Path) -> "PlannerConfig":
        return load(cls, Path(path))

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)


def resolve_to_modes(robot: RobotModel, stage: int = 1) -> dict[str, str]:
    """Query mode -> the TO mode it is optimised as in ``stage`` (1: edge costs, 2: refinement): itself
    when registered with the arm-only state (q, qd), or in stage 2 when it is one of
    ``STAGE2_CONTACT_MODES`` and registered; else its stand-in (``STAND_IN_MODES``; module docstring)."""
    if stage not in (1, 2):
        raise ValueError(f"stage must be 1 or 2, got {stage!r}")
    modes = {}
    for mode in INTERACTIONS:
        spec = TO_MODES.get(mode)
        arm_only = spec is not None and set(spec.state_layout(robot)) == {"q", "qd"}
        contact = stage == 2 and spec is not None and mode in STAGE2_CONTACT_MODES
        modes[mode] = mode if arm_only or contact else STAND_IN_MODES[mode]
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
    warm_start: str | None = None  # stage 2: "stage1" or "cubic" (`_Planner._refine_segment`)
    payload: "Payload | None" = None  # stage 2 of a carrying piece: the arm with the held box merged in
    contact: PushContact | None = None  # stage 2 of a push stroke: the push mode's box and contact force
    clearance: Mapping[str, Any] | None = None  # stage 2: the knots' least clearance (`_Planner._clearance`)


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
        self.modes, self.refine_modes = resolve_to_modes(robot, 1), resolve_to_modes(robot, 2)
        self.blocks = default_blocks(robot)
        # Pieces in contact (carrying, with the box merged into the arm; the push stroke): the contact
        # modes' blocks, within both the planning limits and the contact limits (notes §9: tighter
        # torques; the contact q box is the URDF's, wider than the planning one).
        self.contact_limits = _intersection(robot.planning_limits, robot.contact_limits or robot.planning_limits)
        in_contact = dataclasses.replace(robot, contact_limits=self.contact_limits)
        self.carrying_blocks = contact_blocks(in_contact, "hold")
        self.push_blocks = contact_blocks(in_contact, "push", mu=ContactConfig().gripper_friction)  # push_problem's config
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
            to_mode = self.modes[batch.interaction]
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
                    carrying = carried is not None and piece.segment.interaction in _CARRYING_MODES
                    if self.refine_modes[piece.segment.interaction] == "push" and piece.segment.box is not None:
                        refined = self._refine_push(piece, x, parent.world[0], stage1.request)
                    else:
                        refined = self._refine_segment(piece, x, self._carrying(carried) if carrying else None)
                    if refined.status != "converged":
                        return self._reject(path, f"{stage1.request.action.name}, segment '{piece.segment.name}': "
                                                  f"DDP-ADMM ended {refined.status}")
                    refined = dataclasses.replace(refined, clearance=self._clearance(refined, parent.world[0]))
                    too_close = _too_close(refined)
                    if too_close:
                        return self._reject(path, f"{stage1.request.action.name}, segment '{piece.segment.name}': "
                                                  f"{too_close}")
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
        ``payload``: the arm with the held box merged into its last link (`_carrying`), for carrying pieces,
        which are solved within the contact limits (``carrying_blocks``)."""
        segment = piece.segment
        robot = payload.model if payload is not None else self.robot
        blocks, limits = (self.carrying_blocks, self.contact_limits) if payload is not None else (self.blocks, None)
        problem = OCProblem(robot, x0, segment.x_goal, segment.N, segment.dt, mode=piece.to_mode)
        x_init = piece.x.clone()
        x_init[0] = x0  # the stage-1 solution started at the query's nominal state
        result = self._admm(problem, x_init, piece.u, blocks)
        warm_start = "stage1"
        if result.status[0] != "converged" and set(problem.state_layout) == {"q", "qd"}:
            self.counts["stage2_cubic_restarts"] += 1
            x_cubic, u_cubic = cubic_warm_start(problem)
            result, warm_start = self._admm(problem, x_cubic[0], u_cubic[0], blocks), "cubic"
        residuals = {name: history[:, 0].detach().cpu().numpy() for name, history in result.residuals.items()}
        return SegmentSolution(segment, piece.to_mode, result.x[0], result.u[0], float(result.cost[0]), result.status[0],
                               float(result.defect[0]), int(result.admm_iterations[0]), residuals,
                               self._limit_excess(result.x[0], result.u[0], limits), warm_start, payload)

    def _refine_push(self, piece: SegmentSolution, x0: torch.Tensor, world, request: MotionRequest) -> SegmentSolution:
        """DDP-ADMM of a push stroke in the "push" contact mode (`sydebo.to.contact.push_problem`, solved by
        `solve_contact` with the contact mode's blocks, within the planning and contact limits, and the friction
        cone), from the refined arm state
        ``x0``; ``world``: the world before the action, ``request``: the push's query answer.

        Robot base frame throughout (the model's kinematics are the base's): the box centre where it is
        when the stroke starts (``world.box_pose``), its target where the query's stroke end puts it (the
        centre of the box's pose in ``request.world``, over the bin), the push direction the query's (the
        stroke target's approach axis on the table, exact, where the IK solution's axis is only within the
        IK's rotation tolerance), the support's velocity the box's (a belt box slides on the moving belt).
        The contact is rigid from the stroke's start at the TCP's offset from the box then: the query
        starts the stroke ``push.standoff`` behind the box's face, a gap the model does not close, so the
        arm ends that much short of the segment's IK goal (`_push_end_q`). The box starts at rest (a belt
        box moves 0.033 m/s along the belt: the contact stops it). x0's λ is 0: the gripper does not
        touch the box before the stroke (the force holding a belt box still, the belt's drag alone, lies
        outside the friction cone; only intervals' forces are recorded).

        Weights (`push_stroke_weights`): the push mode's box terms, and on the arm the free mode's paper
        weights on q̇ (running 100, terminal 1e3) and on the terminal q (1e6, toward `_push_end_q`), so
        the arm ends at rest in the pose the next segment (the lift) expects, not wherever the torque
        weights leave its redundancy (the box fixes 3 of its 7 freedoms). No running q term: pulling
        toward the end pose in joint space swerved the box 4.5 cm sideways and back on the conveyor
        stroke. A running weight ``PUSH_FORCE_WEIGHT`` on λ: the model lets the arm lean on the box for
        free (the table's load is not modelled; stage 1 in the push mode leaned 40 N), and without it
        the cone was active at every knot and ADMM needed twice the iterations (docs/planner.md).

        Warm start: the stage-1 arm solution (free motion) lifted to the push state (`_lift_to_push`);
        if that does not converge, the cubic joint-space interpolation to the end pose, lifted the same
        way. ADMM runs up to ``PlannerConfig.push_admm_iterations`` iterations."""
        segment, robot = piece.segment, self.robot
        nq = robot.nq
        base_inverse = self.query.base_inverse
        rotation = base_inverse[:3, :3]
        start = base_inverse @ world.box_pose(segment.box, segment.t_start)
        target = base_inverse @ request.world.boxes[segment.box].pose
        direction = rotation @ segment.target[:3, 0]
        support = rotation @ np.asarray(world.boxes[segment.box].velocity, dtype=float)
        box = box_body(self.query.scene.box(segment.box).size)
        Q, Qf = push_stroke_weights(robot)
        args = (robot, x0, start[:2, 3], target[:2, 3], segment.N, segment.dt)
        options = dict(box=box, direction=direction[:2], support_velocity=support[:2], start_force=np.zeros(3))
        problem = push_problem(*args, arm_q_goal=self._push_end_q(push_problem(*args, **options), segment.goal_q),
                               Q=Q, Qf=Qf, **options)
        x_stage1 = piece.x.clone()
        x_stage1[0] = x0  # the stage-1 solution started at the query's nominal state
        result = self._admm_push(problem, *_lift_to_push(problem, x_stage1, piece.u))
        warm_start = "stage1"
        if result.status[0] != "converged":
            self.counts["stage2_cubic_restarts"] += 1
            arm = OCProblem(robot, x0, problem.x_goal[0, :2 * nq], segment.N, segment.dt)
            x_cubic, u_cubic = cubic_warm_start(arm)
            result, warm_start = self._admm_push(problem, *_lift_to_push(problem, x_cubic[0], u_cubic[0])), "cubic"
        layout, x = problem.model.layout(), result.x[0]
        cone = FrictionConeBlock(name="friction", variable="x", component="lambda", rho=0.0,
                                 mu=problem.model.config.gripper_friction)
        lam = x[:, layout["lambda"]]
        params = problem.model.params
        contact = PushContact(
            box_position=x[:, layout["box_position"]], box_height=float(start[2, 3]), lam=lam,
            frame=problem.model.contact_frame(params)[0],
            friction_violation=float(cone.violation(lam[None, 1:])[0].max()),
            spec={"box": segment.box, "frame": "base", "target": target[:2, 3].tolist(),
                  "end_q": problem.x_goal[0, :nq].tolist(), **{name: value[0].tolist() for name, value in params.items()}})
        residuals = {name: history[:, 0].detach().cpu().numpy() for name, history in result.residuals.items()}
        arm_x = x[:, :2 * nq]
        return SegmentSolution(segment, "push", arm_x, result.u[0], float(result.cost[0]), result.status[0],
                               float(result.defect[0]), int(result.admm_iterations[0]), residuals,
                               self._limit_excess(arm_x, result.u[0], self.contact_limits),
                               warm_start, None, contact)

    def _clearance(self, refined: SegmentSolution, world) -> dict[str, Any] | None:
        """How close a refined piece's knots come to the scene (`GeometricQuery.clearance`: the gripper's hull
        and, in hold/throw pieces, the held box, over tables, the belt, bin rims and other boxes' tops;
        ``world``: the world before the action): the least clearance (m) with its obstacle, part, world
        point and time, and the least it may be (``allowed``, `_too_close`). None without a clearance
        config or when no knot is over an obstacle.

        Allowed: the query's margin on the moves whose straight joint paths it checks (``MotionSegment.checked``:
        transfer moves, transits, the throw's pieces), 0 on the others (they leave or reach a contact: a
        lift, a descent to a grasp or placement, a gripper action), and never more than the piece's own
        first or last knot has (a lift starts with the box on the table, a placement ends 5 mm above it),
        less ``CLEARANCE_TOLERANCE``. The query checks straight joint paths between waypoints; the refined
        trajectory is not straight (velocity boxes, warm starts), and a waypoint pair on two IK branches
        gives a path the query never sees: the clutter plan's box_4 lift turned the wrist 2.6 rad and swept
        the box 18 cm below the tables' top."""
        if self.query.config.clearance is None:
            return None
        s = refined.segment
        held = world.held if s.interaction in _CARRYING_MODES else None
        poses = self.query.tcp_pose(refined.x[:, :self.robot.nq])
        t0, t1 = s.t_start, s.t_start + s.duration

        def lowest(subset):
            return self.query.clearance(subset, world, t0, t1, held, exclude={s.box})

        gap, obstacle, point, part, knot = lowest(poses)
        if obstacle is None:
            return None
        required = self.query.config.clearance.margin if s.checked else 0.0
        allowed = min(required, lowest(poses[:1])[0], lowest(poses[-1:])[0]) - CLEARANCE_TOLERANCE
        return {"clearance": gap, "allowed": allowed, "obstacle": obstacle, "part": part,
                "point": [float(v) for v in point], "t": t0 + knot * s.dt}

    def _push_end_q(self, problem: OCProblem, goal_q: torch.Tensor) -> torch.Tensor:
        """The arm pose that ends a push stroke with the box on its target: the TCP where the rigid contact
        puts it (the box target plus the start's contact offset, at the contact height), oriented as at
        the segment's IK goal ``goal_q``; IK seeded there (a 6 cm move back on the conveyor stroke). IK's
        best q is used even if it misses the tight tolerance: it is a cost reference, not a constraint."""
        params = problem.model.params
        pose = frame_pose(self.robot, goal_q, self.robot.tcp_frame)
        desired = pose.clone()
        box_target = problem.x_goal[0, problem.layout_slice("x", "box_position")]
        desired[:2, 3] = box_target + params["contact_offset"][0]
        desired[2, 3] = params["contact_height"][0, 0]
        return inverse_kinematics(self.robot, desired, self.robot.tcp_frame, q_seed=goal_q, n_seeds=1, position_tolerance=1e-6,
                                  rotation_tolerance=1e-6).q

    def _admm_push(self, problem: OCProblem, x_init: torch.Tensor, u_init: torch.Tensor):
        options = dataclasses.replace(self.config.admm, max_iterations=self.config.push_admm_iterations)
        result = solve_contact(problem, self.push_blocks, options=options, x_init=x_init[None], u_init=u_init[None])
        self.counts["stage2_admm_calls"] += 1
        self.counts["stage2_admm_iterations"] += int(result.admm_iterations[0])
        return result

    def _carrying(self, held) -> "Payload":
        """The arm with ``held`` (a `HeldBox`) merged into the link carrying the TCP (`with_payload`): the
        rigid grasp as a composite body. Box mass and inertia: the notes' box models, matched by size
        (`sydebo.scenes.box_body`; other sizes: a uniform box)."""
        key = (held.name, held.grasp.tobytes())
        if key not in self._payloads:
            box = box_body(self.query.scene.box(held.name).size)
            frame = self.query.config.ik.frame
            model = with_payload(self.robot, frame, np.array(held.grasp), box.mass, box.inertia)
            spec = {"box": held.name, "frame": frame, "mass": box.mass, "inertia": list(box.inertia),
                    "pose": np.asarray(held.grasp).tolist()}
            self._payloads[key] = Payload(model, spec)
        return self._payloads[key]

    def _admm(self, problem: OCProblem, x_init: torch.Tensor, u_init: torch.Tensor, blocks):
        result = solve_admm(problem, blocks, self.config.admm, x_init=x_init[None], u_init=u_init[None])
        self.counts["stage2_admm_calls"] += 1
        self.counts["stage2_admm_iterations"] += int(result.admm_iterations[0])
        return result

    def _limit_excess(self, x: torch.Tensor, u: torch.Tensor, limits=None) -> dict[str, float]:
        """How far the dynamics-consistent (x, u) leaves each box, relative to its bound (0: inside;
        ``limits``: the boxes it was solved with, default the planning limits). ADMM keeps x̄, ū inside and
        x within its primal tolerance of them, so x may leave by that much."""
        limits, nq = limits or self.robot.planning_limits, self.robot.nq
        pairs = {"q": (x[:, :nq], limits.q_max), "qd": (x[:, nq:], limits.qd_max), "tau": (u, limits.tau_max)}
        return {name: float(((value.abs() - bound) / bound).clamp_min(0).max()) for name, (value, bound) in pairs.items()}

    def _reject(self, path, reason: str) -> RefineResult:
        self.counts["stage2_rejections"] += 1
        self._emit("refine", actions=len(path) - 1, accepted=False, reason=reason)
        return RefineResult(False, reason=reason)


def _too_close(piece: SegmentSolution) -> str | None:
    """Why a refined piece passes too close to the scene (`_Planner._clearance`), or None."""
    c = piece.clearance
    if c is None or c["clearance"] >= c["allowed"]:
        return None
    where = ", ".join(f"{v:.3f}" for v in c["point"])
    return (f"{c['part']} comes within {c['clearance']:.3f} m of {c['obstacle']} at t = {c['t']:.2f} s (world {where}; "
            f"allowed {c['allowed']:.3f} m, refined trajectory)")


def _intersection(a: PlanningLimits, b: PlanningLimits) -> PlanningLimits:
    return PlanningLimits(*(torch.minimum(x, y) for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b))))


def push_stroke_weights(robot: RobotModel) -> tuple[torch.Tensor, torch.Tensor]:
    """(Q, Qf) diagonals of a stage-2 push stroke (`_Planner._refine_push`): the push mode's
    (`sydebo.to.contact.modes.push_weights`: terminal box position 1e6, box velocity 1e3) with the free
    mode's paper weights on q̇ (running and terminal) and on the terminal q, and ``PUSH_FORCE_WEIGHT`` on
    λ (running)."""
    spec = TO_MODES["push"]
    layout = spec.state_layout(robot)
    Q, _, Qf = (w.clone() for w in spec.default_weights(robot))
    Q[layout["qd"]], Q[layout["lambda"]] = PAPER_Q[1], PUSH_FORCE_WEIGHT
    Qf[layout["q"]], Qf[layout["qd"]] = PAPER_QF
    return Q, Qf


def _lift_to_push(problem: OCProblem, x_arm: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """An arm trajectory (x ``[N+1, 14]``, u ``[N, 7]``) as a warm start of a one-problem push batch: the
    box at the TCP's start offset, moving with it, λ of knot k+1 the model's interval force from knot k
    (knot 0: the problem's x0)."""
    model, robot = problem.model, problem.robot
    layout, params, n = model.layout(), model.params, robot.nq
    q, qd = x_arm[:, :n], x_arm[:, n:]
    point, _, jacobian, _, _, _ = gripper_point(robot, q, qd, params["pusher_offset"].expand(q.shape[0], 3))
    x = x_arm.new_zeros(x_arm.shape[0], model.nx)
    x[:, :2 * n] = x_arm
    x[:, layout["box_position"]] = point[:, :2] - params["contact_offset"]
    x[:, layout["box_velocity"]] = (jacobian @ qd[..., None])[:, :2, 0]
    x[0] = problem.x0[0]
    x[1:, layout["lambda"]] = model.step(x[None, :-1], u[None], problem.dt[:, None])[0, :, layout["lambda"]]
    return x, u


def _action_segment(edge: EdgeSolution, parent_world, gripper_start: float, subtask: int, discrete_cost: float,
                    planner: "_Planner") -> Segment:
    """The optimised pieces of one action joined into one `Segment` (shared boundary knots once), with the
    boxes it moves (``object_poses``) and the contact wrench per interval (``lam``, `_wrenches`).

    The box in the gripper during the action (held after it, or before it for a release) is recorded at
    every knot: its pose = TCP(q_k) ∘ grasp, the query's grasp transform, so a placed box is recorded where
    the refined trajectory left it, not at the query's nominal slot. During a grasp it stands at its pose
    when the fingers have closed, during a release at its pose when they open (the arm is not exactly
    still in those stationary segments: ~1 mm); a thrown box flies ballistically after the release; a
    pushed box is the push mode's box state (stage 2; in a stage-1 plan it keeps its pose relative to the
    TCP from the stroke's start). ``parent_world``: the world before the action."""
    t, x, u, gripper, residuals, pieces, wrenches = [], [], [], [], {}, [], []
    width = gripper_start
    for i, piece in enumerate(edge.segments):
        s = piece.segment
        first = 0 if i == 0 else 1
        t.append(s.t_start + np.arange(s.N + 1)[first:] * s.dt)
        x.append(piece.x.detach().cpu().numpy()[first:])
        u.append(piece.u.detach().cpu().numpy())
        wrenches.append(_wrenches(piece, planner))
        # the finger command moves linearly from the previous opening to this piece's over the piece
        gripper.append(np.linspace(width, s.gripper_width, s.N + 1)[first:])
        width = s.gripper_width
        residuals.update({f"{s.name}/{block}": history for block, history in piece.residuals.items()})
        pieces.append({"name": s.name, "mode": s.interaction, "to_mode": piece.to_mode, "N": s.N, "dt": s.dt, "checked": s.checked,
                       "status": piece.status, "cost": piece.cost, "defect": piece.defect,
                       "admm_iterations": piece.admm_iterations, "warm_start": piece.warm_start,
                       "payload": None if piece.payload is None else dict(piece.payload.spec),
                       "limit_excess": dict(piece.limit_excess),
                       "clearance": None if piece.clearance is None else dict(piece.clearance)})
        if piece.contact is not None:
            friction = piece.residuals.get("friction")
            pieces[-1].update(contact=dict(piece.contact.spec), friction_violation=piece.contact.friction_violation,
                              friction_residual=None if friction is None or not len(friction) else float(friction[-1]))
    x = np.concatenate(x)
    statuses = {p["status"] for p in pieces}
    request = edge.request
    carrying = any(p.segment.interaction in _CARRYING_MODES for p in edge.segments)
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
        boxes[name] = tcp @ (np.linalg.inv(tcp[0]) @ start)  # stage 1: the box keeps its pose to the TCP
        pushed = [i for i, p in enumerate(edge.segments) if p.contact is not None]
        if pushed:  # stage 2: the push mode's box state, at rest before and after the stroke
            box = np.broadcast_to(start, boxes[name].shape).copy()
            knot = sum(p.segment.N for p in edge.segments[:pushed[0]])
            for i in pushed:
                contact, N = edge.segments[i].contact, edge.segments[i].segment.N
                box[knot:knot + N + 1] = _pushed_box_poses(contact, start, planner.query)
                box[knot + N + 1:] = box[knot + N]
                knot += N
            boxes[name] = box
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


def _pushed_box_poses(contact: PushContact, start: np.ndarray, query: GeometricQuery) -> np.ndarray:
    """World poses ``[N+1, 4, 4]`` of a pushed box from the push mode's box state (base-frame centre xy at
    the stroke's box height; the yaw stays as at ``start``, its world pose when the stroke begins)."""
    position = contact.box_position.detach().cpu().numpy()
    local = np.broadcast_to(query.base_inverse @ start, (position.shape[0], 4, 4)).copy()
    local[:, :2, 3] = position
    local[:, 2, 3] = contact.box_height
    return query.base @ local


def _wrenches(piece: SegmentSolution, planner: "_Planner") -> np.ndarray:
    """λ of a piece, ``[N, 6]`` per interval: the wrench (force N; torque N m, about the TCP, world axes)
    the gripper applies to the box it holds or pushes; zeros where the optimiser had no contact (free
    pieces, and every stage-1 piece: stage 1 is arm-only).

    Carrying (the piece optimised with the box merged into the arm, `_Planner._carrying`): the torques
    beyond the bare arm's inverse dynamics at the same motion, Δτ = τ − RNEA_arm(q, q̇, q̈) with q̈ the
    loaded arm's forward dynamics, are Jᵀ λ for the TCP Jacobian J (6 × 7, full rank away from
    singularities): λ = (Jᵀ)⁺ Δτ, exactly the box's m (a − g) and its torque. Pushing (stage 2 in the
    push mode, `_Planner._refine_push`): the model's contact force of each interval (x_{k+1}'s λ, in the
    contact frame n, t, z) in world axes, with its torque about the TCP from the contact point's offset
    (zero: `push_problem` pushes at the TCP)."""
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
    elif piece.contact is not None:
        contact = piece.contact
        force = (contact.lam[1:, None, :] @ contact.frame)[:, 0].detach().cpu().numpy() @ rotation.T
        offset = np.asarray(contact.spec["pusher_offset"])
        lever = planner.query.tcp_pose(x[:-1, :nq])[:, :3, :3] @ offset  # contact point - TCP, world
        lam = np.concatenate((force, np.cross(lever, force)), 1)
    return lam


def _thrown(box: np.ndarray, x: np.ndarray, t: list, edge: EdgeSolution, held, rest_z: float,
            tcp_pose: Callable[[torch.Tensor], np.ndarray]) -> np.ndarray:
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
    position = flight_position(box[release, :3, 3], velocity, flight, STANDARD_GRAVITY)
    falling = (velocity[2] - STANDARD_GRAVITY * flight) < 0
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
    to_modes = {f"stage{k}": resolve_to_modes(robot, k) for k in ((1, 2) if config.refine else (1,))}
    metadata = {"to_modes": to_modes, "decompose": decompose, "n_solutions": n_solutions,
                "stand_in_modes": {stage: sorted(m for m, t in modes.items() if m != t) for stage, modes in to_modes.items()}}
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
