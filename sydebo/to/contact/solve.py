"""Solving contact-mode batches: DDP-ADMM on the problems that can succeed, a status for the others.

`solve_contact` runs `sydebo.to.solve_admm` with the mode's blocks (`.blocks.contact_blocks`) on the
problems `.problems.diagnose` lets through and reports the others' reason as their status, with
x = x0, the quasi-static torque and cost inf, instead of a NaN. See docs/contact.md.
"""

from __future__ import annotations

import math

import torch

from ..admm import ADMMOptions, solve_admm
from ..ddp import take_model
from ..problem import OCProblem
from ..result import TOResult
from .blocks import contact_blocks
from .problems import diagnose


def subproblem(problem: OCProblem, index: torch.Tensor) -> OCProblem:
    """The problems ``index`` of a batch, as a problem of their own (same mode, model parameters)."""
    cost = problem.cost
    return OCProblem(problem.robot, problem.x0[index], problem.x_goal[index], problem.N, problem.dt[index],
                     Q=cost.Q[index], R=cost.R[index], Qf=cost.Qf[index], u_ref=cost.u_ref[index],
                     integrator=problem.integrator, mode=problem.mode, model=take_model(problem.model, index),
                     state_layout=problem.state_layout, control_layout=problem.control_layout)


def _scatter(full, part, index, dim):
    return full.index_copy(dim, index, part.to(full.dtype))


def solve_contact(problem: OCProblem, blocks=None, options: ADMMOptions | None = None, **warm) -> TOResult:
    """DDP-ADMM on the feasible problems of a contact-mode batch; the others get the `diagnose` reason
    as status, x = x0 at every knot, u = the quasi-static torque and cost inf.

    ``blocks=None``: `contact_blocks` of the mode (contact limits; the friction cone for "push",
    mu = the model's ``config.gripper_friction``, `ContactConfig`). ``warm``: `solve_admm` warm starts.
    Contact force per knot: ``result.x[..., problem.layout_slice("x", "lambda")]``.
    """
    if problem.mode not in ("hold", "push", "throw"):
        raise ValueError(f"solve_contact is for the contact modes, got mode {problem.mode!r}")
    if blocks is None:
        blocks = contact_blocks(problem.robot, problem.mode, mu=problem.model.config.gripper_friction)
    reasons = diagnose(problem)
    feasible = torch.tensor([r is None for r in reasons], device=problem.device)
    if bool(feasible.all()):
        return solve_admm(problem, blocks, options, **warm)
    B, N = problem.B, problem.N
    x = problem.x0[:, None].expand(B, N + 1, problem.nx).clone()
    u = problem.model.quasi_static_control(problem.x0)[:, None].expand(B, N, problem.nu).clone()
    status = list(reasons)
    cost = torch.full((B,), math.inf, dtype=problem.dtype, device=problem.device)
    zeros = torch.zeros(B, dtype=problem.dtype, device=problem.device)
    if not bool(feasible.any()):
        return TOResult(x=x, u=u, cost=cost, status=tuple(status), iterations=torch.zeros(B, dtype=torch.int64),
                        cost_history=cost[None], defect=zeros, reg=zeros, wall_time=0.0, x_bar=x, u_bar=u)
    index = feasible.nonzero().flatten()
    part = solve_admm(subproblem(problem, index), blocks, options,
                      **{k: (v if not isinstance(v, torch.Tensor) else v[index]) for k, v in warm.items()})
    for i, b in enumerate(index.tolist()):
        status[b] = part.status[i]
    history = cost[None].expand(part.cost_history.shape[0], B).clone()

    def per_block(values, dim):
        out = {}
        for name, value in values.items():
            shape = list(value.shape)
            shape[dim] = B
            out[name] = _scatter(torch.zeros(shape, dtype=value.dtype, device=value.device), value, index, dim)
        return out

    return TOResult(
        x=_scatter(x, part.x, index, 0), u=_scatter(u, part.u, index, 0), cost=_scatter(cost, part.cost, index, 0),
        status=tuple(status), iterations=_scatter(torch.zeros(B, dtype=torch.int64), part.iterations, index, 0),
        cost_history=_scatter(history, part.cost_history, index, 1), defect=_scatter(zeros, part.defect, index, 0),
        reg=_scatter(zeros, part.reg, index, 0), wall_time=part.wall_time, timings=part.timings,
        x_bar=_scatter(x, part.x_bar, index, 0), u_bar=_scatter(u, part.u_bar, index, 0),
        residuals=per_block(part.residuals, 1), dual_residuals=per_block(part.dual_residuals, 1),
        duals=per_block(part.duals, 0), projections=per_block(part.projections, 0), rho=per_block(part.rho, 0),
        admm_iterations=_scatter(torch.zeros(B, dtype=torch.int64), part.admm_iterations, index, 0))
