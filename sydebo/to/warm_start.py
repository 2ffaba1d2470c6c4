"""Interpolated warm starts for arm-only problems (state x = (q, qd), control u = tau).

`cubic_warm_start` joins each problem's start and goal by the cubic Hermite curve in joint space
that matches both end positions and velocities over the segment's duration T = N dt::

    q(s) = h00(s) q0 + h10(s) T qd0 + h01(s) qg + h11(s) T qdg,   s = t / T in [0, 1]

with the Hermite basis h00 = 2s^3 - 3s^2 + 1, h10 = s^3 - 2s^2 + s, h01 = -2s^3 + 3s^2,
h11 = s^3 - s^2, and takes the torques from inverse dynamics, u_k = RNEA(q_k, qd_k, qdd_k). From rest to
rest the peak speed of each joint is 1.5 |Δq| / T, so a segment timed with at least 1.5 |Δq| / qd_max
(the query's ``timing.velocity_margin``) starts inside the velocity box. The knots are not an exact
rollout of u (RK4 of a zero-order-hold torque only approximates the cubic), which the multiple-shooting
solvers accept: the first DDP iterations close the small gaps.

Why: DDP-ADMM warm-started from the stage-1 solution (the paper's choice) can diverge when that
solution lies far outside the boxes (clutter scene, box_4's side pre-grasp: |qd| up to 6x the limit; the
one-step DDP blocks then open the dynamics gaps without bound). From the cubic it converged on every
segment of the clutter plan to the same cost (docs/planner.md).
"""

from __future__ import annotations

import torch

from sydebo.dynamics import rnea

from .problem import OCProblem


def cubic_warm_start(problem: OCProblem) -> tuple[torch.Tensor, torch.Tensor]:
    """(x ``[B, N+1, 2 nq]``, u ``[B, N, nq]``) of the cubic Hermite from x0 to x_goal (module docstring)."""
    robot = problem.robot
    if robot is None or set(problem.state_layout) != {"q", "qd"}:
        raise ValueError("cubic_warm_start needs an arm-only problem with a robot (state x = (q, qd))")
    nq = robot.nq
    T = (problem.N * problem.dt)[:, None, None]  # [B, 1, 1]
    s = torch.linspace(0.0, 1.0, problem.N + 1, dtype=problem.dtype, device=problem.device)[None, :, None]
    q0, qg = problem.x0[:, None, :nq], problem.x_goal[:, None, :nq]
    v0, vg = problem.x0[:, None, nq:] * T, problem.x_goal[:, None, nq:] * T  # velocities in s-units
    q = (2 * s**3 - 3 * s**2 + 1) * q0 + (s**3 - 2 * s**2 + s) * v0 + (3 * s**2 - 2 * s**3) * qg + (s**3 - s**2) * vg
    qd = ((6 * s**2 - 6 * s) * q0 + (3 * s**2 - 4 * s + 1) * v0 + (6 * s - 6 * s**2) * qg + (3 * s**2 - 2 * s) * vg) / T
    qdd = ((12 * s - 6) * q0 + (6 * s - 4) * v0 + (6 - 12 * s) * qg + (6 * s - 2) * vg) / T**2
    u = rnea(robot, q[:, :-1], qd[:, :-1], qdd[:, :-1])
    return torch.cat((q, qd), -1), u
