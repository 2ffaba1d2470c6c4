"""Batched multiple-shooting DDP (Gauss-Newton iLQR) for B problems at once.

Maths. For each problem (the `OCProblem` docstring), the decision variables are all knot states
x_0..x_N (x_0 = x0) and controls u_0..u_{N-1}; the dynamics are constraints with gaps
d_k = f(x_k, u_k) - x_{k+1} (multiple shooting, as Crocoddyl's FDDP: Mastalli et al., "Crocoddyl",
ICRA 2020). One iteration:

1. linearise f at every knot of every problem in one batched call: A_k, B_k;
2. Riccati backward pass (Tassa, Mansard & Todorov, "Control-limited DDP", ICRA 2014; gaps as in
   FDDP) on the Gauss-Newton model of the cost and the linearised dynamics
   dx_{k+1} = A_k dx_k + B_k du_k + d_k, with Levenberg-Marquardt regularisation Q_uu + reg*I:
   du_k = k_k + K_k dx_k;
3. linear rollout of the step (dx, du) (it closes the linearised gaps);
4. line search on the merit phi = J + mu * sum_k ||d_k||_1 over step sizes alpha: all knots of all
   candidates evaluated in one batched call (no sequential nonlinear rollout); a step is accepted
   when the actual merit reduction over the model's predicted reduction exceeds ``accept_ratio``
   (the paper code's expected-reduction test). The predicted reduction is
   pred(alpha) = -(alpha g.d + alpha^2/2 d.H.d) + alpha mu ||d||_1, with g, H the cost gradient and
   (Gauss-Newton) Hessian; mu is raised when needed so that pred > 0 (Nocedal & Wright, eq. 18.36).

The regulariser follows the paper code's schedule (Tassa's): factor 1.6, range [1e-6, 1e10]; on
success dreg = min(dreg/1.6, 1/1.6), reg *= dreg (0 below reg_min); on failure dreg = max(dreg*1.6,
1.6), reg = max(reg*dreg, reg_min); reg > reg_max means "diverged". It starts at reg0 = reg_min =
1e-6, not the paper code's 1 (``reg_init=1.0`` restores it): damped by reg = 1 against torque
weights of 0.005-0.05, the first steps are short and a joint-space reach takes 9 iterations instead
of 5 (Crocoddyl starts at 1e-9 and takes 4-8), with the same converged cost (docs/to.md).

A problem converges when its largest gap is <= ``tol_defect`` and either the model's expected cost
decrease of a full step is <= ``tol_fun`` (absolute, as the paper code's tolFun), or the normalised
gradient mean_k max_i |k_k,i| / (|u_k,i| + 1) is < ``tol_grad`` with reg < 1e-5, or an accepted full
step (alpha = 1) decreased J by less than ``tol_fun`` (the paper code's test, which saves the last
linearisation). Converged problems are removed from the batch (they stop changing); the remaining
ones continue. Shapes: x ``[B, N+1, nx]``, u ``[B, N, nu]``, per-problem scalars ``[B]``.
"""

from __future__ import annotations

import dataclasses
import time

import torch

from ..config import setting, validate
from ..errors import ConfigError
from ..threads import on_library_threads
from .costs import QuadraticCost
from .problem import OCProblem
from .result import CONVERGED, DIVERGED, MAX_ITERATIONS, RUNNING, TOResult, status_names

PAPER_STEP_SIZES = tuple(10.0 ** (-3.0 * i / 10) for i in range(11))  # 1 ... 1e-3, 11 steps


