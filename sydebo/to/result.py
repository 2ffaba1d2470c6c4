"""What the trajectory optimisers return: `TOResult` and the per-problem status codes."""

from __future__ import annotations

import dataclasses

import torch

# Per-problem status codes used inside the solvers; `TOResult.status` holds their names.
RUNNING, CONVERGED, MAX_ITERATIONS, DIVERGED = 0, 1, 2, 3
STATUS_NAMES = {CONVERGED: "converged", MAX_ITERATIONS: "max_iterations", DIVERGED: "diverged"}


def status_names(codes: torch.Tensor) -> tuple[str, ...]:
    """Status code tensor [B] -> names; a problem still RUNNING when a solver stops ran out of iterations."""
    return tuple(STATUS_NAMES.get(int(c), "max_iterations") for c in codes.tolist())


@dataclasses.dataclass
class TOResult:
    """A batch of B optimised trajectories with N knots (layout ``[B, N, n]`` everywhere).

    ``x``/``u`` are the dynamics-consistent trajectory: ``x[:, 0] = x0`` and
    ``x[:, k+1] = f(x[:, k], u[:, k])`` up to ``defect`` (the largest |gap| per problem).
    ADMM results also carry the projected trajectory ``x_bar``/``u_bar`` (inside every block's set;
    components without a block are copies of ``x``/``u``), the scaled duals and penalties per block
    (to warm-start another ADMM run), and per-block residual histories ``[iterations, B]``:
    ``residuals[name][p, b] = sum_k ||S x_k - xbar_k||_2`` (primal, accumulated over knots) and
    ``dual_residuals[name][p, b] = sum_k ||rho * (xbar_k^p - xbar_k^(p-1))||_2``.

    ``cost`` is the problem's J (the `OCProblem` docstring) of ``(x, u)``, never an augmented cost.
    ``cost_history[i, b]`` is J after iteration i (row 0: the initial guess); finished problems repeat
    their last value. ``iterations`` counts DDP iterations (for ADMM: the sum over all inner DDP runs,
    and ``admm_iterations`` the outer ones). ``reg`` is the final Levenberg-Marquardt regulariser,
    usable as a warm start. ``timings`` splits ``wall_time`` (seconds) by phase.
    """

    x: torch.Tensor  # [B, N+1, nx]
    u: torch.Tensor  # [B, N, nu]
    cost: torch.Tensor  # [B]
    status: tuple[str, ...]  # per problem: "converged", "max_iterations" or "diverged"
    iterations: torch.Tensor  # [B] int64
    cost_history: torch.Tensor  # [iterations + 1, B]
    defect: torch.Tensor  # [B] max_k |f(x_k, u_k) - x_{k+1}|_inf
    reg: torch.Tensor  # [B]
    wall_time: float
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    x_bar: torch.Tensor | None = None
    u_bar: torch.Tensor | None = None
    residuals: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    dual_residuals: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)
    duals: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # name -> [B, K, k]
    projections: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # name -> [B, K, k]
    rho: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # name -> [B] multiplier
    admm_iterations: torch.Tensor | None = None  # [B]

    @property
    def converged(self) -> torch.Tensor:
        """[B] bool: which problems converged."""
        return torch.tensor([s == "converged" for s in self.status], device=self.cost.device)

    def normalized_residuals(self) -> dict[str, torch.Tensor]:
        """Per block, the primal residual history divided by its first-iteration value, ``[iterations, B]``.

        This is the paper's Fig. 9 quantity ("normalised accumulated residual"): the residual
        ``sum_k ||S x_k - xbar_k||`` after ADMM iteration p over the same sum after iteration 1 (the
        first ADMM iteration, which starts from the unconstrained stage-1 solution). A block that
        was never violated (first residual 0) is inactive; its entries are 0.
        """
        out = {}
        for name, history in self.residuals.items():
            first = history[:1]
            out[name] = torch.where(first > 0, history / first.clamp_min(torch.finfo(history.dtype).tiny), 0.0)
        return out
