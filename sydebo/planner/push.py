"""Stage 2, a push stroke: DDP-ADMM in the "push" contact mode (`sydebo.to.contact`: the arm, the box
sliding on its support and the contact force in the state, the friction-cone block), within the
planning and the contact limits.

Robot base frame throughout (the model's kinematics are the base's): the box starts where it is when
the stroke begins and at rest (a belt box moving with the belt is stopped by the contact), its target
is where the query's stroke end puts it (over the bin), the push direction is the query's stroke axis
and the support's velocity the box's (a belt box slides on the moving belt). The contact is rigid from
the stroke's start at the TCP's offset from the box then; the query starts the stroke ``push.standoff``
behind the box's face, a gap the model does not close, so the arm's end reference is moved back by
that much (`push_end_q`). docs/planner.md gives the choice of weights and the measurements.
"""

from __future__ import annotations

import numpy as np
import torch

from ..kinematics import frame_pose, inverse_kinematics
from ..query import GeometricQuery, MotionRequest
from ..robot import RobotModel
from ..scenes import box_body
from ..to import MODES as TO_MODES
from ..to import ADMMOptions, OCProblem, cubic_warm_start
from ..to.collision_block import CollisionConstraint
from ..to.contact import FrictionConeBlock, gripper_point, push_problem, solve_contact
from ..to.problem import PAPER_Q, PAPER_QF
from .pieces import Stage2Blocks, admm, limit_excess, residual_histories
from .results import PushContact, SegmentSolution, Telemetry

# Running weight (N^-2) on the contact force: the model lets the arm lean on the box for free (the
# table's load is not modelled), and without it the cone is active at every knot (docs/planner.md).
PUSH_FORCE_WEIGHT = 1.0


def push_stroke_weights(robot: RobotModel) -> tuple[torch.Tensor, torch.Tensor]:
    """(Q, Qf) diagonals of a stage-2 push stroke: the push mode's (`sydebo.to.contact.modes.push_weights`:
    terminal box position 1e6, box velocity 1e3) with the free mode's paper weights on q̇ (running and
    terminal) and on the terminal q (so the arm ends at rest in the pose the next segment expects), and
    ``PUSH_FORCE_WEIGHT`` on λ (running). No running q term: pulling toward the end pose in joint space
    swerves the box sideways (docs/planner.md)."""
    spec = TO_MODES["push"]
    layout = spec.state_layout(robot)
    Q, _, Qf = (w.clone() for w in spec.default_weights(robot))
    Q[layout["qd"]], Q[layout["lambda"]] = PAPER_Q[1], PUSH_FORCE_WEIGHT
    Qf[layout["q"]], Qf[layout["qd"]] = PAPER_QF
    return Q, Qf