@dataclasses.dataclass(frozen=True)
class DDPOptions:
    """DDP settings; defaults are the paper code's (notes §5.3/§9) except the iteration cap and the
    initial regulariser (module docstring).

    ``line_search_chunks`` splits ``step_sizes`` into rounds: round 1 tries the first step sizes for
    every problem, later rounds only for problems still without an accepted step (the full step is
    accepted most of the time, so evaluating all 11 candidates at once would mostly be wasted).
    ``final_rollout`` re-simulates u sequentially with the last feedback gains, so that x is exactly
    the rollout of u (defect 0) at the price of N sequential steps.
    """

    max_iterations: int = setting("non_negative", default=100)
    tol_fun: float = setting("non_negative", default=1e-5)
    tol_grad: float = setting("non_negative", default=1e-5)
    tol_defect: float = setting("non_negative", default=1e-9)
    reg_init: float = setting("non_negative", default=1e-6)
    reg_factor: float = 1.6
    reg_min: float = setting("positive", default=1e-6)
    reg_max: float = 1e10
    step_sizes: tuple[float, ...] = PAPER_STEP_SIZES
    line_search_chunks: tuple[int, ...] = (1, 10)
    accept_ratio: float = 0.0
    final_rollout: bool = False
    multiplier_merit: bool = False  # mu >= max_k |V_x,k| (exact l1 penalty): without it mu may stay 0 and a step open the gaps

    def __post_init__(self):
        validate(self)
        if not self.step_sizes or any(not 0 < a <= 1 for a in self.step_sizes):
            raise ConfigError(key="step_sizes", expected="a non-empty list of step sizes in (0, 1]", got=self.step_sizes)
        if sum(self.line_search_chunks) < len(self.step_sizes) or min(self.line_search_chunks) < 1:
            raise ConfigError(key="line_search_chunks", expected="positive chunk sizes that cover all step_sizes",
                              got=self.line_search_chunks)
        if self.reg_factor <= 1 or self.reg_max <= self.reg_min:
            raise ConfigError("need reg_factor > 1 and reg_min < reg_max", key="reg_factor/reg_min/reg_max",
                              got=(self.reg_factor, self.reg_min, self.reg_max))


@dataclasses.dataclass
class _Core:
    """The solver's per-problem state (full batch); the iterations work on the running subset."""

    x: torch.Tensor
    u: torch.Tensor
    J: torch.Tensor  # augmented cost
    gaps: torch.Tensor  # [B, N, nx]
    reg: torch.Tensor
    dreg: torch.Tensor
    mu: torch.Tensor  # merit penalty on the gaps
    status: torch.Tensor  # int64 codes
    iterations: torch.Tensor
    gains: torch.Tensor | None = None  # [B, N, nu, nx+1]: (K | k) of the last backward pass


def _homogeneous_dynamics(A, Bm, gaps):
    """[B, N, nx+1, nu+nx+1]: maps (du, dx, 1) to (dx_next, 1), dx_next = A dx + B du + d."""
    b, N, nx, nu = Bm.shape
    F = A.new_zeros(b, N, nx + 1, nu + nx + 1)
    F[..., :nx, :nu] = Bm
    F[..., :nx, nu:nu + nx] = A
    F[..., :nx, -1] = gaps
    F[..., nx, -1] = 1.0
    return F


def _homogeneous_costs(L_base, lx, lu, nu, nx):
    """Stage cost models [B, N, nu+nx+1, nu+nx+1] in (du, dx, 1), and the terminal one [B, nx+1, nx+1]."""
    L = L_base[0].clone()
    L[..., :nu, -1] = lu
    L[..., -1, :nu] = lu
    L[..., nu:nu + nx, -1] = lx[:, :-1]
    L[..., -1, nu:nu + nx] = lx[:, :-1]
    V = L_base[1].clone()
    V[..., :nx, -1] = lx[:, -1]
    V[..., -1, :nx] = lx[:, -1]
    return L, V


