"""Batched DDP-ADMM (SyDeBO §IV-B, eq. (11), Algorithm 2).

Maths. With blocks b = 1..nb, each a convex set C_b for a selection S_b of x (knots 0..N) or u
(knots 0..N-1), scaled duals w_b and penalties rho_b, iteration p is

    (x, u)^{p+1} = argmin_{dynamics} J(x, u) + sum_b rho_b/2 ||S_b x - xbar_b^p + w_b^p||^2   (DDP block)
    xbar_b^{p+1} = Pi_{C_b}(S_b x^{p+1} + w_b^p)                                         (projection blocks)
    w_b^{p+1}    = w_b^p + S_b x^{p+1} - xbar_b^{p+1}

(the same with u for control blocks; a block may restrict its proximal term to some knots,
`ProjectionBlock.proximal_knots`: the linearised collision block's is on where its projection has moved
a knot, w != 0). The DDP block is `sydebo.to.ddp` warm-started from the
previous iterate, with the proximal terms as extra quadratic costs. A block with rho = 0 is off: it
adds no cost and keeps w = 0 (its projection and residual are still reported), so with every rho = 0
this is one plain DDP solve, the paper's stage 1, identical to `solve_ddp`.

Residuals per block and problem (sums over the block's knots):
    primal r_b = sum_k ||S_b x_k - xbar_b,k||_2,    dual s_b = sum_k ||rho_b (xbar_b,k^p - xbar_b,k^(p-1))||_2.
Stopping (the paper's ||x - xbar|| <= eps_x, ||u - ubar|| <= eps_u, absolute and relative): a
problem stops when, for every active block, r_b <= eps_b and sum_k ||xbar_b,k^p - xbar_b,k^(p-1)|| <= eps_b with
eps_b = eps_abs * K_b + eps_rel * max(sum_k ||S_b x_k||, sum_k ||xbar_b,k||) (K_b knots), and its last DDP
block has closed its gaps (defect <= the DDP tolerance). Optional rho adaptation (``adapt_rho``) is
residual balancing on the normalised residuals (Boyd et al. 2011 §3.4.1, scaled as in OSQP): when
r_b/max(||S x||, ||xbar||) and s_b/||rho_b w_b|| differ by more than ``balance``, rho_b is multiplied by
the square root of their ratio (at most ``rho_step``) and w_b divided by the same factor. The DDP
block is inexact (one Gauss-Newton step per ADMM iteration, `ADMMOptions`); once the residuals
are within tolerance it is solved to tolerance ("polished") before the problem is declared converged.

Initialisation: (x, u) from the warm start, else a stage-1 DDP solve (the paper's stage 2 warm
start); xbar_b = Pi(S_b x) and w_b = 0 unless given (the original code's duals equal to the trajectory
are not reproduced).
"""

from __future__ import annotations

import dataclasses
import time

import torch

from ..config import setting, validate
from ..errors import ConfigError
from ..threads import on_library_threads
from .blocks import ProjectionBlock, default_blocks
from .costs import Proximal
from .ddp import DDPOptions, initial_guess, run_ddp, solve_ddp, take_model
from .problem import OCProblem
from .result import CONVERGED, DIVERGED, MAX_ITERATIONS, RUNNING, TOResult, status_names


@dataclasses.dataclass(frozen=True)
class ADMMOptions:
    """DDP-ADMM settings (defaults: the paper's tolerances; docs/to.md gives the measurements behind them).

    ``ddp`` is the DDP block run in every ADMM iteration: one warm-started Gauss-Newton step by
    default (the paper code ran 15 iLQR iterations; one step gives the same residual per ADMM iteration
    at a third of the cost), with tolerances tight enough that it always steps. ``ddp.multiplier_merit``
    (off) keeps the one-step blocks from opening the gaps without bound from a warm start far outside
    the boxes, at the price of slower convergence elsewhere. When the residuals have met the tolerance,
    ``polish_iterations`` more DDP iterations at the final xbar, w close the dynamics gaps. ``stage1``
    is the plain DDP solve used as the warm start when none is given. ``adapt_rho`` switches on
    residual balancing (off: the paper's fixed rho, which does better on the arm's constrained moves).
    """

    max_iterations: int = setting("at_least_one", default=200)
    eps_abs: float = setting("non_negative", default=1e-4)
    eps_rel: float = setting("non_negative", default=1e-4)
    adapt_rho: bool = False
    balance: float = setting("positive", default=10.0)
    rho_step: float = setting("positive", default=5.0)
    rho_range: tuple[float, float] = setting("interval", default=(1e-4, 1e4))  # limits of the adaptation multiplier
    polish_iterations: int = setting("non_negative", default=10)
    ddp: DDPOptions = DDPOptions(max_iterations=1, reg_init=1e-6, tol_fun=1e-12, tol_grad=1e-12)
    stage1: DDPOptions = DDPOptions()

    def __post_init__(self):
        validate(self)
        if self.eps_abs == 0 and self.eps_rel == 0:
            raise ConfigError("eps_abs and eps_rel must not both be 0", key="eps_abs/eps_rel")