def lift_to_push(problem: OCProblem, x_arm: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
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


def push_end_q(robot: RobotModel, problem: OCProblem, goal_q: torch.Tensor) -> torch.Tensor:
    """The arm pose that ends a push stroke with the box on its target: the TCP where the rigid contact
    puts it (the box target plus the start's contact offset, at the contact height), oriented as at the
    segment's IK goal ``goal_q``; IK seeded there. IK's best q is used even if it misses the tight
    tolerance: it is a cost reference, not a constraint."""
    params = problem.model.params
    pose = frame_pose(robot, goal_q, robot.tcp_frame)
    desired = pose.clone()
    box_target = problem.x_goal[0, problem.layout_slice("x", "box_position")]
    desired[:2, 3] = box_target + params["contact_offset"][0]
    desired[2, 3] = params["contact_height"][0, 0]
    return inverse_kinematics(robot, desired, robot.tcp_frame, q_seed=goal_q, n_seeds=1, position_tolerance=1e-6,
                              rotation_tolerance=1e-6).q


def _stroke_problem(piece: SegmentSolution, x0: torch.Tensor, query: GeometricQuery, world,
                    request: MotionRequest) -> tuple[OCProblem, np.ndarray, np.ndarray]:
    """The stroke's push problem, with the box's start pose and target in the base frame."""
    segment, robot = piece.segment, query.robot
    base_inverse = query.base_inverse
    rotation = base_inverse[:3, :3]
    start = base_inverse @ world.box_pose(segment.box, segment.t_start)
    target = base_inverse @ request.world.boxes[segment.box].pose
    direction = rotation @ segment.target[:3, 0]  # the stroke target's approach axis (exact, unlike IK's)
    support = rotation @ np.asarray(world.boxes[segment.box].velocity, dtype=float)
    box = box_body(query.scene.box(segment.box).size)
    Q, Qf = push_stroke_weights(robot)
    args = (robot, x0, start[:2, 3], target[:2, 3], segment.N, segment.dt)
    options = dict(box=box, direction=direction[:2], support_velocity=support[:2], start_force=np.zeros(3))
    problem = push_problem(*args, arm_q_goal=push_end_q(robot, push_problem(*args, **options), segment.goal_q),
                           Q=Q, Qf=Qf, **options)
    return problem, start, target


def refine_push(piece: SegmentSolution, x0: torch.Tensor, query: GeometricQuery, world, request: MotionRequest,
                options: ADMMOptions, blocks: Stage2Blocks, telemetry: Telemetry,
                constraint: CollisionConstraint | None = None) -> SegmentSolution:
    """DDP-ADMM of a push stroke from the refined arm state ``x0`` (module docstring); ``world``: the world
    before the action, ``request``: the push's query answer, ``constraint``: the stroke's collision
    constraint. Warm start: the stage-1 arm solution (free motion) lifted to the push state
    (`lift_to_push`); if that does not converge, the cubic joint-space interpolation to the end pose,
    lifted the same way. x0's λ is 0: the gripper does not touch the box before the stroke (only
    intervals' forces are recorded)."""
    robot = query.robot
    problem, start, target = _stroke_problem(piece, x0, query, world, request)
    x_stage1 = piece.x.clone()
    x_stage1[0] = x0  # the stage-1 solution started at the query's nominal state
    result = admm(problem, *lift_to_push(problem, x_stage1, piece.u), blocks.push, options, telemetry, solve_contact,
                  constraint)
    warm_start = "stage1"
    if result.status[0] != "converged":
        telemetry.counts["stage2_cubic_restarts"] += 1
        arm = OCProblem(robot, x0, problem.x_goal[0, :2 * robot.nq], piece.segment.N, piece.segment.dt)
        x_cubic, u_cubic = cubic_warm_start(arm)
        result = admm(problem, *lift_to_push(problem, x_cubic[0], u_cubic[0]), blocks.push, options, telemetry,
                      solve_contact, constraint)
        warm_start = "cubic"
    contact = _push_contact(problem, result.x[0], piece.segment.box, start, target)
    arm_x = result.x[0][:, :2 * robot.nq]
    return SegmentSolution(piece.segment, "push", arm_x, result.u[0], float(result.cost[0]), result.status[0],
                           float(result.defect[0]), int(result.admm_iterations[0]), residual_histories(result),
                           limit_excess(robot, arm_x, result.u[0], blocks.contact_limits), warm_start, None, contact)


def _push_contact(problem: OCProblem, x: torch.Tensor, box: str, start: np.ndarray, target: np.ndarray) -> PushContact:
    """The push mode's box positions and contact force of a solved stroke, and its record."""
    layout, params, n = problem.model.layout(), problem.model.params, problem.robot.nq
    cone = FrictionConeBlock(name="friction", variable="x", component="lambda", rho=0.0,
                             mu=problem.model.config.gripper_friction)
    lam = x[:, layout["lambda"]]
    return PushContact(
        box_position=x[:, layout["box_position"]], box_height=float(start[2, 3]), lam=lam,
        frame=problem.model.contact_frame(params)[0],
        friction_violation=float(cone.violation(lam[None, 1:])[0].max()),
        spec={"box": box, "frame": "base", "target": target[:2, 3].tolist(),
              "end_q": problem.x_goal[0, :n].tolist(), **{name: value[0].tolist() for name, value in params.items()}})
