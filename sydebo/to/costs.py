"""Quadratic trajectory costs, with the ADMM proximal terms as an optional extra.

    J(x, u) = sum_{k=0}^{N-1} [ 1/2 ||x_k - x_g||^2_Q + 1/2 ||u_k - u_ref,k||^2_R ] + 1/2 ||x_N - x_g||^2_Qf
    J_aug   = J + sum_{k=0}^{N} 1/2 ||x_k - xt_k||^2_diag(wx_k) + sum_{k=0}^{N-1} 1/2 ||u_k - ut_k||^2_diag(wu_k)

The proximal part is what DDP-ADMM adds (rho/2 ||x - xbar + w||^2, i.e. wx = rho, xt = xbar - w).
Both are quadratic, so the Hessians are constant and only the gradients change between iterations.
"""

from __future__ import annotations

import dataclasses

import torch


def _quadratic_form(e: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """1/2 e^T W e for e ``[B, ..., n]`` and one matrix per problem W ``[B, n, n]`` -> ``[B, ...]``."""
    flat = e.reshape(e.shape[0], -1, e.shape[-1])
    return 0.5 * (torch.bmm(flat, W) * flat).sum(-1).reshape(e.shape[:-1])


@dataclasses.dataclass(frozen=True)
class Proximal:
    """Diagonal proximal terms: weights ``wx [B, N+1 or 1, nx]``, ``wu [B, N or 1, nu]`` and targets."""

    wx: torch.Tensor
    x_target: torch.Tensor  # [B, N+1, nx]
    wu: torch.Tensor
    u_target: torch.Tensor  # [B, N, nu]


@dataclasses.dataclass(frozen=True)
class QuadraticCost:
    """J (module docstring) for B problems; ``proximal`` adds the ADMM terms (J_aug)."""

    Q: torch.Tensor  # [B, nx, nx]
    R: torch.Tensor  # [B, nu, nu]
    Qf: torch.Tensor  # [B, nx, nx]
    x_goal: torch.Tensor  # [B, nx]
    u_ref: torch.Tensor  # [B, N, nu]
    proximal: Proximal | None = None

    def with_proximal(self, proximal: Proximal | None) -> "QuadraticCost":
        return dataclasses.replace(self, proximal=proximal)

    def take(self, index: torch.Tensor) -> "QuadraticCost":
        """The cost of the problems ``index`` only."""
        prox = self.proximal
        if prox is not None:
            prox = Proximal(*(t[index] for t in dataclasses.astuple(prox)))
        return QuadraticCost(self.Q[index], self.R[index], self.Qf[index], self.x_goal[index], self.u_ref[index], prox)

    def value(self, x: torch.Tensor, u: torch.Tensor, augmented: bool = True) -> torch.Tensor:
        """Cost of x ``[B, ..., N+1, nx]``, u ``[B, ..., N, nu]`` (extra dims, e.g. line-search steps) -> ``[B, ...]``."""
        extra = x.ndim - 3
        goal = self.x_goal.reshape(x.shape[0], *([1] * (extra + 1)), x.shape[-1])
        ex = x - goal
        eu = u - self.u_ref.reshape(u.shape[0], *([1] * extra), *self.u_ref.shape[1:])
        total = (_quadratic_form(ex[..., :-1, :], self.Q).sum(-1) + _quadratic_form(eu, self.R).sum(-1)
                 + _quadratic_form(ex[..., -1, :], self.Qf))
        if augmented and self.proximal is not None:
            p = self.proximal
            lift = lambda t: t.reshape(t.shape[0], *([1] * extra), *t.shape[1:])  # noqa: E731
            total = total + 0.5 * (lift(p.wx) * (x - lift(p.x_target)).square()).sum((-1, -2))
            total = total + 0.5 * (lift(p.wu) * (u - lift(p.u_target)).square()).sum((-1, -2))
        return total

    def gradients(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """dJ_aug/dx ``[B, N+1, nx]`` and dJ_aug/du ``[B, N, nu]`` (weights are symmetric)."""
        ex = x - self.x_goal[:, None]
        lx = torch.cat([ex[:, :-1] @ self.Q, ex[:, -1:] @ self.Qf], 1)
        lu = (u - self.u_ref) @ self.R
        if self.proximal is not None:
            p = self.proximal
            lx = lx + p.wx * (x - p.x_target)
            lu = lu + p.wu * (u - p.u_target)
        return lx, lu

    def hessians(self, N: int) -> tuple[torch.Tensor, torch.Tensor]:
        """d2J_aug/dx2 ``[B, N+1, nx, nx]`` and d2J_aug/du2 ``[B, N, nu, nu]``."""
        Lxx = torch.cat([self.Q[:, None].expand(-1, N, -1, -1), self.Qf[:, None]], 1)
        Luu = self.R[:, None].expand(-1, N, -1, -1)
        if self.proximal is not None:
            p = self.proximal
            Lxx = Lxx + torch.diag_embed(p.wx)
            Luu = Luu + torch.diag_embed(p.wu)
        return Lxx, Luu
