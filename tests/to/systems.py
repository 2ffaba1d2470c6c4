"""Small reference systems and closed-form solutions for the trajectory-optimiser tests.

Everything here is independent of `sydebo.to`'s numerics: the LQR is numpy's, the pendulum's
Jacobians come from autograd, not from hand-derived formulas shared with the solver.
"""

from __future__ import annotations

import numpy as np
import torch


def lqr_reference(A, B, Q, R, Qf, x0, x_goal, u_ref):
    """Finite-horizon discrete LQR with tracking terms, by the Riccati recursion in numpy.

    Minimises sum_k 1/2|x_k - g|^2_Q + 1/2|u_k - r_k|^2_R + 1/2|x_N - g|^2_Qf, x_{k+1} = A x_k + B u_k.
    The value function is V_k(x) = 1/2 x^T P x + p^T x + const. Returns (x [N+1, n], u [N, m], J).
    """
    N = u_ref.shape[0]
    P, p = Qf, -Qf @ x_goal
    gains = []
    for k in reversed(range(N)):
        S = R + B.T @ P @ B
        K = -np.linalg.solve(S, B.T @ P @ A)
        kk = -np.linalg.solve(S, B.T @ p - R @ u_ref[k])
        Acl = A + B @ K
        p = -Q @ x_goal + K.T @ R @ (kk - u_ref[k]) + Acl.T @ (P @ B @ kk + p)
        P = Q + K.T @ R @ K + Acl.T @ P @ Acl
        gains.append((K, kk))
    gains.reverse()
    x = [x0]
    u = []
    for K, kk in gains:
        u.append(K @ x[-1] + kk)
        x.append(A @ x[-1] + B @ u[-1])
    x, u = np.array(x), np.array(u)
    e = x - x_goal
    J = 0.5 * sum(e[k] @ Q @ e[k] for k in range(N)) + 0.5 * e[N] @ Qf @ e[N]
    J += 0.5 * sum((u[k] - u_ref[k]) @ R @ (u[k] - u_ref[k]) for k in range(N))
    return x, u, J


class Pendulum:
    """A damped pendulum with a motor, x = (theta, omega), u = torque; RK4 step, autograd Jacobians."""

    nx, nu = 2, 1

    def __init__(self, mass=1.0, length=0.5, damping=0.1, gravity=9.81):
        self.m, self.l, self.c, self.g = mass, length, damping, gravity

    def _rate(self, x, u):
        theta, omega = x[..., 0], x[..., 1]
        acc = (u[..., 0] - self.c * omega - self.m * self.g * self.l * torch.sin(theta)) / (self.m * self.l ** 2)
        return torch.stack((omega, acc), -1)

    def step(self, x, u, dt):
        dt = dt[..., None]
        k1 = self._rate(x, u)
        k2 = self._rate(x + 0.5 * dt * k1, u)
        k3 = self._rate(x + 0.5 * dt * k2, u)
        k4 = self._rate(x + dt * k3, u)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def linearize(self, x, u, dt):
        shape = x.shape[:-1]
        xf, uf = x.reshape(-1, 2), u.reshape(-1, 1)
        dtf = dt.expand(shape).reshape(-1)
        jac = torch.func.vmap(torch.func.jacrev(lambda a, b, h: self.step(a, b, h), argnums=(0, 1)))
        A, B = jac(xf, uf, dtf)
        return A.reshape(*shape, 2, 2), B.reshape(*shape, 2, 1)

    def quasi_static_control(self, x):
        return (self.m * self.g * self.l * torch.sin(x[..., :1]) + self.c * x[..., 1:]).clone()
