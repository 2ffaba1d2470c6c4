"""The IIWA7 reach and limit problems against Crocoddyl FDDP and Pinocchio re-simulation (issue 3)."""

import numpy as np
import pytest
import torch

from sydebo.robot import load_robot
from sydebo.to import ADMMOptions, OCProblem, solve_admm, solve_ddp
from sydebo.to.experiments import REACH_GOAL, REACH_START, fig9_move_problem, rest_state

from .oracles import crocoddyl_fddp, crocoddyl_reach, pinocchio_rk4_rollout

pytest.importorskip("crocoddyl")
pytest.importorskip("pinocchio")

DT = torch.float64
N, STEP = 100, 0.01
START = REACH_START
GOALS = [REACH_GOAL, (-0.5, 0.1, 0.3, -1.6, -0.4, 0.5, -0.6), (0.3, 0.9, 0.2, -0.5, 0.2, 1.3, 0.8)]


def _state(q):
    return rest_state(q, DT)


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


@pytest.fixture(scope="module")
def reach(robot):
    """Three joint-space reaches from one start, solved as one batch."""
    problem = OCProblem(robot, _state(START), torch.stack([_state(g) for g in GOALS]), N, STEP)
    return problem, solve_ddp(problem)


def _weights(problem):
    return tuple(W[0].diagonal().numpy() for W in (problem.cost.Q, problem.cost.R, problem.cost.Qf))


def test_reach_cost_is_within_one_percent_of_crocoddyl_fddp(robot, reach):
    problem, result = reach
    assert result.status == ("converged",) * len(GOALS)
    for b in range(problem.B):
        shooting = crocoddyl_reach(robot.urdf_path, problem.x0[b].numpy(), problem.x_goal[b].numpy(), N, STEP, *_weights(problem))
        xs, us, _, solved = crocoddyl_fddp(shooting)
        assert solved
        J_crocoddyl = problem.cost_of(torch.tensor(xs)[None].expand(problem.B, -1, -1),
                                      torch.tensor(us)[None].expand(problem.B, -1, -1))[b].item()
        assert result.cost[b].item() <= 1.01 * J_crocoddyl
        # Same local optimum, not just a cost that happens to be low (Crocoddyl's RK4 objective also
        # integrates the running cost over the stages, so the two optima differ slightly).
        np.testing.assert_allclose(result.x[b, :, :7].numpy(), xs[:, :7], atol=1e-2)
        np.testing.assert_allclose(result.x[b, -1, :7].numpy(), xs[-1, :7], atol=1e-4)


def test_reach_resimulated_by_pinocchio_matches_x(robot, reach):
    problem, result = reach
    for b in range(problem.B):
        x_pin = pinocchio_rk4_rollout(robot.urdf_path, problem.x0[b].numpy(), result.u[b].numpy(), STEP)
        assert np.abs(x_pin - result.x[b].numpy()).max() <= 1e-6
    assert result.defect.max().item() <= 1e-9


def test_euler_reach_against_crocoddyl_euler(robot):
    problem = OCProblem(robot, _state(START), _state(GOALS[0]), N, STEP, integrator="euler")
    result = solve_ddp(problem)
    assert result.status == ("converged",)
    shooting = crocoddyl_reach(robot.urdf_path, problem.x0[0].numpy(), problem.x_goal[0].numpy(), N, STEP,
                               *_weights(problem), integrator="euler")
    xs, us, _, solved = crocoddyl_fddp(shooting)
    assert solved
    # Crocoddyl's Euler model is the same semi-implicit scheme, and its dt-scaled cost is exactly J.
    J_crocoddyl = problem.cost_of(torch.tensor(xs)[None], torch.tensor(us)[None]).item()
    assert result.cost.item() == pytest.approx(J_crocoddyl, rel=1e-4)
    np.testing.assert_allclose(result.x[0].numpy(), xs, atol=1e-4)


@pytest.fixture(scope="module")
def limited(robot):
    """The Fig. 9 Move segment: its unconstrained (stage-1) solution breaks the velocity and torque boxes."""
    problem = fig9_move_problem(robot, N, STEP)
    stage1 = solve_ddp(problem)
    # Tolerances tight enough for the torque residual (Nm, relative to sum_k |tau_k| ~ 5e3) to fall
    # three orders of magnitude, as Fig. 9 asks.
    options = ADMMOptions(max_iterations=600, eps_abs=1e-5, eps_rel=1e-5)
    return problem, stage1, solve_admm(problem, options=options, warm_start=stage1), options


def test_admm_with_active_limits(robot, limited):
    problem, stage1, result, options = limited
    limits = robot.planning_limits
    qd, tau = stage1.x[0, :, 7:], stage1.u[0]
    assert (qd.abs() > limits.qd_max).any() and (tau.abs() > limits.tau_max).any()  # the limits are active
    assert result.status == ("converged",)
    # The projected trajectory lies inside every box.
    assert (result.x_bar[0, :, :7].abs() <= limits.q_max).all()
    assert (result.x_bar[0, :, 7:].abs() <= limits.qd_max).all()
    assert (result.u_bar[0].abs() <= limits.tau_max).all()
    # The dynamics-consistent trajectory is within the stopping tolerance of it.
    for name, (a, b) in {"joint_position": (result.x[..., :7], result.x_bar[..., :7]),
                         "joint_velocity": (result.x[..., 7:], result.x_bar[..., 7:]),
                         "torque": (result.u, result.u_bar)}.items():
        residual = (a - b).norm(dim=-1).sum().item()
        scale = max(a.norm(dim=-1).sum().item(), b.norm(dim=-1).sum().item())
        assert residual <= options.eps_abs * a.shape[1] + options.eps_rel * scale, name
        torch.testing.assert_close(result.residuals[name][-1, 0].item(), residual, rtol=1e-6, atol=1e-12)
    # ... and is dynamics-consistent, by our defect and by an independent Pinocchio re-simulation.
    assert result.defect.item() <= 1e-6
    x_pin = pinocchio_rk4_rollout(robot.urdf_path, problem.x0[0].numpy(), result.u[0].numpy(), STEP)
    assert np.abs(x_pin - result.x[0].numpy()).max() <= 1e-6
    # Constraints cost something; the goal position is still reached (the braking torque limits
    # leave some terminal velocity, which the goal only weights softly).
    assert result.cost.item() > stage1.cost.item()
    assert (result.x[0, -1, :7] - problem.x_goal[0, :7]).abs().max().item() < 0.01


def test_fig9_move_normalised_residuals_fall_below_1e_3(limited):
    """Paper Fig. 9 (Move): normalised accumulated residual (`TOResult.normalized_residuals`) < 1e-3."""
    _, _, result, _ = limited
    normalised = result.normalized_residuals()
    active = [name for name, history in result.residuals.items() if history[0, 0] > 0]
    assert set(active) == {"joint_velocity", "torque"}
    for name in active:
        assert normalised[name][-1, 0].item() < 1e-3, name
        assert normalised[name][0, 0].item() == 1.0
