"""Collision avoidance in DDP-ADMM: every active robot-sphere/obstacle pair keeps its required distance.

Constraint (on the joint positions q_k of every knot k = 0..N, the state component "q"):

    d_p(q_k) >= m_p,k   for every active pair p

with d_p the exact signed sphere-box distance of `sydebo.collision` (the robot's URDF spheres, the sphere
covers of the gripper's boxes and of a held box, against the scene's oriented boxes) and m_p,k the pair's
required distance (`CollisionConstraint`). The set is not convex, and DDP-ADMM with its projection as a
block does not converge on the planner's pieces (the residuals oscillate; docs/collision.md). So
`solve_admm_avoiding` solves it by sequential convex programming: the constraint is linearised at a
trajectory s (first the warm start),

    C_s = { q : d_p(s_k) + J_p(s_k) (q_k - s_k) >= m_p,k  for the pairs within ``CANDIDATE_BAND`` of their bound at s_k },

(of each robot part and obstacle only the pair deepest inside its bound at s_k; a row asks for no more
than a ``MAX_STEP`` move along its gradient, the trust region of the linearisation), a polyhedron per knot and a convex ADMM block (`LinearisedCollision`) beside the joint, velocity and torque
boxes; DDP-ADMM solves the problem with it (`sydebo.to.admm`, warm-started from the previous solution), and
the solution, checked with the exact distances, becomes the next s, until every pair keeps its bound within
``tolerance`` or ``linearisations`` are spent. The projection onto C_s, argmin_y 1/2 ||y - v||^2, is a small
QP per knot with at most ``candidates`` rows, solved exactly by a batched active-set method on its dual
(y = v + J_A^T lambda_A, J_A J_A^T lambda_A = b_A - J_A v, lambda >= 0).

Shapes: q ``[B, K, n]`` (K = N + 1 knots); the obstacles' centres ``[O, 3]`` or ``[K, O, 3]`` (moving
boxes), the active mask and the required distances ``[P]`` or ``[K, P]``. Build a constraint for a piece
with `collision_constraint` (pair selection and the per-pair required distances).
"""

from __future__ import annotations

import dataclasses
import time

import torch

from ..collision import CollisionError, CollisionModel, CollisionPairs, ObstacleSet, signed_distances
from .admm import ADMMOptions, solve_admm
from .blocks import RHO_POSITION, ProjectionBlock
from .problem import OCProblem
from .result import TOResult

# The default clearance every active pair keeps (m).
DEFAULT_MARGIN = 0.005
# Pairs farther than this beyond their required distance at every knot of the warm start are not in the
# constraint (m): a refinement moves a piece by centimetres; the refined piece is checked with every pair.
DEFAULT_REACH = 0.15
# Rows of each knot's QP: the pairs closest to violation (7 joints: at most 7 independent active rows).
CANDIDATES = 12
# A row within this of its bound (m) at the linearisation point enters the QP.
CANDIDATE_BAND = 0.02
# Rows whose distance changes by less than this per radian of joint motion (m/rad) are left out: q cannot
# move them (a sphere near the base's axis).
MIN_GRADIENT = 1e-2
# The trust region of a linearisation (rad): a row asks for no more distance than moving this far along its
# gradient gives; a deeper pair comes out over several linearisations.
MAX_STEP = 0.1
# How far (m) a solution may stay inside a bound: the linearisation's error after the last solve.
TOLERANCE = 2e-4
# Solves on re-linearised sets before giving up (the clutter and obstacle scenes need 1 to 3).
LINEARISATIONS = 5


