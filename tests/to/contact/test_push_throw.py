"""Push and throw modes: the box re-simulated by independent scipy integrations (friction sliding,
ballistic flight), limits at the release, friction-cone residuals, Fig. 9 (Push), and bad input."""

import numpy as np
import pytest
import scipy.integrate
import torch

from sydebo.to.contact import (TARGET_BEHIND_BOX, TARGET_OUT_OF_RANGE, diagnose, push_problem,
                            solve_contact, throw_problem)
from sydebo.kinematics import frame_pose
from sydebo.robot import load_robot
from sydebo.to import ADMMOptions, solve_ddp
from sydebo.robot import STANDARD_GRAVITY as GRAVITY
from sydebo.to.contact.models import SLIDING_SPEED
from sydebo.to.experiments import fig9_push_problem

DT = torch.float64
Q_PUSH = torch.tensor([0.0, 0.7, 0.0, -1.3, 0.0, -0.6, 0.0], dtype=DT)
Q_THROW = torch.tensor([0.0, -0.3, 0.0, -1.6, 0.0, 1.0, 0.0], dtype=DT)
BIN_HALF_WIDTH = 0.15  # the far bin's opening is about 0.3 m across (scene bins)


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


def _rest(q):
    return torch.cat((q, torch.zeros(7, dtype=DT)))


def _push(robot, N, dt, travel=0.15):
    pose = frame_pose(robot, Q_PUSH, "wsg_tcp")
    direction = pose[:2, 0] / pose[:2, 0].norm()
    box = pose[:2, 3] + 0.09 * direction
    return push_problem(robot, _rest(Q_PUSH), box, box + travel * direction, N, dt), box + travel * direction


def _resimulate_box(problem, result):
    """The box's planar motion under the optimised contact force (zero-order hold per interval) and the
    same smoothed Coulomb table friction, integrated by scipy's DOP853 (independent of the RK4 model)."""
    model = problem.model
    layout = problem.state_layout
    mass = model.params["mass"][0, 0].item()
    mu = model.params["table_friction"][0, 0].item()
    frame = model.contact_frame(model.params)[0, :, :2].numpy()  # rows n, t, z: force on the box = frame^T lambda
    x = result.x[0].numpy()
    lam = x[1:, layout["lambda"]]
    dt = problem.dt[0].item()
    state = np.concatenate([x[0, layout["box_position"]], x[0, layout["box_velocity"]]])
    for k in range(problem.N):
        push = frame.T @ lam[k]

        def rate(_, s):
            v = s[2:]
            friction = -mu * mass * GRAVITY * v / np.sqrt(v @ v + SLIDING_SPEED ** 2)
            return np.concatenate([v, (push + friction) / mass])

        state = scipy.integrate.solve_ivp(rate, (0, dt), state, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
    return state


def test_push_box_reaches_target_in_resimulation(robot):
    problem, target = _push(robot, 30, 0.02, travel=0.1)
    result = solve_ddp(problem)
    assert result.status == ("converged",)
    end = _resimulate_box(problem, result)
    assert np.linalg.norm(end[:2] - target.numpy()) <= 0.01
    # the gripper stays on the box's contact point (the box moves with the optimised gripper motion)
    x = result.x[0]
    tcp = frame_pose(robot, x[:, :7], "wsg_tcp")[:, :2, 3]
    contact = x[:, problem.layout_slice("x", "box_position")] + problem.model.params["contact_offset"]
    assert (tcp - contact).norm(dim=-1).max() <= 1e-3


def test_push_target_behind_box_gets_a_status(robot):
    problem, _ = _push(robot, 10, 0.1, travel=-0.1)
    assert diagnose(problem) == (TARGET_BEHIND_BOX,)
    result = solve_contact(problem)
    assert result.status == (TARGET_BEHIND_BOX,) and torch.isfinite(result.x).all()


def test_throw_target_out_of_range_gets_a_status(robot):
    problem = throw_problem(robot, _rest(Q_THROW).expand(2, 14), [[1.5, 0.0, 0.0], [9.0, 0.0, 0.0]], 10, 0.1)
    assert diagnose(problem) == (None, TARGET_OUT_OF_RANGE)


def test_throw_lands_in_bin_within_limits(robot):
    """ADMM throw swing: an independent ballistic flight (scipy, with a ground event) from the release
    state lands within the bin opening; the release respects the joint velocity and torque limits."""
    target = np.array([1.5, 0.0, 0.0])
    problem = throw_problem(robot, _rest(Q_THROW), target, 50, 0.02)
    stage1 = solve_ddp(problem)
    result = solve_contact(problem, options=ADMMOptions(max_iterations=60), warm_start=stage1)
    layout = problem.state_layout
    release = result.x[0, -1]
    p0, v0 = release[layout["object_position"]].numpy(), release[layout["object_linear_velocity"]].numpy()

    def flight(_, s):
        return np.concatenate([s[3:], [0.0, 0.0, -GRAVITY]])

    def at_target_height(_, s):
        return s[2] - target[2]
    at_target_height.terminal, at_target_height.direction = True, -1
    solution = scipy.integrate.solve_ivp(flight, (0, 5), np.concatenate([p0, v0]), events=at_target_height,
                                         rtol=1e-10, atol=1e-12)
    landing = solution.y_events[0][0][:3]
    assert np.abs(landing[:2] - target[:2]).max() <= BIN_HALF_WIDTH
    limits = robot.contact_limits
    tolerance = 1e-3
    assert (result.x[0, :, 7:14].abs() <= limits.qd_max * (1 + tolerance)).all()
    assert (result.u[0].abs() <= limits.tau_max * (1 + tolerance)).all()
    assert (stage1.x[0, :, 7:14].abs() > limits.qd_max).any()  # the limits were active


def _fig9_push(robot, N, dt, travel, iterations, defect):
    """Fig. 9 (Push): the normalised accumulated residual (docs/to.md: sum_k ||S x_k - xbar_k|| after
    iteration p over its value after iteration 1) of every active block below 1e-3, the dynamics gaps
    closed to ``defect``, the friction cone active, and the box re-simulated within 1 cm of its target."""
    problem = fig9_push_problem(robot, N, dt, travel)
    target = problem.x_goal[0, problem.layout_slice("x", "box_position")]
    stage1 = solve_ddp(problem)
    assert stage1.status == ("converged",)
    result = solve_contact(problem, options=ADMMOptions(max_iterations=iterations, eps_abs=1e-5, eps_rel=1e-5),
                           warm_start=stage1)
    normalised = result.normalized_residuals()
    active = [name for name, history in result.residuals.items() if history[0, 0] > 0]
    assert "friction" in active
    for name in active:
        assert normalised[name][-1, 0] < 1e-3, (name, normalised[name][-1, 0].item())
    assert result.defect[0] <= defect and torch.isfinite(result.cost).all()
    end = _resimulate_box(problem, result)
    assert np.linalg.norm(end[:2] - target.numpy()) <= 0.01


def test_fig9_push_residuals_small(robot):
    """The default suite's size: N = 30, dt = 0.02 s, a 10 cm stroke, 40 ADMM iterations (gaps 3e-5 then)."""
    _fig9_push(robot, 30, 0.02, 0.1, 40, defect=1e-4)


@pytest.mark.slow
def test_fig9_push_residuals(robot):
    """The paper's size: 100 knots (dt = 0.01 s), a 15 cm stroke, 600 ADMM iterations."""
    _fig9_push(robot, 100, 0.01, 0.15, 600, defect=1e-5)