def _backward_pass(F, L, V, reg, nu):
    """Riccati recursion in homogeneous coordinates; returns gains (K | k) [B, N, nu, nx+1], ok [B] and
    the largest |V_x,k| over knots 1..N [B] (the gap constraints' multiplier estimates, for the merit).

    With z = (du, dx, 1): Q~_k = L~_k + F~_k^T V~_{k+1} F~_k; (K | k) = -(Q_uu + reg I)^-1 (Q_ux | Q_u);
    V~_k = Q~_xx + (Q_ux - reg K | Q_u - reg k)^T (K | k), Tassa's value update under regularisation.
    """
    N = F.shape[1]
    eye = torch.eye(nu, dtype=F.dtype, device=F.device)
    reg_eye = reg[:, None, None] * eye
    reg3 = reg[:, None, None]
    # Per knot: 2 products, 1 Cholesky, 1 solve, 2 value-update operations and the symmetrisation;
    # the gains' sign and the multiplier estimates are applied to all knots after the loop. With
    # s = (Q_uu + reg I)^-1 (Q_ux | Q_u) and (K | k) = -s: V~ = Q~_xx - (Q_ux - reg s | Q_u - reg s)^T s.
    solutions, infos, values = [], [], []
    nx = V.shape[-1] - 1
    for k in range(N - 1, -1, -1):
        values.append(V)
        Fk = F[:, k]
        Qt = torch.baddbmm(L[:, k], Fk.mT, torch.bmm(V, Fk))
        factor, info = torch.linalg.cholesky_ex(Qt[:, :nu, :nu] + reg_eye)
        infos.append(info)
        rhs = Qt[:, :nu, nu:]
        solution = torch.cholesky_solve(rhs, factor)
        solutions.append(solution)
        V = torch.baddbmm(Qt[:, nu:, nu:], torch.addcmul(rhs, solution, reg3, value=-1).mT, solution, alpha=-1)
        V = 0.5 * (V + V.mT)
    ok = (torch.stack(infos, 0) == 0).all(0)
    multipliers = torch.stack(values, 0)[:, :, :nx, -1].abs().amax((0, 2))
    return -torch.stack(solutions[::-1], 1), ok, multipliers


def _linear_rollout(F, gains):
    """dx [B, N+1, nx], du [B, N, nu] from dx_0 = 0, du_k = K_k dx_k + k_k, dx_{k+1} = A dx + B du + d."""
    b, N, nxh, _ = F.shape
    dxh = F.new_zeros(b, nxh, 1)
    dxh[:, -1] = 1.0
    dxs, dus = [dxh], []
    for k in range(N):
        du = torch.bmm(gains[:, k], dxh)
        dxh = torch.bmm(F[:, k], torch.cat((du, dxh), 1))
        dus.append(du)
        dxs.append(dxh)
    return torch.cat(dxs, -1).mT[..., :-1], torch.cat(dus, -1).mT


def _quad_sum(e, W):
    """sum_k e_k^T W_k e_k for e [B, K, n], W [B, K, n, n] -> [B]."""
    return (torch.einsum("bki,bkij,bkj->bk", e, W, e)).sum(-1)


def _reg_update(reg, dreg, success, failure, opts):
    f = opts.reg_factor
    dreg_ok = torch.clamp(dreg / f, max=1.0 / f)
    reg_ok = reg * dreg_ok * (reg > opts.reg_min)
    dreg_bad = torch.clamp(dreg * f, min=f)
    reg_bad = torch.clamp(reg * dreg_bad, min=opts.reg_min)
    reg = torch.where(success, reg_ok, torch.where(failure, reg_bad, reg))
    dreg = torch.where(success, dreg_ok, torch.where(failure, dreg_bad, dreg))
    return reg, dreg


def take_model(model, index):
    """The model of the problems ``index``: models with per-problem parameters define ``take``."""
    return model.take(index) if index is not None and hasattr(model, "take") else model


