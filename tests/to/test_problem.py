"""OCProblem: defaults, broadcasting and clear errors for bad input."""

import pytest
import torch

from sydebo.robot import load_robot
from sydebo.to import ADMMOptions, DDPOptions, LinearModel, OCProblem, solve_admm, solve_ddp
from sydebo.to.blocks import default_blocks

DT = torch.float64


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


def _rest(q):
    return torch.cat([torch.as_tensor(q, dtype=DT), torch.zeros(7, dtype=DT)])


def test_paper_defaults_and_broadcasting(robot):
    goals = torch.stack([_rest([0.1 * b] * 7) for b in range(3)])
    problem = OCProblem(robot, _rest([0.0] * 7), goals, 50, 0.01)
    assert (problem.B, problem.N, problem.nx, problem.nu) == (3, 50, 14, 7)
    assert problem.cost.Q[2].diagonal().tolist() == [1000.0] * 7 + [100.0] * 7
    assert problem.cost.Qf[0].diagonal().tolist() == [1e6] * 7 + [1e3] * 7
    assert problem.cost.R[1].diagonal().tolist() == [0.005, 0.005, 0.007, 0.007, 0.02, 0.02, 0.05]
    assert problem.cost.u_ref.abs().max().item() == 0.0
    assert problem.x0.shape == (3, 14) and problem.dt.shape == (3,)
    assert problem.state_layout == {"q": slice(0, 7), "qd": slice(7, 14)}
    # The cost of the docstring: no dt factor, terminal weight on x_N.
    x = problem.x0[:, None].expand(3, 51, 14)
    u = torch.zeros(3, 50, 7, dtype=DT)
    e = problem.x0 - problem.x_goal
    expected = 0.5 * 50 * (e[:, :7].square().sum(-1) * 1000 + e[:, 7:].square().sum(-1) * 100) \
        + 0.5 * (e[:, :7].square().sum(-1) * 1e6 + e[:, 7:].square().sum(-1) * 1e3)
    torch.testing.assert_close(problem.cost_of(x, u), expected)


def test_dtype_comes_from_the_inputs(robot):
    problem = OCProblem(robot, _rest([0.0] * 7).float(), _rest([0.2] * 7).float(), 20, 0.01)
    assert problem.dtype == torch.float32 and problem.robot.dtype == torch.float32
    result = solve_ddp(problem, DDPOptions(max_iterations=2))
    assert result.x.dtype == result.u.dtype == result.cost.dtype == torch.float32
    assert result.status[0] in ("converged", "max_iterations")


