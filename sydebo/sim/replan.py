"""Re-planning part of a plan during its execution, from what the executor believes about the world.

The plan's actions stay (the symbolic plan); a range of them is planned again, geometrically and
dynamically: the geometric query (`sydebo.query`) from the robot's state at the hand-over and the world
as believed (boxes where they were seen, belt boxes moving with the belt velocity the executor
estimated), then stage 2 of the planner (`sydebo.planner.stage2.refine_path`: DDP-ADMM of every
segment, chained) warm-started from the current plan's solution of the same segment, resampled to the
new knots and so shifted in time (a segment the current plan lacks -- a new transit, a wait -- is
warm-started by stage 1's DDP), and the pieces joined into one trajectory segment per action
(`sydebo.planner.assembly`). A replanned range ends at the configuration the rest of the plan resumes
from when the query's own end reaches the same TCP pose (`Replanner.join`), so no jump is left at
the boundary. After a symbolic replan (`sydebo.sim.situation`) the actions themselves change
(`Replanner.resequence`).

The world and robot states the query needs before each action come from replaying the plan's actions
through the query once (`Replanner.before`): the same query, the same states as the planner's search.
"""

from __future__ import annotations

import dataclasses
import math
import time
from types import SimpleNamespace

import numpy as np
import torch

from ..planner import PlannerConfig, Telemetry, make_query, resolve_to_modes
from ..planner.assembly import action_segment
from ..planner.results import EdgeSolution, SegmentSolution
from ..planner.stage2 import Refinement, refine_path
from ..query import BoxPlacement, MotionRequest, RobotState, WorldState
from ..robot import RobotModel
from ..scenes import Scene
from ..to import OCProblem, solve_ddp
from ..trajectory import Segment
from .belief import Belief
from .errors import SimError


JOIN_POSITION = 2e-3  # m: a replanned range ends at the plan's configuration if its TCP pose is this close
JOIN_ANGLE = math.radians(2.0)  # rad: and turned this little


@dataclasses.dataclass(frozen=True)
class Replanned:
    """A replan's result: the new ``segments`` (one per action, in order) and the (world, robot) states
    the query reached before each action (``before``), or why there are none (``failure``), and the
    wall-clock ``latency`` (s) it took."""

    segments: tuple[Segment, ...]
    failure: str | None
    latency: float
    before: tuple[tuple[WorldState, RobotState], ...] = ()