def run_ddp(model, cost: QuadraticCost, x0, dt, x, u, opts: DDPOptions, reg=None, timings=None):
    """DDP iterations from (x, u) for the problems of ``cost``; returns the `_Core` state and the history.

    ``x`` ``[B, N+1, nx]`` need not be the rollout of ``u`` (its gaps are closed by the iterations);
    its first knot is replaced by x0. ``dt`` is ``[B]``. ``reg`` warm-starts the regulariser ``[B]``.
    """
    B, N, nu = u.shape
    nx = x.shape[-1]
    timings = {} if timings is None else timings
    dtype, device = x.dtype, x.device

    def clock(name, start):
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - start

    x = x.clone()
    x[:, 0] = x0
    u = u.clone()
    t = time.perf_counter()
    gaps = model.step(x[:, :-1], u, dt[:, None]) - x[:, 1:]
    clock("dynamics", t)
    J = cost.value(x, u)
    reg = torch.full((B,), opts.reg_init, dtype=dtype, device=device) if reg is None else reg.clone()
    state = _Core(x=x, u=u, J=J, gaps=gaps, reg=reg, dreg=torch.ones_like(reg), mu=torch.zeros_like(reg),
                  status=torch.full((B,), RUNNING, dtype=torch.int64, device=device),
                  iterations=torch.zeros(B, dtype=torch.int64, device=device))
    finite = torch.isfinite(J) & torch.isfinite(gaps).flatten(1).all(1)
    state.status[~finite] = DIVERGED
    history = [cost.value(x, u, augmented=False)]

    # Constant cost Hessians, in the homogeneous layout (du, dx, 1).
    Lxx, Luu = cost.hessians(N)
    L_stage = x.new_zeros(B, N, nu + nx + 1, nu + nx + 1)
    L_stage[..., :nu, :nu] = Luu
    L_stage[..., nu:nu + nx, nu:nu + nx] = Lxx[:, :-1]
    V_final = x.new_zeros(B, nx + 1, nx + 1)
    V_final[..., :nx, :nx] = Lxx[:, -1]
    gains_all = x.new_zeros(B, N, nu, nx + 1)
    alphas_all = torch.tensor(opts.step_sizes, dtype=dtype, device=device)
    chunks, start = [], 0
    for size in opts.line_search_chunks:
        if start < len(opts.step_sizes):
            chunks.append(alphas_all[start:start + size])
        start += size

    for _ in range(opts.max_iterations):
        running = state.status == RUNNING
        n_run = int(running.sum())
        if n_run == 0:
            break
        idx = None if n_run == B else running.nonzero().squeeze(1)
        take = (lambda t: t) if idx is None else (lambda t: t[idx])  # noqa: E731
        sub_cost = cost if idx is None else cost.take(idx)
        sub_model = take_model(model, idx)
        xs, us, gs, Js, regs, mus, dts = (take(t) for t in (state.x, state.u, state.gaps, state.J, state.reg, state.mu, dt))

        t = time.perf_counter()
        A, Bm = sub_model.linearize(xs[:, :-1], us, dts[:, None])
        clock("linearize", t)
        t = time.perf_counter()
        lx, lu = sub_cost.gradients(xs, us)
        F = _homogeneous_dynamics(A, Bm, gs)
        L, V = _homogeneous_costs((take(L_stage), take(V_final)), lx, lu, nu, nx)
        gains, ok, lam = _backward_pass(F, L, V, regs, nu)
        clock("backward", t)
        t = time.perf_counter()
        dx, du = _linear_rollout(F, gains)
        g_dot = (lx * dx).sum((1, 2)) + (lu * du).sum((1, 2))
        d_H_d = _quad_sum(dx, take(Lxx)) + _quad_sum(du, take(Luu))
        gap_l1 = gs.abs().sum((1, 2))
        defect = gs.abs().amax((1, 2))
        expected = -(g_dot + 0.5 * d_H_d)
        grad_norm = (gains[..., -1].abs() / (us.abs() + 1)).amax(-1).mean(-1)
        small = (expected <= opts.tol_fun) | ((grad_norm < opts.tol_grad) & (regs < 1e-5))
        converged = ok & (defect <= opts.tol_defect) & small
        trying = ok & ~converged
        gap_floor = 1e-12 * (1 + N)
        needed = (g_dot + 0.5 * d_H_d) / (0.5 * gap_l1.clamp_min(gap_floor))
        mus = torch.where(gap_l1 > gap_floor, torch.maximum(mus, torch.maximum(needed, lam) if opts.multiplier_merit else needed), mus)
        clock("rollout", t)

        # Line search: rounds of step sizes, each round for the problems still without a step.
        t = time.perf_counter()
        merit0 = Js + mus * gap_l1
        alpha = torch.zeros_like(Js)
        new_x, new_u, new_J, new_gaps = xs.clone(), us.clone(), Js.clone(), gs.clone()
        for alphas in chunks:
            pending = trying & (alpha == 0)
            n_pending = int(pending.sum())
            if n_pending == 0:
                break
            p = None if n_pending == len(Js) else pending.nonzero().squeeze(1)
            pick = (lambda t: t) if p is None else (lambda t: t[p])  # noqa: E731
            a = alphas[None, :, None, None]
            cand_x = pick(xs)[:, None] + a * pick(dx)[:, None]
            cand_u = pick(us)[:, None] + a * pick(du)[:, None]
            cand_gaps = take_model(sub_model, p).step(cand_x[:, :, :-1], cand_u, pick(dts)[:, None, None]) - cand_x[:, :, 1:]
            cand_J = (sub_cost if p is None else sub_cost.take(p)).value(cand_x, cand_u)
            mu_p = pick(mus)[:, None]
            merit = cand_J + mu_p * cand_gaps.abs().sum((-1, -2))
            a1 = alphas[None]
            pred = -(a1 * pick(g_dot)[:, None] + 0.5 * a1 ** 2 * pick(d_H_d)[:, None]) + a1 * mu_p * pick(gap_l1)[:, None]
            actual = pick(merit0)[:, None] - merit
            accept = torch.isfinite(merit) & (pred > 0) & (actual > opts.accept_ratio * pred)
            any_accept = accept.any(1)
            first = accept.to(torch.int8).argmax(1)
            rows = torch.arange(len(first), device=device)
            chosen = any_accept if p is None else torch.zeros_like(pending).index_copy(0, p, any_accept)
            sel = chosen.nonzero().squeeze(1)
            if len(sel):
                src = any_accept.nonzero().squeeze(1)
                new_x[sel] = cand_x[rows[src], first[src]]
                new_u[sel] = cand_u[rows[src], first[src]]
                new_J[sel] = cand_J[rows[src], first[src]]
                new_gaps[sel] = cand_gaps[rows[src], first[src]]
                alpha[sel] = alphas[first[src]]
        clock("line_search", t)

        success = alpha > 0
        failure = ~success & ~converged
        regs, dregs = _reg_update(regs, take(state.dreg), success, failure, opts)
        # The paper code's test after a step: a full step from a gap-free point that changed J by
        # less than tol_fun and left no gaps needs no further backward pass to be called converged.
        settled = ((alpha == 1) & (defect <= opts.tol_defect) & ((Js - new_J).abs() < opts.tol_fun)
                   & (new_gaps.abs().amax((1, 2)) <= opts.tol_defect))
        converged = converged | settled
        status = torch.where(converged, CONVERGED, RUNNING)
        status = torch.where(regs > opts.reg_max, DIVERGED, status)
        put = (lambda dst, src: dst.copy_(src)) if idx is None else (lambda dst, src: dst.index_copy_(0, idx, src))  # noqa: E731
        for dst, src in ((state.x, new_x), (state.u, new_u), (state.J, new_J), (state.gaps, new_gaps),
                         (state.reg, regs), (state.dreg, dregs), (state.mu, mus), (state.status, status),
                         (gains_all, gains)):
            put(dst, src)
        state.iterations += running.to(torch.int64)
        history.append(cost.value(state.x, state.u, augmented=False))

    state.status[state.status == RUNNING] = MAX_ITERATIONS
    state.gains = gains_all
    return state, torch.stack(history, 0)