@pytest.mark.parametrize("kwargs, message", [
    (dict(x0=torch.zeros(13, dtype=DT)), r"x0 must have shape \[B, 14\] or \[14\], got \(13,\)"),
    (dict(x_goal=torch.zeros(2, 3, 14, dtype=DT)), r"x_goal must have shape \[B, 14\]"),
    (dict(x0=torch.zeros(2, 14, dtype=DT), x_goal=torch.zeros(3, 14, dtype=DT)), r"inconsistent batch sizes \(x0: 2, x_goal: 3"),
    (dict(dt=0.0), r"dt must be > 0, got 0.0"),
    (dict(dt=torch.tensor([0.01, -0.01], dtype=DT)), r"dt must be > 0"),
    (dict(N=0), "N must be a positive int"),
    (dict(N=10.5), "N must be a positive int"),
    (dict(x_goal=torch.tensor([0.0, 0, 0, float("nan")] + [0.0] * 10, dtype=DT)), r"x_goal has a non-finite entry at index \(3,\)"),
    (dict(Q=torch.ones(13, dtype=DT)), r"Q must have shape \[14\] \(diagonal\), \[14, 14\] or \[B, 14, 14\]"),
    (dict(R=-torch.ones(7, dtype=DT)), "R diagonal must be non-negative"),
    (dict(Qf=torch.triu(torch.ones(14, 14, dtype=DT))), "Qf must be symmetric"),
    (dict(u_ref=torch.zeros(7, 5, dtype=DT)), r"u_ref must be a scalar or have shape \[7\], \[10, 7\] or \[B, 10, 7\]"),
    (dict(mode="juggle"), "unknown mode 'juggle'"),
    (dict(integrator="rk45"), "integrator must be 'rk4' or 'euler'"),
])
def test_bad_input_is_a_clear_error(robot, kwargs, message):
    args = dict(x0=_rest([0.0] * 7), x_goal=_rest([0.2] * 7), N=10, dt=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        OCProblem(robot, **args)


def test_bad_warm_start_is_a_clear_error(robot):
    problem = OCProblem(robot, _rest([0.0] * 7), _rest([0.2] * 7), 10, 0.01)
    with pytest.raises(ValueError, match=r"u_init must have shape \[1, 10, 7\]"):
        solve_ddp(problem, u_init=torch.zeros(1, 11, 7, dtype=DT))
    bad = torch.zeros(1, 11, 14, dtype=DT)
    bad[0, 4, 2] = float("inf")
    with pytest.raises(ValueError, match="x_init has a non-finite entry at problem 0, knot 4, index 2"):
        solve_ddp(problem, x_init=bad)


def test_limits_that_exclude_the_start_are_a_clear_error(robot):
    q = [0.0] * 7
    q[3] = 2.5  # beyond J4's 2.0944 rad
    problem = OCProblem(robot, _rest(q), _rest([0.2] * 7), 10, 0.01)
    with pytest.raises(ValueError, match=r"x0 \(the start state\) of problem 0 violates block 'joint_position' at q\[3\]"):
        solve_admm(problem)
    problem = OCProblem(robot, _rest([0.2] * 7), _rest(q), 10, 0.01)
    with pytest.raises(ValueError, match=r"x_goal \(unreachable goal\) of problem 0 violates block 'joint_position'"):
        solve_admm(problem, default_blocks(robot))


def test_a_start_within_the_admm_tolerance_of_the_box_is_accepted(robot):
    """A segment starting where a converged ADMM segment ended may sit eps_abs outside the box."""
    q = [0.0] * 7
    q[1] = float(robot.planning_limits.q_max[1]) + 6e-6  # as the planner met it: 6e-6 rad past J2's limit
    problem = OCProblem(robot, _rest(q), _rest([0.2] * 7), 10, 0.01)
    result = solve_admm(problem, options=ADMMOptions(max_iterations=2, eps_abs=1e-4))
    assert result.x.shape == (1, 11, 14)
    with pytest.raises(ValueError, match="x0 \\(the start state\\)"):
        solve_admm(problem, options=ADMMOptions(max_iterations=2, eps_abs=1e-6))


def test_explicit_models_need_weights():
    model = LinearModel(torch.eye(2, dtype=DT), torch.ones(2, 1, dtype=DT))
    with pytest.raises(ValueError, match="Q, R and Qf are required"):
        OCProblem(None, torch.zeros(2, dtype=DT), torch.ones(2, dtype=DT), 5, 0.1, model=model)


def test_integration_error_is_rk4_local_error_and_flags_a_jumping_step(robot):
    """Step doubling measures RK4's local error: O(dt^5) on a smooth rollout (halving dt divides it by
    ~32), and a step whose controls make the explicit step jump stands out by orders of magnitude."""
    from sydebo import dynamics

    torch.manual_seed(0)
    q0 = torch.tensor([0.3, 0.5, -0.2, -1.2, 0.1, 0.8, 0.0], dtype=torch.float64)
    x0 = torch.cat((q0, torch.zeros(7, dtype=torch.float64)))
    errors = []
    for dt in (0.05, 0.025):
        N = int(round(0.2 / dt))
        u = dynamics.gravity_torques(robot, q0).expand(N, 7) + 0.5 * torch.sin(torch.arange(N)[:, None] * dt * 10.0
                                                                                 + torch.arange(7))
        x = [x0]
        for k in range(N):
            x.append(dynamics.rk4_step(robot, x[-1], u[k], torch.tensor(dt, dtype=torch.float64)))
        problem = OCProblem(robot, x0, x[-1], N, dt)
        errors.append(float(problem.integration_error(torch.stack(x)[None], u[None])[0]))
    assert 16 < errors[0] / errors[1] < 64
    assert errors[0] < 1e-3
    kick = dynamics.gravity_torques(robot, q0).clone()
    kick[6] += 100.0  # the wrist's small inertia: a 50 ms RK4 step under this torque no longer resolves it
    problem = OCProblem(robot, x0, x0, 1, 0.05)
    x = torch.stack((x0, dynamics.rk4_step(robot, x0, kick, torch.tensor(0.05, dtype=torch.float64))))[None]
    assert float(problem.integration_error(x, kick[None, None])[0]) > 1.0