@dataclasses.dataclass(frozen=True)
class CollisionConstraint:
    """d_p(q_k) >= required_p,k for the ``pairs`` of ``model`` against ``obstacles`` (module docstring).

    ``required`` (m) is ``[P]`` or ``[K, P]``; it may be negative (a pair already in contact at the piece's
    ends keeps no less than it has there: `collision_constraint`). ``rho``: the ADMM penalty of its block.
    ``selected``: [P'] bool over the pairs it was chosen from (`collision_constraint`), None when given."""

    model: CollisionModel
    obstacles: ObstacleSet
    pairs: CollisionPairs
    required: torch.Tensor
    rho: float = RHO_POSITION
    name: str = "collision"
    candidates: int = CANDIDATES
    selected: torch.Tensor | None = None

    def __post_init__(self):
        required = torch.as_tensor(self.required)
        if required.shape[-1:] != (len(self.pairs.part),) or not torch.isfinite(required).all():
            raise CollisionError(f"{self.name}: required distances must be finite, [..., {len(self.pairs.part)}]")
        if not self.rho > 0:
            raise CollisionError(f"{self.name}: rho must be > 0, got {self.rho}")

    def distances(self, q: torch.Tensor, jacobian: bool = False):
        """Signed distances ``[..., P]`` (m) at q ``[..., n]`` (and their Jacobians ``[..., P, n]``)."""
        return signed_distances(self.model, self.obstacles, self.pairs, q, jacobian=jacobian)

    def violation(self, q: torch.Tensor) -> torch.Tensor:
        """How far (m) each knot's worst pair is inside its required distance, ``[...]`` (<= 0: clear)."""
        if not self.pairs.part:
            return torch.zeros(q.shape[:-1], dtype=q.dtype, device=q.device)
        return (self.required.to(q) - self.distances(q)).amax(-1)

    def _deepest_of_group(self, gap: torch.Tensor) -> torch.Tensor:
        """[..., P] bool: per knot, the one pair of each (part, obstacle) that is deepest inside its bound. The
        spheres of one part on either side of a thin obstacle would ask the linearisation to move the part both
        ways (an empty polyhedron); the deepest one says which way it comes out."""
        parts = {part: i for i, part in enumerate(dict.fromkeys(self.pairs.part))}
        group = torch.tensor([parts[part] for part in self.pairs.part], device=gap.device) * len(self.obstacles.names) \
            + self.pairs.obstacle.to(gap.device)
        deepest = torch.full((*gap.shape[:-1], int(group.max()) + 1), -torch.inf, dtype=gap.dtype, device=gap.device)
        deepest = deepest.scatter_reduce(-1, group.expand_as(gap), gap, "amax")
        first = torch.arange(gap.shape[-1], device=gap.device).expand_as(gap)
        winner = torch.full_like(deepest, gap.shape[-1], dtype=torch.long).scatter_reduce(
            -1, group.expand_as(gap), torch.where(gap == deepest.gather(-1, group.expand_as(gap)), first, gap.shape[-1]), "amin")
        return winner.gather(-1, group.expand_as(gap)) == first

    def linearised(self, s: torch.Tensor) -> "LinearisedCollision":
        """The block of C_s, the constraint linearised at s ``[B, K, n]`` (module docstring)."""
        if not self.pairs.part:
            return LinearisedCollision(self.name, "x", "q", self.rho)
        distance, jacobian = self.distances(s, jacobian=True)
        gap = self.required.to(s) - distance  # > 0: inside the bound
        gap = torch.where(torch.isfinite(gap), gap, -torch.inf)  # inactive pairs
        gap = torch.where(self._deepest_of_group(gap), gap, -torch.inf)
        count = min(self.candidates, gap.shape[-1])
        gap_rows, index = gap.topk(count, dim=-1)  # [B, K, C]
        rows_jacobian = torch.gather(jacobian, -2, index[..., None].expand(*index.shape, jacobian.shape[-1]))
        rows = (gap_rows > -CANDIDATE_BAND) & (rows_jacobian.norm(dim=-1) > MIN_GRADIENT)
        # J (q - s) >= gap  <=>  J q >= gap + J s, each row asking for no more than a MAX_STEP move
        reachable = torch.minimum(gap_rows, MAX_STEP * rows_jacobian.norm(dim=-1))
        bound = torch.where(rows, reachable + (rows_jacobian * s[..., None, :]).sum(-1), 0.0)
        return LinearisedCollision(self.name, "x", "q", self.rho, torch.where(rows[..., None], rows_jacobian, 0.0),
                                   bound, rows)


@dataclasses.dataclass(frozen=True)
class LinearisedCollision(ProjectionBlock):
    """The convex block {q_k : A_k q_k >= b_k} per knot: ``rows`` [B, K, C] bool, ``A`` [B, K, C, n], ``b``
    [B, K, C] (None: no rows, every q is inside). Its projection is the module docstring's QP."""

    A: torch.Tensor | None = None
    b: torch.Tensor | None = None
    rows: torch.Tensor | None = None

    def project(self, z: torch.Tensor) -> torch.Tensor:
        if self.rows is None or not bool(self.rows.any()):
            return z
        return _polyhedron_projection(z, self.A, self.b, self.rows)

    def check_inside(self, z, what, tol=1e-9):
        """No-op: its rows are per knot, and `collision_constraint` requires of every pair no more than it has
        at the piece's first and last knots, so the start and the goal meet the constraint by construction."""

    def proximal_knots(self, w: torch.Tensor) -> torch.Tensor:
        """The knots whose dual is not 0: where the projection has moved the iterate. Elsewhere the set does
        not bind and the proximal term would only damp the DDP block (rho/2 ||x - x_prev||^2)."""
        return (w != 0).any(-1, keepdim=True)


def _polyhedron_projection(z, A, b, rows, iterations: int = 10) -> torch.Tensor:
    """argmin_y ||y - z|| s.t. A y >= b on ``rows``, per knot (z [B, K, n]), by an active-set method on the
    dual: y = z + A_S^T lambda_S with A_S A_S^T lambda_S = b_S - A_S z on the active set S, rows with
    lambda < 0 leaving it and rows y violates entering it."""
    count = rows.shape[-1]
    slack = b - (A * z[..., None, :]).sum(-1)  # > 0: row violated at z
    gram = A @ A.mT
    eye = torch.eye(count, dtype=z.dtype, device=z.device)
    scale = gram.diagonal(dim1=-2, dim2=-1).amax(-1, keepdim=True).clamp_min(1e-12)[..., None]
    active = rows & (slack > 0)
    y = z
    for _ in range(iterations):
        both = active[..., :, None] & active[..., None, :]
        system = torch.where(both, gram, 0.0) + eye * torch.where(active, 1e-6, 1.0)[..., None, :] * scale
        multiplier = torch.linalg.solve(system, torch.where(active, slack, 0.0)[..., None])[..., 0]
        multiplier = torch.where(active, multiplier, 0.0)
        negative = active & (multiplier < 0)
        y = z + (multiplier.clamp_min(0.0)[..., None] * A).sum(-2)
        violated = rows & ~active & ((A * y[..., None, :]).sum(-1) < b - 1e-12)
        if not bool((negative | violated).any()):
            break
        active = (active & ~negative) | violated
    return y