def _rollout_with_feedback(model, x_ref, u_ref, gains, x0, dt):
    """Sequential rollout of u_k = u_ref,k + K_k (x_k - x_ref,k) from x0: x exactly consistent with u."""
    N = u_ref.shape[1]
    xs, us = [x0], []
    x = x0
    for k in range(N):
        u = u_ref[:, k] + (gains[:, k, :, :-1] @ (x - x_ref[:, k])[..., None])[..., 0]
        x = model.step(x, u, dt)
        xs.append(x)
        us.append(u)
    return torch.stack(xs, 1), torch.stack(us, 1)


def initial_guess(problem: OCProblem, x_init=None, u_init=None, warm_start: TOResult | None = None):
    """(x, u) to start from: explicit tensors, else a previous result, else the default.

    The default is the quasi-static control at x0 (gravity and bias compensation, the paper code's
    warm start) at every knot, and x0 at every knot (no rollout needed: the gaps are closed by DDP).
    """
    if warm_start is not None:
        x_init = warm_start.x if x_init is None else x_init
        u_init = warm_start.u if u_init is None else u_init
    if u_init is None:
        u_init = problem.model.quasi_static_control(problem.x0)[:, None].expand(problem.B, problem.N, problem.nu)
    u = problem.check_trajectory(u_init, "u_init", problem.N, problem.nu)
    if x_init is None:
        x_init = problem.x0[:, None].expand(problem.B, problem.N + 1, problem.nx)
    x = problem.check_trajectory(x_init, "x_init", problem.N + 1, problem.nx)
    return x, u


