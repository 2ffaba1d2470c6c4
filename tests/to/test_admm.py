"""DDP-ADMM on small systems: against an independent QP solution, stage-1 equivalence, warm starts."""

import numpy as np
import pytest
import scipy.optimize
import torch

from sydebo.to import ADMMOptions, BoxBlock, DDPOptions, LinearModel, OCProblem, solve_admm, solve_ddp

from .systems import Pendulum

DT = torch.float64
N = 25


def _double_integrator():
    """Position/velocity of a unit mass, pushed from rest at 0 to rest at 1 in N steps; |v| <= 0.08, |u| <= 0.6."""
    h = 0.1
    A = torch.tensor([[1.0, h], [0.0, 1.0]], dtype=DT)
    Bm = torch.tensor([[0.5 * h * h], [h]], dtype=DT)
    problem = OCProblem(None, torch.zeros(2, dtype=DT), torch.tensor([1.0, 0.0], dtype=DT), N, h,
                        Q=torch.tensor([1.0, 0.1], dtype=DT), R=torch.tensor([0.01], dtype=DT),
                        Qf=torch.tensor([100.0, 10.0], dtype=DT), model=LinearModel(A, Bm),
                        state_layout={"p": slice(0, 1), "v": slice(1, 2)})
    blocks = [BoxBlock("velocity", "x", "v", rho=10.0, lower=-0.08, upper=0.08),
              BoxBlock("force", "u", "u", rho=1.0, lower=-0.6, upper=0.6)]
    return problem, blocks, A.numpy(), Bm.numpy()


