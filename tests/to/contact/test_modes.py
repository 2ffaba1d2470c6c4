"""Every contact mode batched (two different problems), with warm starts and lambda per knot: the batch
solves each problem as it would be solved alone, a warm start from the solution stops at once, and
the lambda stored per knot is the contact force of the dynamics over that interval."""

import pytest
import torch

from sydebo.scenes import BLACK_BOX, RED_BLOCK
from sydebo.to.contact import (TARGET_OUT_OF_RANGE, hold_problem, push_problem, solve_contact,
                            subproblem, throw_problem)
from sydebo.kinematics import frame_pose
from sydebo.robot import load_robot
from sydebo.to import ADMMOptions, DDPOptions, solve_ddp

DT = torch.float64
OFFSET = torch.tensor([[0.0] * 7, [0.05, -0.05, 0.05, 0.05, 0.0, 0.05, 0.0]], dtype=DT)
Q_HOLD = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], dtype=DT)
Q_PUSH = torch.tensor([0.0, 0.7, 0.0, -1.3, 0.0, -0.6, 0.0], dtype=DT)
Q_THROW = torch.tensor([0.0, -0.3, 0.0, -1.6, 0.0, 1.0, 0.0], dtype=DT)


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


def _rest(q):
    return torch.cat((q, torch.zeros_like(q)), -1)


def _batch(robot, mode):
    if mode == "hold":
        return hold_problem(robot, _rest(Q_HOLD + OFFSET), _rest(Q_HOLD + OFFSET + 0.2), 15, 0.02,
                            box=[RED_BLOCK, BLACK_BOX], grasp_position=[0.0, 0.0, 0.02])
    if mode == "push":
        pose = frame_pose(robot, Q_PUSH + OFFSET, "wsg_tcp")
        direction = pose[:, :2, 0] / pose[:, :2, 0].norm(dim=-1, keepdim=True)
        box = pose[:, :2, 3] + 0.09 * direction
        return push_problem(robot, _rest(Q_PUSH + OFFSET), box, box + 0.05 * direction, 15, 0.02)
    # (throw DDP is the least robust: at N = 15, dt = 0.02 the first of these stops at max_iterations)
    return throw_problem(robot, _rest(Q_THROW + OFFSET), [[1.5, 0.0, 0.0], [1.4, 0.1, 0.0]], 10, 0.04)


@pytest.mark.parametrize("mode", ["hold", "push", "throw"])
def test_mode_batched_warm_started_with_lambda_per_knot(robot, mode):
    problem = _batch(robot, mode)
    result = solve_ddp(problem)
    assert result.status == ("converged", "converged")
    alone = solve_ddp(subproblem(problem, torch.tensor([1])))
    assert (alone.x[0] - result.x[1]).abs().max() <= 1e-5 * result.x[1].abs().max()
    warm = solve_ddp(problem, warm_start=result)
    assert warm.status == ("converged", "converged") and (warm.iterations <= 1).all()
    assert (warm.x - result.x).abs().max() <= 1e-6 * result.x.abs().max()
    # lambda per knot [B, N + 1, r]: knot k+1 holds the force over interval k of the step from knot k
    lam = problem.layout_slice("x", "lambda")
    assert result.x[..., lam].shape == (2, problem.N + 1, problem.model.constraint_rows)
    stepped = problem.model.step(result.x[:, :-1], result.u, problem.dt[:, None])
    assert (stepped[..., lam] - result.x[:, 1:, lam]).abs().max() <= 1e-6 * result.x[..., lam].abs().max()


def test_throw_target_out_of_range_status_from_the_solver(robot):
    """The unreachable target gets the status, the reachable one in the same batch is solved."""
    problem = throw_problem(robot, _rest(Q_THROW).expand(2, 14), [[1.5, 0.0, 0.0], [9.0, 0.0, 0.0]], 10, 0.05)
    result = solve_contact(problem, options=ADMMOptions(max_iterations=2, stage1=DDPOptions(max_iterations=3)))
    assert result.status[1] == TARGET_OUT_OF_RANGE and result.status[0] != TARGET_OUT_OF_RANGE
    assert torch.isfinite(result.x).all() and torch.isfinite(result.u).all() and result.cost[1] == float("inf")