def finish_result(problem: OCProblem, model, core: _Core, history, opts: DDPOptions, start: float, timings) -> TOResult:
    """Assemble a `TOResult` from a `_Core`, applying the optional final feedback rollout."""
    x, u = core.x, core.u
    if opts.final_rollout:
        t = time.perf_counter()
        x, u = _rollout_with_feedback(model, x, u, core.gains, problem.x0, problem.dt)
        timings["final_rollout"] = time.perf_counter() - t
    defect = (model.step(x[:, :-1], u, problem.dt[:, None]) - x[:, 1:]).abs().amax((1, 2))
    cost = problem.cost_of(x, u)
    status = core.status.clone()
    status[~(torch.isfinite(cost) & torch.isfinite(defect))] = DIVERGED
    return TOResult(x=x, u=u, cost=cost, status=status_names(status), iterations=core.iterations,
                    cost_history=history, defect=defect, reg=core.reg, wall_time=time.perf_counter() - start,
                    timings=timings)


@on_library_threads
def solve_ddp(problem: OCProblem, options: DDPOptions | None = None, *, x_init=None, u_init=None,
              warm_start: TOResult | None = None, reg_init=None) -> TOResult:
    """Solve the B problems of ``problem`` (J of its docstring, no constraint sets) by batched DDP.

    The algorithm is the module docstring's (multiple-shooting Gauss-Newton DDP with Levenberg-
    Marquardt regularisation and a batched line search); paper: SyDeBO §IV, Algorithm 2 with rho = 0
    (stage 1). Warm starts: ``x_init [B, N+1, nx]``, ``u_init [B, N, nu]`` or a previous result
    (``warm_start``), ``reg_init`` (float or ``[B]``). Returns a `TOResult`; never prints or raises on
    numerical failure (such problems get status "diverged").
    """
    opts = options or DDPOptions()
    start = time.perf_counter()
    x, u = initial_guess(problem, x_init, u_init, warm_start)
    reg = None
    if reg_init is not None:
        reg = torch.as_tensor(reg_init, dtype=problem.dtype, device=problem.device).expand(problem.B).clone()
    timings: dict[str, float] = {}
    core, history = run_ddp(problem.model, problem.cost, problem.x0, problem.dt, x, u, opts, reg, timings)
    return finish_result(problem, problem.model, core, history, opts, start, timings)