@dataclasses.dataclass
class _Bound:
    """A block resolved against a problem: slice, knots, per-component rho, iterate and dual."""

    block: ProjectionBlock
    sl: slice
    knots: int
    rho: torch.Tensor  # [k]
    multiplier: torch.Tensor  # [B] (rho adaptation)
    z: torch.Tensor  # [B, K, k] projected iterate xbar_b
    w: torch.Tensor  # [B, K, k] scaled dual

    def select(self, x, u):
        return (x if self.block.variable == "x" else u)[..., self.sl]

    def effective_rho(self):
        return self.multiplier[:, None] * self.rho  # [B, k]


def _bind(problem: OCProblem, blocks, x, u, warm_start, x_bar_init, u_bar_init, duals_init, rho_init,
          state_tolerance: float):
    names = [b.name for b in blocks]
    if len(set(names)) != len(names):
        raise ValueError(f"block names must be unique, got {names}")
    duals_init = dict(warm_start.duals if warm_start is not None else {}, **(duals_init or {}))
    rho_init = dict(warm_start.rho if warm_start is not None else {}, **(rho_init or {}))
    if warm_start is not None:
        x_bar_init = warm_start.x_bar if x_bar_init is None else x_bar_init
        u_bar_init = warm_start.u_bar if u_bar_init is None else u_bar_init
    bound = []
    for block in blocks:
        if not isinstance(block, ProjectionBlock):
            raise ValueError(f"blocks must be ProjectionBlock instances, got {type(block).__name__}")
        sl = problem.layout_slice(block.variable, block.component)
        size = sl.stop - sl.start
        knots = problem.N + 1 if block.variable == "x" else problem.N
        if block.active:
            if block.variable == "x":
                # Within the primal tolerance: a segment starting where a converged one ended may lie that
                # far outside the box.
                block.check_inside(problem.x0[:, sl], "x0 (the start state)", tol=state_tolerance)
                block.check_inside(problem.x_goal[:, sl], "x_goal (unreachable goal)", tol=state_tolerance)
        full, bar_init, dim = (x, x_bar_init, problem.nx) if block.variable == "x" else (u, u_bar_init, problem.nu)
        if bar_init is not None:
            full = problem.check_trajectory(bar_init, f"{block.variable}_bar_init", knots, dim)
        z = block.project(full[..., sl])
        w = torch.zeros_like(z)
        if block.active and block.name in duals_init:
            w = duals_init[block.name].to(z).expand_as(z).clone()
        multiplier = torch.ones(problem.B, dtype=problem.dtype, device=problem.device)
        if block.name in rho_init:
            multiplier = torch.as_tensor(rho_init[block.name], dtype=problem.dtype, device=problem.device).expand(problem.B).clone()
        bound.append(_Bound(block, sl, knots, block.rho_vector(size, problem.dtype, problem.device), multiplier, z, w))
    return bound


def _proximal(problem: OCProblem, bound: list[_Bound], x, u, idx) -> Proximal:
    """rho/2 ||S x - (xbar - w)||^2 summed over the active blocks, for the problems ``idx``."""
    active = [(b, b.block.proximal_knots(b.w[idx])) for b in bound if b.block.active]
    per_knot = any(knots is not None for _, knots in active)
    wx, wu = (torch.zeros_like(x), torch.zeros_like(u)) if per_knot else (torch.zeros_like(x[:, :1]), torch.zeros_like(u[:, :1]))
    tx, tu = torch.zeros_like(x), torch.zeros_like(u)
    for b, knots in active:
        rho = b.effective_rho()[idx][:, None]  # [b, 1, k]
        if knots is not None:
            rho = rho * knots  # [b, K, k]
        weight, target = (wx, tx) if b.block.variable == "x" else (wu, tu)
        weight[..., b.sl] += rho
        target[..., b.sl] += rho * (b.z[idx] - b.w[idx])
    tx = torch.where(wx > 0, tx / wx.clamp_min(1e-300), x)
    tu = torch.where(wu > 0, tu / wu.clamp_min(1e-300), u)
    return Proximal(wx=wx, x_target=tx, wu=wu, u_target=tu)


