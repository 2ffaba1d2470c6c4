"""The cubic joint-space warm start: the Hermite curve's closed form, Pinocchio's inverse dynamics, and the
clutter segment it exists for."""

import numpy as np
import pytest
import torch

from sydebo.to import ADMMOptions, OCProblem, cubic_warm_start, default_blocks, solve_admm

# box_5's side pre-grasp in the paper's clutter scene (planner_quick.yaml, after subtask 1 and box_4):
# warm-started from its stage-1 solution (|qd| up to 6x the limit) DDP-ADMM diverged.
X0 = [-1.002521, 0.91132, 1.776327, 1.107754, -2.246432, 1.700647, -0.514469,
      -1e-05, -0.000367, -0.002721, -0.008507, -0.006239, 0.013574, 0.00453]
GOAL = [-1.647109, -1.845969, 1.98155, -1.764022, 1.038445, -0.505501, 0.83472] + [0.0] * 7


def test_cubic_matches_the_hermite_closed_form_and_pinocchio_rnea(robot, pin_model, pin_data):
    import pinocchio

    generator = torch.Generator().manual_seed(0)
    x0 = torch.cat((torch.rand(3, 7, generator=generator, dtype=torch.float64) - 0.5,
                    0.2 * torch.randn(3, 7, generator=generator, dtype=torch.float64)), 1)
    goal = torch.cat((torch.rand(3, 7, generator=generator, dtype=torch.float64) - 0.5, torch.zeros(3, 7, dtype=torch.float64)), 1)
    N, dt = 40, 0.05
    problem = OCProblem(robot, x0, goal, N, dt)
    x, u = cubic_warm_start(problem)
    assert x.shape == (3, N + 1, 14) and u.shape == (3, N, 7)
    assert torch.allclose(x[:, 0], x0, atol=1e-12) and torch.allclose(x[:, -1], goal, atol=1e-12)
    # velocities are the positions' time derivative (central differences of the cubic are exact to O(dt^2))
    central = (x[:, 2:, :7] - x[:, :-2, :7]) / (2 * dt)
    assert torch.allclose(central, x[:, 1:-1, 7:], atol=5e-3)
    # RNEA against Pinocchio at the curve's exact acceleration (second derivative of the cubic)
    T = N * dt
    s = torch.arange(N, dtype=torch.float64)[:, None] / N
    q0, v0, qg = x0[0, :7], x0[0, 7:] * T, goal[0, :7]
    qdd = ((12 * s - 6) * q0 + (6 * s - 4) * v0 + (6 - 12 * s) * qg) / T**2
    for k in range(0, N, 5):
        expected = pinocchio.rnea(pin_model, pin_data, x[0, k, :7].numpy(), x[0, k, 7:].numpy(), qdd[k].numpy())
        assert np.abs(u[0, k].numpy() - expected).max() <= 1e-9 * (1 + np.abs(expected).max())


def test_rest_to_rest_peak_speed_is_one_and_a_half_mean_speed(robot):
    x0 = torch.zeros(14, dtype=torch.float64)
    goal = x0.clone()
    goal[:7] = torch.linspace(-1.0, 1.2, 7, dtype=torch.float64)
    problem = OCProblem(robot, x0, goal, 50, 0.04)  # T = 2 s, N even: the midpoint is a knot
    x, _ = cubic_warm_start(problem)
    assert torch.allclose(x[0, :, 7:].abs().amax(0), 1.5 * goal[:7].abs() / 2.0, atol=1e-12)


def test_cubic_warm_start_needs_an_arm_problem(robot):
    from sydebo.to import LinearModel

    model = LinearModel(torch.eye(2, dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64))
    problem = OCProblem(None, torch.zeros(2, dtype=torch.float64), torch.ones(2, dtype=torch.float64), 5, 0.1, model=model,
                        Q=torch.ones(2), R=torch.ones(1), Qf=torch.ones(2))
    with pytest.raises(ValueError, match="arm-only problem"):
        cubic_warm_start(problem)


def test_admm_converges_from_the_cubic_on_the_clutter_side_pre_grasp(robot):
    problem = OCProblem(robot, torch.tensor(X0, dtype=torch.float64), torch.tensor(GOAL, dtype=torch.float64), 83, 0.05)
    x, u = cubic_warm_start(problem)
    limits = robot.planning_limits
    assert float((x[0, :, 7:].abs() / limits.qd_max).max()) <= 1.0 + 1e-9  # the curve starts inside the box
    result = solve_admm(problem, default_blocks(robot), ADMMOptions(), x_init=x, u_init=u)
    assert result.status == ("converged",)
    assert float(result.defect[0]) <= 1e-9
    assert float((result.u_bar[0].abs() - limits.tau_max).max()) <= 1e-12
    assert float((result.x[0, :, 7:].abs() / limits.qd_max).max()) <= 1.005
