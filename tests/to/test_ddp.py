"""DDP against closed-form and independent references on small systems (no robot needed)."""

import numpy as np
import pytest
import torch

from sydebo.to import DDPOptions, LinearModel, OCProblem, solve_ddp

from .systems import Pendulum, lqr_reference

DT = torch.float64


def _random_lq(B=3, n=4, m=2, N=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    A = torch.eye(n, dtype=DT) + 0.2 * torch.randn(n, n, generator=g, dtype=DT)
    Bm = torch.randn(n, m, generator=g, dtype=DT)
    M = torch.randn(n, n, generator=g, dtype=DT)
    Q = M @ M.T / n + 0.1 * torch.eye(n, dtype=DT)  # full, non-diagonal weights
    R = torch.diag(torch.rand(m, generator=g, dtype=DT) + 0.1)
    Qf = 20 * torch.eye(n, dtype=DT)
    x0 = torch.randn(B, n, generator=g, dtype=DT)
    goal = torch.randn(B, n, generator=g, dtype=DT)
    u_ref = torch.randn(B, N, m, generator=g, dtype=DT)
    problem = OCProblem(None, x0, goal, N, 0.05, Q=Q, R=R, Qf=Qf, u_ref=u_ref, model=LinearModel(A, Bm))
    return problem, (A, Bm, Q, R, Qf, x0, goal, u_ref)


def _references(data):
    A, Bm, Q, R, Qf, x0, goal, u_ref = (t.numpy() for t in data)
    return [lqr_reference(A, Bm, Q, R, Qf, x0[b], goal[b], u_ref[b]) for b in range(x0.shape[0])]


def test_lq_one_iteration_is_the_riccati_solution():
    problem, data = _random_lq()
    # One iteration, unregularised: the Levenberg-Marquardt term is all that separates DDP from Newton.
    result = solve_ddp(problem, DDPOptions(max_iterations=1, reg_init=0.0))
    for b, (x_ref, u_ref, J_ref) in enumerate(_references(data)):
        np.testing.assert_allclose(result.u[b].numpy(), u_ref, rtol=0, atol=1e-8)
        np.testing.assert_allclose(result.x[b].numpy(), x_ref, rtol=0, atol=1e-8)
        assert result.cost[b].item() == pytest.approx(J_ref, rel=1e-10)
    assert result.iterations.tolist() == [1, 1, 1]


def test_lq_from_an_infeasible_guess_closes_the_gaps_in_one_step():
    problem, data = _random_lq(seed=1)
    x_init = torch.randn(problem.B, problem.N + 1, problem.nx, generator=torch.Generator().manual_seed(5), dtype=DT)
    result = solve_ddp(problem, DDPOptions(max_iterations=1, reg_init=0.0), x_init=x_init)
    assert result.defect.max().item() < 1e-10
    for b, (x_ref, u_ref, _) in enumerate(_references(data)):
        np.testing.assert_allclose(result.u[b].numpy(), u_ref, rtol=0, atol=1e-8)


def test_lq_default_options_converge_to_the_riccati_solution():
    problem, data = _random_lq(seed=2)
    # Regularised steps (reg0 = 1e-6, then 0) on an exact model: the defaults stop on the cost
    # decrease or the normalised gradient (1e-5), the tight solve only when both are ~0.
    loose = solve_ddp(problem)
    tight = solve_ddp(problem, DDPOptions(tol_fun=1e-12, tol_grad=1e-12))
    assert loose.status == tight.status == ("converged",) * problem.B
    for b, (x_ref, u_ref, J_ref) in enumerate(_references(data)):
        # tol_fun bounds the expected cost decrease left, i.e. the distance to the optimal cost.
        assert 0 <= loose.cost[b].item() - J_ref <= 1e-4
        np.testing.assert_allclose(tight.u[b].numpy(), u_ref, rtol=0, atol=1e-6)
    # Once the first step has closed the (linear) gaps of the x0-everywhere guess, the merit is the
    # cost, and it never increases.
    assert tight.defect.max().item() < 1e-12
    history = tight.cost_history[1:]
    assert (history.diff(dim=0) <= 1e-9 * history[:-1].abs()).all()


def _pendulum_problem(B=4, N=60):
    goals = torch.stack([torch.tensor([np.pi * (0.3 + 0.2 * b), 0.0], dtype=DT) for b in range(B)])
    return OCProblem(None, torch.zeros(2, dtype=DT), goals, N, 0.02, Q=torch.tensor([10.0, 1.0], dtype=DT),
                     R=torch.tensor([0.05], dtype=DT), Qf=torch.tensor([1000.0, 100.0], dtype=DT), model=Pendulum())


def _single_shooting_gradient(problem, u):
    """dJ/du of J(rollout(u), u) by autograd through an independent sequential rollout."""
    u = u.clone().requires_grad_(True)
    x = [problem.x0]
    for k in range(problem.N):
        x.append(problem.model.step(x[-1], u[:, k], problem.dt))
    J = problem.cost_of(torch.stack(x, 1), u).sum()
    (grad,) = torch.autograd.grad(J, u)
    return grad


def test_pendulum_solution_is_stationary_and_dynamics_consistent():
    problem = _pendulum_problem()
    result = solve_ddp(problem, DDPOptions(tol_fun=1e-10))
    assert result.status == ("converged",) * problem.B
    assert result.defect.max().item() < 1e-9
    grad = _single_shooting_gradient(problem, result.u)
    # Stationarity relative to the gradient at the warm start (several orders of magnitude down).
    grad0 = _single_shooting_gradient(problem, problem.model.quasi_static_control(problem.x0)[:, None].expand(-1, problem.N, -1))
    assert (grad.norm(dim=(1, 2)) / grad0.norm(dim=(1, 2))).max().item() < 1e-5


def test_batch_members_are_solved_independently():
    problem = _pendulum_problem(B=4)
    batch = solve_ddp(problem)
    for b in range(problem.B):
        single = OCProblem(None, problem.x0[b], problem.x_goal[b], problem.N, 0.02, Q=problem.cost.Q[b],
                           R=problem.cost.R[b], Qf=problem.cost.Qf[b], model=problem.model)
        alone = solve_ddp(single)
        assert alone.iterations.item() == batch.iterations[b].item()
        torch.testing.assert_close(alone.u[0], batch.u[b], rtol=0, atol=1e-10)
    # Problems converge after different numbers of iterations; the finished ones stop changing.
    assert len(set(batch.iterations.tolist())) > 1
    for b in range(problem.B):
        tail = batch.cost_history[batch.iterations[b]:, b]
        assert (tail == tail[0]).all()


def test_warm_start_from_a_solution_converges_at_once():
    problem = _pendulum_problem(B=2)
    first = solve_ddp(problem)
    again = solve_ddp(problem, warm_start=first, reg_init=first.reg)
    assert again.status == ("converged",) * 2
    assert again.iterations.max().item() <= 2
    torch.testing.assert_close(again.u, first.u, rtol=0, atol=1e-6)


def test_final_rollout_gives_an_exactly_consistent_trajectory():
    problem = _pendulum_problem(B=2)
    result = solve_ddp(problem, DDPOptions(max_iterations=3, final_rollout=True))
    assert result.defect.max().item() == 0.0


class _NaNModel(Pendulum):
    def step(self, x, u, dt):
        return torch.full_like(x, float("nan"))


def test_numerical_failure_is_a_status_not_a_nan():
    problem = OCProblem(None, torch.zeros(2, dtype=DT), torch.ones(2, dtype=DT), 10, 0.02, Q=torch.ones(2, dtype=DT),
                        R=torch.ones(1, dtype=DT), Qf=torch.ones(2, dtype=DT), model=_NaNModel())
    result = solve_ddp(problem)
    assert result.status == ("diverged",)