def _balance(b: _Bound, r, s, sx, z_new, w_new, rho, running, opts) -> torch.Tensor:
    """Residual balancing on normalised residuals: rescale b's rho multiplier; returns the rescaled w."""
    r_hat = r / torch.maximum(_knot_norms(sx), _knot_norms(z_new)).clamp_min(1e-300)
    s_hat = s / _knot_norms(rho * w_new).clamp_min(1e-300)
    ratio = torch.sqrt(r_hat / s_hat.clamp_min(1e-300))
    unbalanced = (ratio > opts.balance) | (ratio < 1 / opts.balance)
    factor = torch.where(unbalanced & running & (r > 0) & (s > 0), ratio.clamp(1 / opts.rho_step, opts.rho_step), 1.0)
    new_multiplier = (b.multiplier * factor).clamp(*opts.rho_range)
    w_new = w_new * (b.multiplier / new_multiplier)[:, None, None]  # scaled duals: rho * w is invariant
    b.multiplier = new_multiplier
    return w_new


def _knot_norms(t):
    return t.norm(dim=-1).sum(-1)  # [B, K, k] -> [B]


@on_library_threads
def solve_admm(problem: OCProblem, blocks: list[ProjectionBlock] | None = None, options: ADMMOptions | None = None, *,
               warm_start: TOResult | None = None, x_init=None, u_init=None, x_bar_init=None, u_bar_init=None,
               duals_init: dict[str, torch.Tensor] | None = None, rho_init: dict[str, torch.Tensor] | None = None,
               reg_init=None) -> TOResult:
    """Solve the B problems under the projection ``blocks`` by DDP-ADMM (module docstring).

    ``blocks=None``: the robot's joint-position, joint-velocity and torque boxes with the paper's
    penalties (1e4, 1e3, 1). Warm starts: a previous `TOResult` (``warm_start``: its x, u and, from
    an ADMM result, x_bar, u_bar, duals, rho multipliers), or each variable explicitly (explicit
    arguments win). ``rho_init`` holds the adaptation multipliers (name -> ``[B]``), ``duals_init``
    the scaled duals (name -> ``[B, K, k]``). Raises ValueError for a start state or goal outside an
    active state block by more than ``eps_abs``. Returns a `TOResult` with ``x_bar``, ``u_bar``, ``residuals``,
    ``dual_residuals``, ``duals``, ``rho`` and ``admm_iterations``.
    """
    opts = options or ADMMOptions()
    start = time.perf_counter()
    if blocks is None:
        if problem.robot is None:
            raise ValueError("blocks=None needs a problem with a robot (its planning limits)")
        blocks = default_blocks(problem.robot)
    blocks = list(blocks)
    timings: dict[str, float] = {}
    B = problem.B

    explicit = x_init is not None or u_init is not None or warm_start is not None
    if not any(b.active for b in blocks) or not explicit:
        stage1 = solve_ddp(problem, opts.stage1, x_init=x_init, u_init=u_init, warm_start=warm_start, reg_init=reg_init)
        timings["stage1"] = stage1.wall_time
        x, u, reg, ddp_iterations = stage1.x, stage1.u, stage1.reg, stage1.iterations.clone()
        status = torch.where(torch.tensor([s == "diverged" for s in stage1.status], device=problem.device), DIVERGED, RUNNING)
    else:
        x, u = initial_guess(problem, x_init, u_init, warm_start)
        reg = torch.full((B,), opts.ddp.reg_init, dtype=problem.dtype, device=problem.device)
        if reg_init is not None:
            reg = torch.as_tensor(reg_init, dtype=problem.dtype, device=problem.device).expand(B).clone()
        elif warm_start is not None:
            reg = warm_start.reg.clamp_min(opts.ddp.reg_init)
        ddp_iterations = torch.zeros(B, dtype=torch.int64, device=problem.device)
        status = torch.full((B,), RUNNING, dtype=torch.int64, device=problem.device)
    bound = _bind(problem, blocks, x, u, warm_start, x_bar_init, u_bar_init, duals_init, rho_init, opts.eps_abs)
    any_active = any(b.block.active for b in bound)

    primal = {b.block.name: [] for b in bound}
    dual = {b.block.name: [] for b in bound}
    history = [problem.cost_of(x, u)]
    admm_iterations = torch.zeros(B, dtype=torch.int64, device=problem.device)
    defect = torch.zeros(B, dtype=problem.dtype, device=problem.device)
    solver = {"x": x, "u": u, "reg": reg, "defect": defect, "iterations": ddp_iterations, "status": status}

    def ddp_block(idx, ddp_options):
        """Minimise J + the proximal terms of the current xbar, w for the problems idx (warm-started)."""
        cost = problem.cost.take(idx).with_proximal(_proximal(problem, bound, solver["x"][idx], solver["u"][idx], idx))
        core, _ = run_ddp(take_model(problem.model, idx), cost, problem.x0[idx], problem.dt[idx], solver["x"][idx], solver["u"][idx],
                          ddp_options, solver["reg"][idx], timings)
        for key, value in (("x", core.x), ("u", core.u), ("reg", core.reg), ("defect", core.gaps.abs().amax((1, 2)))):
            solver[key] = solver[key].index_copy(0, idx, value)
        solver["iterations"] = solver["iterations"].index_add(0, idx, core.iterations)
        diverged = core.status == DIVERGED
        solver["status"] = solver["status"].index_copy(0, idx, torch.where(diverged, DIVERGED, solver["status"][idx]))

    polish_options = dataclasses.replace(opts.ddp, max_iterations=opts.polish_iterations)
    for p in range(opts.max_iterations if any_active else 1):
        running = solver["status"] == RUNNING
        if p > 0 or any_active:  # the single iteration of stage 1 reuses the DDP solve above
            if not running.any():
                break
            ddp_block(running.nonzero().squeeze(1), opts.ddp)
            running = running & (solver["status"] == RUNNING)
        x, u = solver["x"], solver["u"]
        admm_iterations += running.to(torch.int64)

        ready = running.clone()
        mask = running[:, None, None]
        for b in bound:
            sx = b.select(x, u)
            w = b.w if b.block.active else torch.zeros_like(b.w)
            z_new = b.block.project(sx + w)
            z_change = z_new - b.z
            r = _knot_norms(sx - z_new)
            rho = b.effective_rho()[:, None]
            s = _knot_norms(rho * z_change)
            if b.block.active:
                eps = opts.eps_abs * b.knots + opts.eps_rel * torch.maximum(_knot_norms(sx), _knot_norms(z_new))
                ready &= (r <= eps) & (_knot_norms(z_change) <= eps)
                w_new = w + sx - z_new
                if opts.adapt_rho:
                    w_new = _balance(b, r, s, sx, z_new, w_new, rho, running, opts)
                b.w = torch.where(mask, w_new, b.w)
            b.z = torch.where(mask, z_new, b.z)
            previous = primal[b.block.name][-1] if primal[b.block.name] else r
            primal[b.block.name].append(torch.where(running, r, previous))
            previous = dual[b.block.name][-1] if dual[b.block.name] else s
            dual[b.block.name].append(torch.where(running, s, previous))
        if any_active:
            # Residuals are small: solve the DDP block to its tolerance at the final xbar, w (closes the
            # gaps left by the inexact inner solves), then stop if its defect is within tolerance.
            polish = ready & (solver["defect"] > opts.ddp.tol_defect)
            if polish.any():
                ddp_block(polish.nonzero().squeeze(1), polish_options)
                # The polished x moved a little: its residuals are this iteration's (xbar, w unchanged).
                for b in bound:
                    sx = b.select(solver["x"], solver["u"])
                    r = _knot_norms(sx - b.z)
                    primal[b.block.name][-1] = torch.where(polish, r, primal[b.block.name][-1])
                    if b.block.active:
                        eps = opts.eps_abs * b.knots + opts.eps_rel * torch.maximum(_knot_norms(sx), _knot_norms(b.z))
                        ready &= ~polish | (r <= eps)
            done = ready & (solver["defect"] <= opts.ddp.tol_defect) & (solver["status"] == RUNNING)
            solver["status"] = torch.where(done, CONVERGED, solver["status"])
        else:
            solver["status"] = torch.where(solver["status"] == RUNNING, CONVERGED, solver["status"])
        x, u = solver["x"], solver["u"]
        history.append(problem.cost_of(x, u))

    x, u, reg, ddp_iterations, status = (solver[k] for k in ("x", "u", "reg", "iterations", "status"))
    if not any_active:
        # Stage 1: exactly the DDP result, with the projections and residuals of Algorithm 2.
        status = torch.tensor([{"converged": CONVERGED, "max_iterations": MAX_ITERATIONS, "diverged": DIVERGED}[s]
                               for s in stage1.status], device=problem.device)
    status[status == RUNNING] = MAX_ITERATIONS
    x_bar, u_bar = x.clone(), u.clone()
    for b in bound:
        (x_bar if b.block.variable == "x" else u_bar)[..., b.sl] = b.z
    defect = (problem.model.step(x[:, :-1], u, problem.dt[:, None]) - x[:, 1:]).abs().amax((1, 2))
    cost = problem.cost_of(x, u)
    status[~(torch.isfinite(cost) & torch.isfinite(defect))] = DIVERGED
    return TOResult(
        x=x, u=u, cost=cost, status=status_names(status), iterations=ddp_iterations,
        cost_history=torch.stack(history, 0), defect=defect, reg=reg, wall_time=time.perf_counter() - start,
        timings=timings, x_bar=x_bar, u_bar=u_bar,
        residuals={k: torch.stack(v, 0) for k, v in primal.items()},
        dual_residuals={k: torch.stack(v, 0) for k, v in dual.items()},
        duals={b.block.name: b.w for b in bound}, projections={b.block.name: b.z for b in bound},
        rho={b.block.name: b.multiplier for b in bound}, admm_iterations=admm_iterations)
