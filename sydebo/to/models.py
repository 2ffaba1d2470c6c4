"""Discrete-time dynamics models for the trajectory optimisers.

A model maps a state x ``[..., nx]`` and a control u ``[..., nu]`` (any leading dimensions, shared by
x, u and the step ``dt``, a tensor broadcastable to ``x.shape[:-1]``) to the next state, and gives
the exact Jacobians of that map. The solvers call `step` and `linearize` once per iteration for all
knots of all problems together, so an implementation should be batched, not loop over samples.
A model with per-problem parameters (the contact modes' object mass, grasp offset, ...) also
defines ``take(index)`` -> the model of those problems; the solvers call it when they iterate on a
subset of the batch, so the leading dimension of x is then always the problem.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class DynamicsModel(Protocol):
    """x_{k+1} = f(x_k, u_k; dt) with Jacobians A = df/dx ``[..., nx, nx]``, B = df/du ``[..., nx, nu]``."""

    nx: int
    nu: int

    def step(self, x: torch.Tensor, u: torch.Tensor, dt: torch.Tensor) -> torch.Tensor: ...

    def linearize(self, x: torch.Tensor, u: torch.Tensor, dt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...

    def quasi_static_control(self, x: torch.Tensor) -> torch.Tensor:
        """The control that holds state x still if it is at rest (the default warm start)."""
        ...


class LinearModel:
    """x_{k+1} = A x_k + B u_k + c, already discrete (``dt`` is ignored). A ``[nx, nx]``, B ``[nx, nu]``."""

    def __init__(self, A: torch.Tensor, B: torch.Tensor, c: torch.Tensor | None = None):
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square [nx, nx] matrix, got shape {tuple(A.shape)}")
        if B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise ValueError(f"B must have shape [{A.shape[0]}, nu], got {tuple(B.shape)}")
        self.A, self.B = A, B
        self.c = torch.zeros(A.shape[0], dtype=A.dtype, device=A.device) if c is None else c
        self.nx, self.nu = B.shape

    def step(self, x, u, dt):
        return x @ self.A.mT + u @ self.B.mT + self.c

    def linearize(self, x, u, dt):
        shape = x.shape[:-1]
        return self.A.expand(*shape, self.nx, self.nx), self.B.expand(*shape, self.nx, self.nu)

    def quasi_static_control(self, x):
        return x.new_zeros(*x.shape[:-1], self.nu)


class ArmModel:
    """The robot arm in free motion: x = (q, qd), u = tau, one RK4 or Euler step of `sydebo.dynamics`.

    ``jacobians="exact"`` differentiates the RK4 step through all four stages; ``"first"`` evaluates
    the derivatives once, at the knot (O(dt^2)-accurate, about 4x cheaper). The solvers' line search
    always uses the exact step, so "first" changes the search direction, never the dynamics.
    """

    def __init__(self, robot, integrator: str = "rk4", jacobians: str = "exact"):
        from sydebo import dynamics  # imported here so that the solvers work without the arm code

        if integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator must be 'rk4' or 'euler', got {integrator!r}")
        if jacobians not in ("exact", "first"):
            raise ValueError(f"jacobians must be 'exact' or 'first', got {jacobians!r}")
        self.robot, self.integrator, self.jacobians = robot, integrator, jacobians
        self._dynamics = dynamics
        self.nx, self.nu = robot.nx, robot.nu

    def step(self, x, u, dt):
        step = self._dynamics.rk4_step if self.integrator == "rk4" else self._dynamics.euler_step
        return step(self.robot, x, u, dt)

    def linearize(self, x, u, dt):
        if self.integrator == "euler":
            return self._dynamics.euler_jacobians(self.robot, x, u, dt)
        return self._dynamics.rk4_jacobians(self.robot, x, u, dt, stages=self.jacobians)

    def quasi_static_control(self, x):
        nq = self.robot.nq
        return self._dynamics.bias_forces(self.robot, x[..., :nq], x[..., nq:])