def _qp_reference(problem, A, Bm):
    """The constrained LQ as a condensed QP in u, solved by scipy's trust-constr (independent of sydebo)."""
    n, m = Bm.shape
    Phi = [np.eye(n)]
    for _ in range(N):
        Phi.append(A @ Phi[-1])
    Gamma = np.zeros((N + 1, n, N * m))
    for k in range(1, N + 1):
        for j in range(k):
            Gamma[k, :, j * m:(j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ Bm
    x0, goal = problem.x0[0].numpy(), problem.x_goal[0].numpy()
    Q, R, Qf = (W[0].numpy() for W in (problem.cost.Q, problem.cost.R, problem.cost.Qf))
    free = np.array([Phi[k] @ x0 for k in range(N + 1)])

    def cost(u):
        x = free + Gamma @ u
        e = x - goal
        return 0.5 * np.einsum("ki,ij,kj->", e[:-1], Q, e[:-1]) + 0.5 * e[-1] @ Qf @ e[-1] + 0.5 * R[0, 0] * u @ u

    def grad(u):
        e = free + Gamma @ u - goal
        g = np.einsum("kij,kj->i", Gamma[:-1].transpose(0, 2, 1), e[:-1] @ Q.T) + Gamma[-1].T @ (Qf @ e[-1])
        return g + R[0, 0] * u

    velocity_rows = Gamma[:, 1, :]
    constraints = [scipy.optimize.LinearConstraint(velocity_rows, -0.08 - free[:, 1], 0.08 - free[:, 1])]
    solution = scipy.optimize.minimize(cost, np.zeros(N * m), jac=grad, method="trust-constr", constraints=constraints,
                                       bounds=scipy.optimize.Bounds(-0.6, 0.6),
                                       options={"gtol": 1e-12, "xtol": 1e-14, "maxiter": 5000})
    return solution.x.reshape(N, m), solution.fun


def test_admm_matches_the_constrained_qp_optimum():
    problem, blocks, A, Bm = _double_integrator()
    u_ref, J_ref = _qp_reference(problem, A, Bm)
    unconstrained = solve_ddp(problem)
    assert unconstrained.x[0, :, 1].abs().max().item() > 0.1  # the velocity box is active
    result = solve_admm(problem, blocks, ADMMOptions(eps_abs=1e-7, eps_rel=1e-7, max_iterations=2000, adapt_rho=True))
    assert result.status == ("converged",)
    assert result.cost.item() == pytest.approx(J_ref, rel=1e-4)
    np.testing.assert_allclose(result.u[0].numpy(), u_ref, atol=2e-3)
    # Projected trajectory inside the boxes; the dynamics-consistent one within the tolerance of them.
    assert result.x_bar[0, :, 1].abs().max().item() <= 0.08
    assert result.u_bar.abs().max().item() <= 0.6
    assert (result.x[0, :, 1].abs() - 0.08).max().item() < 1e-5
    assert result.defect.item() < 1e-9


def test_rho_zero_is_plain_ddp():
    problem = OCProblem(None, torch.zeros(2, dtype=DT), torch.tensor([[2.0, 0.0], [2.5, 0.0]], dtype=DT), 40, 0.02,
                        Q=torch.tensor([10.0, 1.0], dtype=DT), R=torch.tensor([0.05], dtype=DT),
                        Qf=torch.tensor([1000.0, 100.0], dtype=DT), model=Pendulum())
    blocks = [BoxBlock("omega", "x", "x", rho=0.0, lower=torch.tensor([-10.0, -1.0]), upper=torch.tensor([10.0, 1.0])),
              BoxBlock("torque", "u", "u", rho=0.0, lower=-1.0, upper=1.0)]
    ddp = solve_ddp(problem)
    admm = solve_admm(problem, blocks)
    assert admm.status == ddp.status
    assert torch.equal(admm.x, ddp.x) and torch.equal(admm.u, ddp.u)
    assert torch.equal(admm.iterations, ddp.iterations)
    # One iteration of Algorithm 2: the projections and residuals are still reported.
    assert admm.admm_iterations.tolist() == [1, 1]
    assert admm.x_bar[:, :, 1].abs().max().item() <= 1.0
    violation = (admm.x[:, :, 1] - admm.x_bar[:, :, 1]).abs().sum(-1)  # sum over knots of the per-knot norm
    torch.testing.assert_close(admm.residuals["omega"][0], violation)
    assert (admm.residuals["omega"][0] > 0).all()  # the unconstrained swing violates the box


def test_warm_start_from_an_admm_result_stops_at_once():
    problem, blocks, _, _ = _double_integrator()
    options = ADMMOptions(max_iterations=1000)
    first = solve_admm(problem, blocks, options)
    assert first.status == ("converged",)
    again = solve_admm(problem, blocks, options, warm_start=first)
    assert again.status == ("converged",)
    assert again.admm_iterations.item() <= 2
    torch.testing.assert_close(again.x_bar, first.x_bar, rtol=0, atol=1e-4)


def test_start_or_goal_outside_an_active_block_is_a_clear_error():
    problem, blocks, _, _ = _double_integrator()
    fast_start = OCProblem(None, torch.tensor([0.0, 0.5], dtype=DT), problem.x_goal[0], N, 0.1, Q=problem.cost.Q[0],
                           R=problem.cost.R[0], Qf=problem.cost.Qf[0], model=problem.model, state_layout=problem.state_layout)
    with pytest.raises(ValueError, match=r"x0 .*problem 0.*'velocity'.*v\[0\]"):
        solve_admm(fast_start, blocks)
    moving_goal = OCProblem(None, problem.x0[0], torch.tensor([1.0, 0.2], dtype=DT), N, 0.1, Q=problem.cost.Q[0],
                            R=problem.cost.R[0], Qf=problem.cost.Qf[0], model=problem.model,
                            state_layout=problem.state_layout)
    with pytest.raises(ValueError, match="unreachable goal"):
        solve_admm(moving_goal, blocks)
    with pytest.raises(ValueError, match="no x component 'qd'"):
        solve_admm(problem, [BoxBlock("v", "x", "qd", rho=1.0, lower=-1.0, upper=1.0)])
    with pytest.raises(ValueError, match="unique"):
        solve_admm(problem, [blocks[0], blocks[0]])


def test_admm_inner_ddp_options_are_respected():
    problem, blocks, _, _ = _double_integrator()
    result = solve_admm(problem, blocks, ADMMOptions(max_iterations=3, ddp=DDPOptions(max_iterations=1)))
    assert result.status == ("max_iterations",)
    assert result.admm_iterations.item() == 3
    assert all(h.shape == (3, 1) for h in result.residuals.values())


def test_residual_balancing_adapts_rho_and_reaches_the_same_optimum():
    problem, blocks, A, Bm = _double_integrator()
    _, J_ref = _qp_reference(problem, A, Bm)
    options = dict(eps_abs=1e-5, eps_rel=1e-5, max_iterations=3000)
    fixed = solve_admm(problem, blocks, ADMMOptions(**options))
    balanced = solve_admm(problem, blocks, ADMMOptions(adapt_rho=True, **options))
    assert fixed.status == balanced.status == ("converged",)
    assert balanced.rho["velocity"].item() != 1.0
    assert balanced.admm_iterations.item() < fixed.admm_iterations.item()
    assert fixed.cost.item() == pytest.approx(J_ref, rel=1e-4)
    assert balanced.cost.item() == pytest.approx(J_ref, rel=1e-4)


def test_admm_does_not_diverge_from_a_stage1_warm_start_far_outside_the_boxes(robot):
    """The clutter plan's box_3 pre-place (IK start and goal, N 50 at dt 0.05): stage 1 leaves qd up to
    7x and tau 4x the limits, and joint 1 needs 2.94 s for its 2.94 rad in 2.5 s, so ADMM cannot meet the
    velocity box. Without the multiplier floor on the inner merit its one-step DDP blocks opened the gaps
    to 7e8 within 12 iterations and then ended "diverged"; with it the gaps stay small and it runs to its cap."""
    torch.set_num_threads(1)
    q0 = torch.tensor([0.408, 0.694, 2.11, 1.215, -2.56, 1.531, -0.528], dtype=torch.float64)
    qg = torch.tensor([-2.534, 1.384, -1.202, 1.783, -1.299, -1.883, -2.244], dtype=torch.float64)
    problem = OCProblem(robot, torch.cat((q0, torch.zeros(7, dtype=torch.float64))),
                        torch.cat((qg, torch.zeros(7, dtype=torch.float64))), 50, 0.05)
    stage1 = solve_ddp(problem, DDPOptions(max_iterations=30, reg_init=1.0))  # the paper code's schedule, as that plan
    assert (stage1.x[0, :, 7:].abs().amax(0) / torch.as_tensor(robot.planning_limits.qd_max)).max() > 3
    inner = DDPOptions(max_iterations=1, reg_init=1e-6, tol_fun=1e-12, tol_grad=1e-12, multiplier_merit=True)
    result = solve_admm(problem, options=ADMMOptions(max_iterations=30, ddp=inner), warm_start=stage1)
    assert result.status == ("max_iterations",)
    assert torch.isfinite(result.x).all() and float(result.defect[0]) < 1.0
    assert float(result.reg[0]) < 1.0