class Replanner:
    """Plans ranges of ``plan``'s actions again (module docstring); ``scene``: the planner's scene."""

    def __init__(self, plan, scene: Scene, robot: RobotModel, config: PlannerConfig | None = None, seed: int = 0):
        self.actions = list(plan.actions)
        self.config = config if config is not None else PlannerConfig.from_dict(plan.config or {})
        self.query = make_query(scene, robot, self.config, seed)
        self.robot = robot
        self.stage1_modes = resolve_to_modes(robot, 1)
        self.stage2 = Refinement.for_query(self.query, self.config)
        self.telemetry = Telemetry()
        self.before = self._replay()

    def _replay(self) -> list[tuple[WorldState, RobotState]]:
        """(world, robot) before each action, by the query from the scene's start."""
        world, robot = self.query.initial_state()
        states = []
        for action in self.actions:
            states.append((world, robot))
            (request,) = self.query.evaluate([(world, robot, action)])
            if not request.feasible:
                raise SimError(f"the plan does not replay in its scene: {request.failure} (a plan of another scene?)")
            world, robot = request.world, request.robot
        return states

    # -- the world as believed ------------------------------------------------------------------
    def believed_world(self, index: int, belief: Belief, t: float) -> WorldState:
        """The world before action ``index`` with every box not in the gripper where ``belief`` puts it
        at its last observation (belt boxes moving with the estimated belt velocity)."""
        world = self.before[index][0]
        velocity = belief.belt_velocity()
        boxes = {}
        for name, placement in world.boxes.items():
            if placement.where == "gripper" or not belief.seen(name):
                boxes[name] = placement
                continue
            seen, _ = belief.last(name)
            moving = velocity if belief.rides(name) else np.zeros(3)
            boxes[name] = BoxPlacement(belief.pose_matrix(name, seen), placement.where, seen, moving, placement.slot)
        return dataclasses.replace(world, boxes=boxes)

    def robot_state(self, index: int, q: np.ndarray, qd: np.ndarray, t: float, at_action_start: bool) -> RobotState:
        """The robot at (``q``, ``qd``: a rest point, within ADMM's tolerance of rest) at time ``t`` within
        (or at the start of) action ``index``."""
        planned = self.before[index][1]
        at_contact = planned.at_contact if at_action_start else False
        return RobotState(torch.as_tensor(q, dtype=planned.q.dtype), torch.as_tensor(qd, dtype=planned.q.dtype), t,
                          planned.gripper_width, at_contact)

    # -- planning ------------------------------------------------------------------------------
    def replan(self, first: int, last: int, world: WorldState, robot: RobotState,
               current: dict[int, Segment], end_q=None) -> Replanned:
        """Actions ``first`` .. ``last`` from (``world``, ``robot``): their new segments, warm-started from
        ``current`` (action index -> its segment in the plan being executed), ending at ``end_q`` where
        they can (`plan_actions`)."""
        return self.plan_actions(self.actions[first: last + 1], world, robot,
                                 [current.get(index) for index in range(first, last + 1)], end_q)

    def plan_actions(self, actions, world: WorldState, robot: RobotState, warm, end_q=None) -> Replanned:
        """``actions`` (PDDL action names, in order) from (``world``, ``robot``): their segments, each
        warm-started from ``warm``'s segment at the same place (None: stage 1's DDP), ending at ``end_q``
        (where the plan resumes after them) when the query's own end lies within the join tolerance of it
        (`join`)."""
        started = time.perf_counter()
        chain = self.query_chain(actions, world, robot)
        if isinstance(chain, str):
            return Replanned((), chain, time.perf_counter() - started)
        if end_q is not None:
            chain = self.join(chain, end_q) or chain
        return self.refine(chain, world, robot, warm, started)

    def query_chain(self, actions, world: WorldState, robot: RobotState) -> list[MotionRequest] | str:
        """The query's motion request for each of ``actions`` in turn from (``world``, ``robot``), or why
        one is infeasible."""
        requests = []
        for action in actions:
            (request,) = self.query.evaluate([(world, robot, action)])
            if not request.feasible:
                return f"{request.failure}"
            requests.append(request)
            world, robot = request.world, request.robot
        return requests

    def join(self, requests: list[MotionRequest], end_q) -> list[MotionRequest] | None:
        """``requests`` made to end at configuration ``end_q`` (at rest: where the plan resumes): the goal
        of their last motion moved there, and the stationary pieces after it, when its TCP pose lies
        within `JOIN_POSITION` and `JOIN_ANGLE` of the one the query's IK reached (another solution of
        the same pose: a redundant arm's IK, started elsewhere, lands elsewhere); None when it does not."""
        places = [(i, j) for i, request in enumerate(requests) for j in range(len(request.segments))]
        motions = [(i, j) for i, j in places if not requests[i].segments[j].stationary]
        if not motions:
            return None
        i, j = motions[-1]
        reached = requests[i].segments[j].goal_q
        end = torch.as_tensor(np.asarray(end_q), dtype=reached.dtype)
        a, b = self.query.tcp_pose(reached), self.query.tcp_pose(end)
        cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
        if np.linalg.norm(a[:3, 3] - b[:3, 3]) > JOIN_POSITION or math.acos(min(1.0, max(-1.0, cos))) > JOIN_ANGLE:
            return None
        joined = [list(request.segments) for request in requests]
        joined[i][j] = dataclasses.replace(joined[i][j], goal_q=end)
        for k, m in places[places.index((i, j)) + 1:]:
            joined[k][m] = dataclasses.replace(joined[k][m], start_q=end, goal_q=end)
        last = requests[-1]
        return [*(dataclasses.replace(r, segments=tuple(s)) for r, s in zip(requests[:-1], joined[:-1])),
                dataclasses.replace(last, segments=tuple(joined[-1]), robot=dataclasses.replace(last.robot, q=end))]

    def refine(self, requests: list[MotionRequest], world: WorldState, robot: RobotState, warm,
               started: float | None = None) -> Replanned:
        """Stage 2 of the chained ``requests`` (from (``world``, ``robot``)), warm-started from ``warm``
        (`plan_actions`); the latency counts from ``started`` (default: now)."""
        started = time.perf_counter() if started is None else started
        path = [SimpleNamespace(world=(world, robot), action=None, payload=None)]
        for request, old in zip(requests, warm):
            pieces = self._warm_pieces(request, old)
            path.append(SimpleNamespace(world=(request.world, request.robot), action=request.action,
                                        payload=EdgeSolution(request, pieces, stage=1)))
        result = refine_path(path, self.stage2, self.telemetry)
        if not result.feasible:
            return Replanned((), result.reason, time.perf_counter() - started)
        segments, gripper = [], float(path[0].world[1].gripper_width)
        for parent, edge, old in zip(path[:-1], result.payloads, warm):
            info = old.info if old is not None else {}
            segments.append(action_segment(edge, parent.world[0], gripper, info.get("subtask", 0),
                                           info.get("discrete_cost", 0.0), self.query))
            gripper = edge.segments[-1].segment.gripper_width
        return Replanned(tuple(segments), None, time.perf_counter() - started,
                         tuple(parent.world for parent in path[:-1]))

    def resequence(self, first: int, last: int, actions, before) -> None:
        """Make ``actions`` (with their ``before`` states) the plan's actions in place of ``first`` ..
        ``last``, the actions after moving up (a symbolic replan: `sydebo.sim.situation`)."""
        self.actions[first: last + 1] = list(actions)
        self.before[first: last + 1] = list(before)

    def _warm_pieces(self, request: MotionRequest, old: Segment | None) -> tuple[SegmentSolution, ...]:
        """A warm start per segment of ``request``: the old action segment's piece of the same name,
        resampled to the new knots, else stage 1's batched DDP."""
        old_pieces = _pieces(old) if old is not None else {}
        warm: list[SegmentSolution | None] = []
        missing = []
        for i, segment in enumerate(request.segments):
            mode = self.stage1_modes[segment.interaction]
            if segment.name in old_pieces:
                x, u = _resampled(*old_pieces[segment.name], segment.N)
                x[0, :] = segment.x0.numpy()
                dtype = segment.start_q.dtype
                warm.append(SegmentSolution(segment, mode, torch.as_tensor(x, dtype=dtype),
                                            torch.as_tensor(u, dtype=dtype), float("nan"), "warm", 0.0))
            else:
                warm.append(None)
                missing.append(i)
        for i in missing:  # few (new waits, transits): one DDP each
            segment = request.segments[i]
            mode = self.stage1_modes[segment.interaction]
            problem = OCProblem(self.robot, segment.x0, segment.x_goal, segment.N, segment.dt, mode=mode)
            result = solve_ddp(problem, self.config.ddp)
            warm[i] = SegmentSolution(segment, mode, result.x[0], result.u[0], float(result.cost[0]), result.status[0],
                                      float(result.defect[0]))
        return tuple(warm)


def _pieces(segment: Segment) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each piece of a joined action segment as (x [N+1, 14], u [N, 7]), by name."""
    out, knot = {}, 0
    x = np.concatenate([segment.q, segment.qd], 1)
    for piece in segment.info.get("pieces", []):
        N = piece["N"]
        out[piece["name"]] = (x[knot: knot + N + 1], segment.tau[knot: knot + N])
        knot += N
    return out


def _resampled(x: np.ndarray, u: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, u) of a piece on ``N`` uniform intervals over the same normalised time."""
    if x.shape[0] == N + 1:
        return x.copy(), u.copy()
    old = np.linspace(0.0, 1.0, x.shape[0])
    knots = np.linspace(0.0, 1.0, N + 1)
    x_new = np.stack([np.interp(knots, old, x[:, j]) for j in range(x.shape[1])], 1)
    mids_old = (old[:-1] + old[1:]) / 2
    mids = (knots[:-1] + knots[1:]) / 2
    u_new = np.stack([np.interp(mids, mids_old, u[:, j]) for j in range(u.shape[1])], 1)
    return x_new, u_new
