"""Independent references built with Pinocchio and Crocoddyl from the same URDF (test oracles only)."""

from __future__ import annotations

import numpy as np


def pinocchio_model(urdf_path: str):
    import pinocchio

    model = pinocchio.buildModelFromUrdf(urdf_path)
    return model, model.createData()


def pinocchio_rk4_rollout(urdf_path: str, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """x [N+1, 14]: RK4 with zero-order-hold torques, accelerations from Pinocchio's ABA."""
    import pinocchio

    model, data = pinocchio_model(urdf_path)
    nq = model.nq

    def rate(x, tau):
        return np.concatenate([x[nq:], pinocchio.aba(model, data, x[:nq], x[nq:], tau)])

    xs = [np.asarray(x0, dtype=float)]
    for tau in u:
        x = xs[-1]
        k1 = rate(x, tau)
        k2 = rate(x + 0.5 * dt * k1, tau)
        k3 = rate(x + 0.5 * dt * k2, tau)
        k4 = rate(x + dt * k3, tau)
        xs.append(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    return np.array(xs)


def crocoddyl_reach(urdf_path: str, x0, x_goal, N: int, dt: float, Q, R, Qf, integrator: str = "rk4"):
    """A Crocoddyl shooting problem for J (the OCProblem docstring) with RK4 (or Euler) integration.

    Crocoddyl's integrated models multiply the running cost by dt, so the running weights are
    divided by dt; the terminal model is unscaled. (With RK4 Crocoddyl also integrates the running
    cost over the four stages, so its objective differs slightly from the knot-sampled J: compare
    solutions under J, evaluated by the caller.)
    """
    import crocoddyl
    import pinocchio

    model = pinocchio.buildModelFromUrdf(urdf_path)
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)

    def cost_model(state_weights, control_weights, scale):
        costs = crocoddyl.CostModelSum(state, actuation.nu)
        goal = crocoddyl.ResidualModelState(state, np.asarray(x_goal, dtype=float), actuation.nu)
        costs.addCost("state", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(np.asarray(state_weights, dtype=float) * scale), goal), 1.0)
        if control_weights is not None:
            control = crocoddyl.ResidualModelControl(state, actuation.nu)
            costs.addCost("control", crocoddyl.CostModelResidual(
                state, crocoddyl.ActivationModelWeightedQuad(np.asarray(control_weights, dtype=float) * scale), control), 1.0)
        return costs

    running_dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, cost_model(Q, R, 1.0 / dt))
    terminal_dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, cost_model(Qf, None, 1.0))
    if integrator == "rk4":
        running = crocoddyl.IntegratedActionModelRK(running_dam, crocoddyl.RKType.four, dt)
        terminal = crocoddyl.IntegratedActionModelRK(terminal_dam, crocoddyl.RKType.four, 0.0)
    else:
        running = crocoddyl.IntegratedActionModelEuler(running_dam, dt)
        terminal = crocoddyl.IntegratedActionModelEuler(terminal_dam, 0.0)
    return crocoddyl.ShootingProblem(np.asarray(x0, dtype=float), [running] * N, terminal)


def crocoddyl_fddp(problem, max_iterations: int = 200, th_stop: float = 1e-9):
    """Solve with FDDP from Crocoddyl's default guess (x0 everywhere, quasi-static controls).

    Returns (xs [N+1, nx], us [N, nu], iterations, solved flag).
    """
    import crocoddyl

    solver = crocoddyl.SolverFDDP(problem)
    solver.th_stop = th_stop
    xs = [problem.x0] * (problem.T + 1)
    us = problem.quasiStatic([problem.x0] * problem.T)
    solved = solver.solve(xs, us, max_iterations, False)
    return np.array(solver.xs), np.array(solver.us), solver.iter, solved