def required_distances(distance_start: torch.Tensor, distance_end: torch.Tensor, margin: float) -> torch.Tensor:
    """Each pair's required distance over a piece ``[P]``: the ``margin``, or less where the piece's first or
    last knot has less (a contact the action makes or breaks: a lift-off, a set-down, a grasp)."""
    return torch.minimum(torch.full_like(distance_start, margin), torch.minimum(distance_start, distance_end))


def collision_constraint(model: CollisionModel, obstacles: ObstacleSet, pairs: CollisionPairs, q: torch.Tensor,
                         margin: float = DEFAULT_MARGIN, reach: float = DEFAULT_REACH, rho: float = RHO_POSITION,
                         keep: torch.Tensor | None = None) -> CollisionConstraint:
    """The collision constraint of one piece whose warm start is q ``[K, n]``: the active ``pairs`` that
    come within ``reach`` of their required distance at some knot (or are in ``keep``, [P] bool: pairs a
    previous solve found too close), each required to keep ``margin`` (m, >= 0), or what it has at the
    first or the last knot if that is less (`required_distances`)."""
    if not margin >= 0:
        raise CollisionError(f"the collision margin must be >= 0 m, got {margin}")
    if not reach >= 0:
        raise CollisionError(f"the collision reach must be >= 0 m, got {reach}")
    distance = signed_distances(model, obstacles, pairs, q)  # [K, P]
    required = required_distances(distance[0], distance[-1], margin)
    selected = torch.isfinite(distance).all(0) & ((distance - required).amin(0) < reach)
    if keep is not None:
        selected |= keep
    chosen = selected.nonzero().squeeze(1)
    active = pairs.active[..., chosen] if pairs.active.ndim else pairs.active
    subset = CollisionPairs(pairs.sphere[chosen], pairs.obstacle[chosen], tuple(pairs.part[i] for i in chosen.tolist()),
                            tuple(pairs.obstacle_name[i] for i in chosen.tolist()), active)
    return CollisionConstraint(model, obstacles, subset, required[chosen], rho, selected=selected)


def solve_admm_avoiding(problem: OCProblem, blocks: list[ProjectionBlock], constraint: CollisionConstraint,
                        options: ADMMOptions | None = None, *, x_init: torch.Tensor, u_init: torch.Tensor,
                        linearisations: int = LINEARISATIONS, tolerance: float = TOLERANCE,
                        solver=solve_admm) -> TOResult:
    """DDP-ADMM of ``problem`` under ``blocks`` and the collision ``constraint`` by sequential convex
    programming (module docstring), from the warm start (x_init ``[B, N+1, nx]``, u_init ``[B, N, nu]``).
    ``solver``: the DDP-ADMM entry point (`solve_admm`, or the contact modes' `solve_contact`).

    Returns the last solve's `TOResult` with ``iterations``, ``admm_iterations``, the residual and cost
    histories and ``wall_time`` over all solves, ``timings["linearisations"]`` (how many sets were solved)
    and status "max_iterations" for a converged solve that still leaves a pair inside its bound by more
    than ``tolerance`` after ``linearisations`` sets."""
    start = time.perf_counter()
    sl = problem.layout_slice("x", "q")
    x, u, runs = x_init, u_init, []
    for _ in range(linearisations):
        result = solver(problem, [*blocks, constraint.linearised(x[..., sl])], options, x_init=x, u_init=u)
        runs.append(result)
        clear = constraint.violation(result.x[..., sl]).amax(-1) <= tolerance
        if any(status == "diverged" for status in result.status) or bool(clear.all()):
            break
        x, u = result.x, result.u
    last = runs[-1]
    status = tuple("max_iterations" if s == "converged" and not bool(ok) else s for s, ok in zip(last.status, clear))
    return dataclasses.replace(
        last, status=status, iterations=sum(r.iterations for r in runs),
        admm_iterations=sum(r.admm_iterations for r in runs),
        cost_history=torch.cat([runs[0].cost_history] + [r.cost_history[1:] for r in runs[1:]]),
        residuals={k: torch.cat([r.residuals[k] for r in runs]) for k in last.residuals},
        dual_residuals={k: torch.cat([r.dual_residuals[k] for r in runs]) for k in last.dual_residuals},
        wall_time=time.perf_counter() - start, timings={**last.timings, "linearisations": len(runs)})
