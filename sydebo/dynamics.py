"""Batched rigid-body dynamics in PyTorch: RNEA, CRBA, forward dynamics, RK4 and its Jacobians.

All functions take tensors with any leading batch dimensions ``[...]`` and the robot's dtype and
device (float32/float64, CPU/CUDA); the state is ``x = (q, qd)`` ``[..., 2n]`` and the control
``u = tau`` ``[..., n]``. The rigid-body model is the URDF's (no joint damping or friction, as in
Pinocchio): ``M(q) qdd + b(q, qd) = tau`` with ``b`` the Coriolis, centrifugal and gravity torques.

Algorithms (Featherstone, *Rigid Body Dynamics Algorithms*, 2008):

* ``rnea`` -- recursive Newton-Euler inverse dynamics;
* ``mass_matrix`` -- composite rigid-body algorithm;
* ``forward_dynamics`` -- the articulated-body algorithm, in place on reused buffers, when no
  autograd graph is recorded; otherwise ``qdd = M^-1 (tau - b)`` by CRBA and a Cholesky
  factorisation: LAPACK's for small batches, written as vector operations over the batch for large
  ones (where LAPACK's per-matrix calls cost more than the whole vectorised solve at n = 7);
* ``forward_dynamics_derivatives`` / ``rnea_derivatives`` -- analytic partial derivatives in world
  coordinates (the subtree-sum form of Carpentier & Mansard, "Analytical derivatives of rigid body
  dynamics algorithms", RSS 2018, derived for this layout in "Derivatives in world coordinates"
  below), evaluated with the mass matrix and qdd of the same pass, then
  ``d qdd/d(q, qd) = -M^-1 d rnea/d(q, qd)`` and ``d qdd/d tau = M^-1``;
* ``rk4_step`` / ``rk4_jacobians`` -- explicit RK4 with zero-order-hold control, and its exact
  Jacobians by the chain rule through the four stages (``stages="exact"``), or the cheaper
  linearisation that evaluates the derivatives once, at the knot (``stages="first"``);
* ``euler_step`` / ``euler_jacobians`` -- semi-implicit Euler (``qd' = qd + dt qdd``,
  ``q' = q + dt qd'``), Crocoddyl's Euler scheme.

The derivative method was chosen by measurement (docs/dynamics.md; B = 64 knots, 2-core CPU, one
thread): exact analytic RK4 Jacobians 182 us per knot, central differences folded into the batch
222 us, ``vmap(jacrev(rk4_step))`` 2210 us, ``vmap(jacfwd(rk4_step))`` 3469 us; the analytic ones
are also exact to round-off. The dynamics (``rnea``, ``mass_matrix``, ``forward_dynamics``, the steps)
are differentiable by autograd and ``torch.func`` (no in-place updates of autograd inputs; the
in-place ABA runs only where nothing is recorded); the derivative functions work in place on their
own buffers and are not meant to be differentiated again.
"""

from __future__ import annotations

import dataclasses
import threading

import torch
from torch.autograd import forward_ad

from .errors import SydeboError
from .robot import RobotModel
from .spatial import (ABAConstants, aba_constants, constants, cross_force, joint_force_transform, joint_transform,
                      rotate_parameters_z)


class DynamicsInputError(SydeboError):
    """An input to a dynamics function has the wrong shape, dtype or device."""


def check_vector(robot: RobotModel, name: str, value, size: int) -> torch.Tensor:
    """Validate a [..., size] tensor against the robot's dtype/device (floats and lists are accepted)."""
    if not isinstance(value, torch.Tensor):
        value = torch.as_tensor(value, dtype=robot.dtype, device=robot.device)
    if value.ndim == 0 or value.shape[-1] != size:
        raise DynamicsInputError(f"{name} must have shape [..., {size}], got {list(value.shape)}")
    if value.dtype != robot.dtype:
        raise DynamicsInputError(
            f"{name} has dtype {value.dtype} but the robot is {robot.dtype}; use robot.to(dtype=...) or cast {name}"
        )
    if value.device != robot.device:
        raise DynamicsInputError(f"{name} is on {value.device} but the robot is on {robot.device}")
    return value


def _columns(robot: RobotModel, **vectors) -> tuple[torch.Size, list[torch.Tensor]]:
    """Check [..., n] inputs, broadcast them, and return them batch-last as [n, M]."""
    checked = [check_vector(robot, name, value, robot.nq) for name, value in vectors.items()]
    batch = torch.broadcast_shapes(*(v.shape[:-1] for v in checked))
    # Contiguous rows: every later operation streams over the batch.
    return batch, [v.expand(*batch, robot.nq).reshape(-1, robot.nq).T.contiguous() for v in checked]


def _rows(columns: torch.Tensor, batch: torch.Size, *trailing: int) -> torch.Tensor:
    """Batch-last [..., M] back to batch-first [*batch, ...]."""
    return columns.movedim(-1, 0).reshape(*batch, *trailing)


# Working sets beyond the 2 MB per-core L2 cache slow every pass over memory, so large batches are
# processed in slices (measured on the 2-core CPU: forward dynamics at B = 8192 1.8 us/state in
# slices of 4096 against 2.4 us whole; the world-frame derivatives' RK4 Jacobians at 6400 knots
# 53-61 us/knot in slices of 1024, 51-59 in 2048, 60-121 in 512, CPU time, interleaved).
FORWARD_CHUNK = 4096
DERIVATIVE_CHUNK = 1024


def _in_chunks(function, size: int, *columns: torch.Tensor):
    """Apply a batch-last function to slices of at most ``size`` states and join the results."""
    batch = columns[0].shape[-1]
    if batch <= size:
        return function(*columns)
    pieces = [function(*(c[..., start : start + size] for c in columns)) for start in range(0, batch, size)]
    if isinstance(pieces[0], torch.Tensor):
        return torch.cat(pieces, -1)
    return tuple(torch.cat(parts, -1) for parts in zip(*pieces))


def _in_batch_first_chunks(function, size: int, *columns: torch.Tensor):
    """As ``_in_chunks`` for a function of batch-last columns whose results are batch-first [M, ...]."""
    batch = columns[0].shape[-1]
    if batch <= size:
        return function(*columns)
    pieces = [function(*(c[..., start : start + size] for c in columns)) for start in range(0, batch, size)]
    return tuple(torch.cat(parts, 0) for parts in zip(*pieces))


# All internal functions below are batch-last: q, qd, qdd, tau are [n, M]; spatial vectors [6, M].


# A joint's transforms are affine in (cos q, sin q): X(q) m = cos q A m + sin q B m + C m for the
# motion transform and likewise for the force transform X(q)^T, so each is one product with a
# constant [18, 6] = [A; B; C] and two multiply-adds (in place on the product): about 35 % less
# time than ``spatial``'s two-step form (product, rotation of the rows, a select, and for forces a
# second product; docs/dynamics.md). Used by the
# RNEA and CRBA of the recorded path. The matrices are read off the ``spatial`` transforms, so the
# maths is theirs.
_AFFINE: dict[int, tuple] = {}


def _affine(k):
    """Per-joint [18, 6] motion and force transform matrices of the constants ``k`` (cached)."""
    cached = _AFFINE.get(id(k))
    if cached is not None and cached[0] is k:
        return cached[1], cached[2]
    with torch.inference_mode(False), torch.no_grad():
        eye = torch.eye(6, dtype=k.motion.dtype, device=k.motion.device)

        def stacked(transform):
            values = [transform(torch.tensor([c], dtype=eye.dtype, device=eye.device),
                                torch.tensor([s], dtype=eye.dtype, device=eye.device)) for c, s in ((1, 0), (0, 1), (0, 0))]
            return torch.cat((values[0] - values[2], values[1] - values[2], values[2]))

        n = len(k.parents)
        motion = [stacked(lambda c, s: joint_transform(k.motion[i], eye, c, s)) for i in range(n)]
        force = [stacked(lambda c, s: joint_force_transform(k, i, eye, c, s)) for i in range(n)]
    _AFFINE[id(k)] = (k, motion, force)
    return motion, force


def _transform(matrices: torch.Tensor, vectors: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """cos A v + sin B v + C v for matrices = [A; B; C] ([18, 6]) and vectors [6, ..., M]."""
    shape = vectors.shape
    parts = (matrices @ vectors.reshape(6, -1)).reshape(3, *shape)
    # The first update out of place: it broadcasts (gravity [6, 1]; vmap's batched cos). Under
    # torch.func transforms both are (in-place updates there take a slow per-sample fallback).
    moved = torch.addcmul(parts[2], parts[0], cos)
    if torch._C._functorch.is_functorch_wrapped_tensor(moved):
        return torch.addcmul(moved, parts[1], sin)
    return moved.addcmul_(parts[1], sin)


def _forward_pass(k, cos, sin, qd, qdd):
    """RNEA's forward sweep: body velocities v_i, forces f_i, and X_i a_parent (the transported
    acceleration). ``qdd=None`` means zero joint accelerations (the bias forces)."""
    velocities, forces, transported = [], [], []
    accelerations = []
    motion, _ = _affine(k)
    for i, parent in enumerate(k.parents):
        c, s = cos[i], sin[i]
        if parent < 0:
            xa = _transform(motion[i], k.gravity_acceleration, c, s)
            v = k.unit_z * qd[i]
        else:
            xa = _transform(motion[i], accelerations[parent], c, s)
            v = _transform(motion[i], velocities[parent], c, s) + k.unit_z * qd[i]
        # a_i = X a_p + S qdd_i + v_i x S qd_i, and v x S = -(S x v)
        a = xa - (k.z_cross @ v) * qd[i]
        if qdd is not None:
            a = a + k.unit_z * qdd[i]
        inertia = k.inertia[i]
        velocities.append(v)
        accelerations.append(a)
        transported.append(xa)
        forces.append(inertia @ a + cross_force(k, v, inertia @ v))
    return velocities, forces, transported


def _backward_pass(k, cos, sin, forces) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Accumulate body forces toward the base: tau_i = S^T f_i. Returns tau [n, M] and subtree forces."""
    forces = list(forces)
    _, force = _affine(k)
    for i in reversed(range(len(k.parents))):
        parent = k.parents[i]
        if parent >= 0:
            forces[parent] = forces[parent] + _transform(force[i], forces[i], cos[i], sin[i])
    return torch.stack([f[2] for f in forces]), forces


def _inverse_dynamics(k, q, qd, qdd):
    cos, sin = torch.cos(q), torch.sin(q)
    _, forces, _ = _forward_pass(k, cos, sin, qd, qdd)
    return _backward_pass(k, cos, sin, forces)[0]


def rnea(robot: RobotModel, q, qd, qdd) -> torch.Tensor:
    """Inverse dynamics tau = M(q) qdd + b(q, qd), [...] x [n] -> [..., n]."""
    batch, (q, qd, qdd) = _columns(robot, q=q, qd=qd, qdd=qdd)
    k = constants(robot)
    tau = _in_chunks(lambda *c: _inverse_dynamics(k, *c), FORWARD_CHUNK, q, qd, qdd)
    return _rows(tau, batch, robot.nq)


def bias_forces(robot: RobotModel, q, qd) -> torch.Tensor:
    """b(q, qd): Coriolis, centrifugal and gravity torques, [..., n]."""
    return rnea(robot, q, qd, torch.zeros((), dtype=robot.dtype, device=robot.device).expand(robot.nq))


def gravity_torques(robot: RobotModel, q) -> torch.Tensor:
    """g(q): the torques that hold the arm still at q (quasi-static gravity compensation)."""
    zero = torch.zeros((), dtype=robot.dtype, device=robot.device).expand(robot.nq)
    return rnea(robot, q, zero, zero)


def _mass_matrix(k, cos, sin) -> list[list[torch.Tensor | None]]:
    """CRBA: entries M[i][j] as [M] tensors (None where zero)."""
    n = len(k.parents)
    composite = [k.inertia_params[i] for i in range(n)]
    for i in reversed(range(n)):
        parent = k.parents[i]
        if parent >= 0:
            rotated = rotate_parameters_z(composite[i].expand(10, cos.shape[1]), cos[i], sin[i])
            composite[parent] = composite[parent] + k.inertia_to_parent[i] @ rotated
    entries: list[list] = [[None] * n for _ in range(n)]
    # Carry every column's force I^c_i S_i toward the base together: [6, columns, M].
    carried: list[tuple[list[int], torch.Tensor] | None] = [None] * n
    for i in reversed(range(n)):
        own = (k.force_column @ composite[i].expand(10, cos.shape[1]))[:, None]
        cols = [i]
        forces = own
        if carried[i] is not None:
            cols = cols + carried[i][0]
            forces = torch.cat((own, carried[i][1]), 1)
        j = i
        for col_index, col in enumerate(cols):
            entries[j][col] = entries[col][j] = forces[2, col_index]
        parent = k.parents[i]
        if parent >= 0:
            moved = _transform(_affine(k)[1][i], forces, cos[i], sin[i])
            if carried[parent] is None:
                carried[parent] = (cols, moved)
            else:
                carried[parent] = (carried[parent][0] + cols, torch.cat((carried[parent][1], moved), 1))
    return entries


def _dense(entries, like: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros_like(like)
    return torch.stack([torch.stack([e if e is not None else zero for e in row]) for row in entries])


def mass_matrix(robot: RobotModel, q) -> torch.Tensor:
    """Joint-space inertia matrix M(q), [..., n] -> [..., n, n]."""
    batch, (q,) = _columns(robot, q=q)
    entries = _mass_matrix(constants(robot), torch.cos(q), torch.sin(q))
    return _rows(_dense(entries, q[0]), batch, robot.nq, robot.nq)


LAPACK_MAX_BATCH = 1024  # states; below it LAPACK's per-matrix Cholesky beats the vectorised one


def _cholesky(entries) -> list[list[torch.Tensor]]:
    """Lower Cholesky factor of a batch of small SPD matrices given entry-wise ([M] tensors)."""
    n = len(entries)
    factor: list[list[torch.Tensor]] = [[None] * n for _ in range(n)]
    zero = None
    for j in range(n):
        for i in range(j, n):
            value = entries[i][j]
            if value is None:
                zero = zero if zero is not None else torch.zeros_like(entries[j][j])
                value = zero
            for p in range(j):
                value = value - factor[i][p] * factor[j][p]
            if i == j:
                factor[j][j] = torch.sqrt(value)
                inverse_pivot = 1.0 / factor[j][j]
            else:
                factor[i][j] = value * inverse_pivot
    return factor


def _cholesky_solve(factor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve L L^T X = rhs for an entry-wise factor, rhs [n, ..., M] (rows); returns [n, ..., M]."""
    n = len(factor)
    forward: list[torch.Tensor] = []
    for i in range(n):
        row = rhs[i]
        for p in range(i):
            row = row - factor[i][p] * forward[p]
        forward.append(row / factor[i][i])
    solution: list[torch.Tensor] = [None] * n
    for i in reversed(range(n)):
        row = forward[i]
        for p in range(i + 1, n):
            row = row - factor[p][i] * solution[p]
        solution[i] = row / factor[i][i]
    return torch.stack(solution)


class _SPDFactor:
    """Cholesky factor of the batch of mass matrices, in the form that is faster for the batch size:
    LAPACK on [M, n, n] for small batches (fewer, larger calls), vectorised entry-wise otherwise."""

    def __init__(self, entries):
        batch = entries[0][0].shape[0]
        self.lapack = batch <= LAPACK_MAX_BATCH
        if self.lapack:
            dense = _dense(entries, entries[0][0]).permute(2, 0, 1)
            self.factor = torch.linalg.cholesky(dense)
        else:
            self.factor = _cholesky(entries)

    def solve(self, rhs: torch.Tensor) -> torch.Tensor:
        """M^-1 rhs for rhs [n, M] or [n, k, M] (batch-last), same shape out."""
        if not self.lapack:
            return _cholesky_solve(self.factor, rhs)
        columns = rhs[:, None] if rhs.ndim == 2 else rhs  # [n, k, M]
        solved = torch.cholesky_solve(columns.permute(2, 0, 1), self.factor).permute(1, 2, 0)
        return solved[:, 0] if rhs.ndim == 2 else solved


def _forward_dynamics(k, q, qd, tau):
    """qdd [n, M] by RNEA's bias forces, the CRBA and a Cholesky solve (the recorded path)."""
    cos, sin = torch.cos(q), torch.sin(q)
    _, forces, _ = _forward_pass(k, cos, sin, qd, None)
    bias = _backward_pass(k, cos, sin, forces)[0]
    return _SPDFactor(_mass_matrix(k, cos, sin)).solve(tau - bias)


def forward_dynamics(robot: RobotModel, q, qd, tau) -> torch.Tensor:
    """qdd = M(q)^-1 (tau - b(q, qd)), [..., n] -> [..., n].

    Without an autograd graph to record: the articulated-body algorithm on reused buffers
    (``_aba``); with one (inputs that require grad, torch.func transforms): CRBA + Cholesky.
    """
    checked = [check_vector(robot, name, value, robot.nq) for name, value in (("q", q), ("qd", qd), ("tau", tau))]
    if _records_graph(*checked):
        batch, (q, qd, tau) = _columns(robot, q=q, qd=qd, tau=tau)
        k = constants(robot)
        qdd = _in_chunks(lambda *c: _forward_dynamics(k, *c), FORWARD_CHUNK, q, qd, tau)
        return _rows(qdd, batch, robot.nq)
    n = robot.nq
    batch = torch.broadcast_shapes(*(v.shape[:-1] for v in checked))
    flat = [v.expand(*batch, n).reshape(-1, n) for v in checked]
    qdd = torch.empty(flat[0].shape, dtype=robot.dtype, device=robot.device)
    _aba_columns(aba_constants(robot), *(v.T for v in flat), out=qdd.T)
    return qdd.reshape(*batch, n)


# --------------------------------------------------------------------------------------------------
# Forward dynamics without an autograd graph: the articulated-body algorithm on reused buffers
#
# Every operation writes into a buffer that the previous call already used (``out=``, in place),
# so nothing is allocated: fresh allocations of this size cost page faults (about 7000 per call of
# the eager CRBA at B = 8192 in the runs where it took 3.5 instead of 2.3 us/state) and cache
# misses. Every view of a buffer is made once, since the ~250 operations per slice make the
# Python and dispatch overhead count. Measured on the 2-core CPU, B = 8192, one thread, CPU time,
# interleaved: 1.1-1.2 us/state in slices of 1024-4096 states (1.6 at 512), CRBA + Cholesky
# 2.3-3.9 us in the same runs.
ABA_CHUNK = 2048
_ABA_WORKSPACES_KEPT = 4  # buffer sets per thread, one per (robot, slice size, dtype, device)


def _records_graph(*tensors: torch.Tensor) -> bool:
    """Whether autograd, forward-mode AD or a torch.func transform would record operations on these."""
    for t in tensors:
        if type(t) is not torch.Tensor or torch._C._functorch.is_functorch_wrapped_tensor(t):
            return True
        if (t.requires_grad and torch.is_grad_enabled()) or forward_ad.unpack_dual(t).tangent is not None:
            return True
    return False


class _ABAWorkspace:
    """The ABA's buffers for M states, in the rotation-first layout of ``spatial.ABAConstants``, and
    the views of them that ``_aba`` uses (rows of per-joint tensors are per-joint lists)."""

    def __init__(self, k: ABAConstants, states: int, dtype: torch.dtype, device: torch.device):
        n = len(k.parents)
        with torch.inference_mode(False):  # normal tensors: usable in and out of inference mode

            def new(*shape):
                return torch.zeros(*shape, dtype=dtype, device=device)

            self.q, self.qd, self.tau, self.qdd = new(n, states), new(n, states), new(n, states), new(n, states)
            trig = new(n, 5, states)  # per joint [1, cos 2q, sin 2q, cos q, sin q]
            trig[:, 0] = 1.0
            self.trig = list(trig)
            self.all_cos2, self.all_sin2, self.all_cos, self.all_sin = trig[:, 1], trig[:, 2], trig[:, 3], trig[:, 4]
            self.cos2, self.sin2, self.cos, self.sin = (list(t) for t in (trig[:, 1], trig[:, 2], trig[:, 3], trig[:, 4]))
            self.qd_rows, self.tau_rows, self.qdd_rows = list(self.qd), list(self.tau), list(self.qdd)
            self.velocity = [new(6, states) for _ in range(n)]
            self.acceleration = [new(6, states) for _ in range(n)]
            self.bias_acceleration = [new(4, states) for _ in range(n)]  # c = v x S qd (rows 0-3)
            self.force = [new(6, states) for _ in range(n)]  # p, then the articulated bias force pA
            self.w = [new(6, states) for _ in range(n)]  # U / D
            self.u_over_d = [new(states) for _ in range(n)]
            self.inertia = [new(21, states) if k.has_children[i] else None for i in range(n)]  # IA
            self.pairs = new(8, states)  # [P m; P_s m]
            self.products = new(30, states)
            self.weighted = new(26, states)  # [1; Ia, pair coordinates times cos; pair coordinates times sin]
            self.weighted[0] = 1.0
            self.gathered = new(6, 4, states)
            self.moved = new(14, states)  # [cos pa_pairs; sin pa_pairs; pa]
            self.inv_d, self.u, self.dot = new(states), new(states), new(states)
        self.pairs_c, self.pairs_s = self.pairs[:4], self.pairs[4:]
        self.left, self.right = self.products[:15], self.products[15:]
        self.projected = self.weighted[1:16]  # Ia in rest coordinates, then scaled in place
        self.cos2_rows, self.cos_rows = self.weighted[6:12], self.weighted[12:16]
        self.sin2_rows, self.sin_rows = self.weighted[16:22], self.weighted[22:26]
        self.gathered_rows = self.gathered.view(24, states)
        self.moved_c, self.moved_s, self.pa, self.pa_pairs = self.moved[:4], self.moved[4:8], self.moved[8:], self.moved[8:12]
        self.v_pairs, self.v_z, self.v_axis = ([v[:4] for v in self.velocity], [v[4:] for v in self.velocity],
                                               [v[4] for v in self.velocity])
        self.a_pairs, self.a_z, self.a_axis = ([a[:4] for a in self.acceleration], [a[4:] for a in self.acceleration],
                                               [a[4] for a in self.acceleration])
        self.force_axis = [f[4] for f in self.force]
        self.u_column = [None if m is None else m[:6] for m in self.inertia]
        self.d = [None if m is None else m[4] for m in self.inertia]
        self.rest = [None if m is None else m[6:] for m in self.inertia]


_workspaces = threading.local()


def _workspace(k: ABAConstants, states: int, dtype: torch.dtype, device: torch.device) -> _ABAWorkspace:
    """This thread's buffers for the given slice size (the few most recently used are kept)."""
    cache = getattr(_workspaces, "cache", None)
    if cache is None:
        cache = _workspaces.cache = {}
    key = (k.parents, states, dtype, device)
    w = cache.pop(key, None)
    if w is None:
        w = _ABAWorkspace(k, states, dtype, device)
        while len(cache) >= _ABA_WORKSPACES_KEPT:
            cache.pop(next(iter(cache)))
    cache[key] = w  # most recent last
    return w


def _aba_columns(k: ABAConstants, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, out: torch.Tensor) -> None:
    """out = qdd [n, B] for batch-last [n, B] inputs of any strides, by ``_aba`` on even slices of
    at most ABA_CHUNK states (at most two slice sizes, so at most two buffer sets)."""
    batch = q.shape[1]
    pieces = max(1, -(-batch // ABA_CHUNK))
    bounds = [batch * j // pieces for j in range(pieces + 1)]
    for start, stop in zip(bounds[:-1], bounds[1:]):
        w = _workspace(k, stop - start, q.dtype, q.device)
        w.q.copy_(q[:, start:stop])
        w.qd.copy_(qd[:, start:stop])
        w.tau.copy_(tau[:, start:stop])
        _aba(k, w)
        out[:, start:stop].copy_(w.qdd)


def _aba(k: ABAConstants, w: _ABAWorkspace) -> None:
    """Articulated-body algorithm (Featherstone 2008, Table 7.1): w.qdd from w.q, w.qd, w.tau.

    Base to tips: v_i = X_i v_p + S qd_i, c_i = v_i x S qd_i, p_i = v_i x* I_i v_i. Tips to base:
    U = IA S, D = S^T U, u = tau_i - S^T pA, Ia = IA - U U^T / D, pa = pA + Ia c + U u / D, then
    IA_p += X^T Ia X and pA_p += X^T pa (IA = I_i and pA = p_i before the children's terms). Base
    to tips: a' = X_i a_p + c_i (a = -g below the roots), qdd_i = u / D - (U / D)^T a',
    a_i = a' + S qdd_i. Vectors in the rotation-first layout, S = e_4.
    """
    torch.cos(w.q, out=w.all_cos)
    torch.sin(w.q, out=w.all_sin)
    torch.mul(w.all_cos, w.all_cos, out=w.all_cos2).addcmul_(w.all_sin, w.all_sin, value=-1)
    torch.mul(w.all_cos, w.all_sin, out=w.all_sin2).mul_(2)
    for i, parent in enumerate(k.parents):
        v = w.velocity[i]
        if parent < 0:  # v = S qd, so c = v x S qd = 0 (and never read)
            v.zero_()
            w.v_axis[i].copy_(w.qd_rows[i])
        else:
            torch.mm(k.motion_pairs[i], w.velocity[parent], out=w.pairs)
            torch.mm(k.motion_z[i], w.velocity[parent], out=w.v_z[i])
            torch.mul(w.pairs_c, w.cos[i], out=w.v_pairs[i]).addcmul_(w.pairs_s, w.sin[i])
            w.v_axis[i].add_(w.qd_rows[i])
            torch.mm(k.velocity_cross, v, out=w.bias_acceleration[i]).mul_(w.qd_rows[i])
        torch.index_select(v, 0, k.bias_index, out=w.products)
        torch.mm(k.bias[i], w.left.mul_(w.right), out=w.force[i])
    for i in reversed(range(len(k.parents))):
        parent = k.parents[i]
        torch.sub(w.tau_rows[i], w.force_axis[i], out=w.u)
        if not k.has_children[i]:  # IA = I_i: U / D, 1 / D and Ia are constants
            u_over_d = k.leaf_w[i]
            w.w[i].copy_(u_over_d)
            torch.mul(w.u, k.leaf_inv_d[i], out=w.u_over_d[i])
            if parent < 0:
                continue
            torch.mm(k.leaf_columns[i], w.bias_acceleration[i], out=w.pa)
        else:
            u_over_d = torch.mul(w.u_column[i], torch.reciprocal(w.d[i], out=w.inv_d), out=w.w[i])
            torch.mul(w.u, w.inv_d, out=w.u_over_d[i])
            if parent < 0:
                continue
            torch.index_select(w.u_column[i], 0, k.outer_left, out=w.left)
            torch.index_select(u_over_d, 0, k.outer_right, out=w.right)
            torch.addmm(w.rest[i], k.outer, w.left.mul_(w.right), out=w.projected)
            torch.mm(k.columns, w.projected, out=w.gathered_rows)
            torch.sum(w.gathered.mul_(w.bias_acceleration[i]), 1, out=w.pa)  # Ia c
        w.pa.add_(w.force[i]).addcmul_(u_over_d, w.u)
        torch.mul(w.pa_pairs, w.cos[i], out=w.moved_c)
        torch.mul(w.pa_pairs, w.sin[i], out=w.moved_s)
        w.force[parent].addmm_(k.force[i], w.moved)
        if not k.has_children[i]:
            transported, weights = k.leaf_transport[i], w.trig[i]
        else:
            torch.mul(w.cos2_rows, w.sin2[i], out=w.sin2_rows)
            torch.mul(w.cos_rows, w.sin[i], out=w.sin_rows)
            w.cos2_rows.mul_(w.cos2[i])
            w.cos_rows.mul_(w.cos[i])
            transported, weights = k.transport[i], w.weighted
        if k.first_child[i]:
            torch.mm(transported, weights, out=w.inertia[parent])
        else:
            w.inertia[parent].addmm_(transported, weights)
    for i, parent in enumerate(k.parents):
        a = w.acceleration[i]
        if parent < 0:
            torch.mul(k.gravity_pairs[i][:4], w.cos[i], out=w.a_pairs[i]).addcmul_(k.gravity_pairs[i][4:], w.sin[i])
            w.a_z[i].copy_(k.gravity_z[i])
        else:
            torch.mm(k.motion_pairs[i], w.acceleration[parent], out=w.pairs)
            torch.mm(k.motion_z[i], w.acceleration[parent], out=w.a_z[i])
            torch.addcmul(w.bias_acceleration[i], w.pairs_c, w.cos[i], out=w.a_pairs[i]).addcmul_(w.pairs_s, w.sin[i])
        torch.sub(w.u_over_d[i], torch.linalg.vecdot(w.w[i], a, dim=0, out=w.dot), out=w.qdd_rows[i])
        w.a_axis[i].add_(w.qdd_rows[i])


# --------------------------------------------------------------------------------------------------
# Derivatives in world coordinates
#
# Expressed in the base ("world") frame, every joint's motion axis S_i, body velocity v_i and
# acceleration a_i are sums over the ancestors (v_i = sum_{j<=i} S_j qd_j), and a joint rotation
# turns the whole subtree beyond it rigidly (d S_j/dq_k = S_k x S_j for j beyond k). Differentiating
# tau_i = S_i . F_i (F_i: the subtree force) then needs, per joint, a handful of 6-vectors and, per
# subtree, the composite inertia Y_i = sum I_l, its time derivative Ydot_i = sum (v_l x* I_l - I_l v_l x),
# the momentum H_i = sum I_l v_l and F_i. With u_k = S_k x v_parent(k) and
# z_k = S_k x a_parent(k) + v_parent(k) x u_k:
#
#   for k <= i (k = i or an ancestor):  d tau_i/dq_k  = alpha_i . u_k - beta_i . z_k
#                                        d tau_i/dqd_k = -alpha_i . S_k - 2 beta_i . u_k
#   for k beyond i:                     d tau_i/dq_k  = S_i . (S_k x* F_k - Y_k z_k - Ydot_k u_k - u_k x* H_k)
#                                        d tau_i/dqd_k = S_i . (Ydot_k S_k - 2 Y_k u_k + S_k x* H_k)
#
# with alpha_i = S_i x* H_i - Ydot_i S_i and beta_i = Y_i S_i (whose products beta_i . S_k, k <= i,
# are the mass matrix). The same result as the tangent recursion of Carpentier & Mansard (RSS 2018),
# derived here for this layout: no per-direction tangents, so O(n) spatial operations and one small
# product per state for the O(n^2) pairs. Measured on the 2-core CPU (docs/dynamics.md): with the
# mass matrix and qdd from the same pass, 7.5-8.7 us per state against 13-18 for RNEA differentiated
# along the 2n directions in body coordinates plus CRBA; RK4 Jacobians 1.4-1.6x faster.
#
# Layout: component-first, [6 (or 3), ..., n, M]; every row of a vector is a contiguous [n, M]
# slab, so the cross products below are six multiply-adds on slabs; sums over a subtree or over
# the ancestors are one matrix product with a 0/1 matrix of the tree.


@dataclasses.dataclass(frozen=True)
class _WorldConstants:
    ancestors: torch.Tensor  # [n, n]: [i, j] = 1 if j is i or an ancestor of i
    descendants: torch.Tensor  # [n, n]: the transpose (sums over subtrees)
    lower: torch.Tensor  # [n, n] bool: the ancestors' pairs
    related: torch.Tensor | None  # [n, n]: 1 for pairs on one branch (None for a chain: all pairs)
    rotation_t: torch.Tensor  # [n, 3, 3] joint placement rotations at q = 0, transposed
    translation: torch.Tensor  # [n, 1, 3] joint placement translations
    inertia_t: torch.Tensor  # [n, 1, 3, 3] rotational inertia about the body origin, body axes, transposed
    first_moment: torch.Tensor  # [3, n, 1] m c, body axes
    mass: torch.Tensor  # [n, 1]
    gravity: torch.Tensor  # [3, 1, 1] the base acceleration -g (linear part)


_WORLD: dict[int, tuple] = {}


def _world_constants(k) -> _WorldConstants:
    cached = _WORLD.get(id(k))
    if cached is not None and cached[0] is k:
        return cached[1]
    n = len(k.parents)
    ancestors = torch.zeros(n, n, dtype=k.inertia.dtype, device=k.inertia.device)
    for i, chain in enumerate(k.ancestors):
        ancestors[i, list(chain)] = 1.0
    moment = k.inertia[:, :3, 3:]  # [h x] blocks
    related = (ancestors + ancestors.T).clamp(max=1.0)
    result = _WorldConstants(
        ancestors=ancestors, descendants=ancestors.T.contiguous(),
        lower=ancestors > 0, related=None if bool((related > 0).all()) else related,
        rotation_t=k.rotation.mT.contiguous(), translation=k.translation[:, None, :].contiguous(),
        inertia_t=k.inertia[:, None, :3, :3].mT.contiguous(),
        first_moment=torch.stack((moment[:, 2, 1], moment[:, 0, 2], moment[:, 1, 0]))[..., None],
        mass=k.inertia[:, 3, 3].reshape(n, 1).contiguous(), gravity=k.gravity_acceleration[3:, :, None])
    _WORLD[id(k)] = (k, result)
    return result


def _cross(a: torch.Tensor, b: torch.Tensor, out: torch.Tensor | None = None, accumulate: bool = False,
           sign: float = 1.0) -> torch.Tensor:
    """out (+)= sign (a x b) over dim 0 (size 3), broadcasting the other dimensions."""
    if out is None:
        out = a.new_empty(torch.broadcast_shapes(a.shape, b.shape))
    for r in range(3):
        j, k = (r + 1) % 3, (r + 2) % 3
        if accumulate:
            out[r].addcmul_(a[j], b[k], value=sign).addcmul_(a[k], b[j], value=-sign)
        else:
            torch.mul(a[j], b[k], out=out[r]).addcmul_(a[k], b[j], value=-1.0)
            if sign != 1.0:
                out[r].mul_(sign)
    return out


def _motion_cross(x: torch.Tensor, y: torch.Tensor, out: torch.Tensor | None = None, accumulate: bool = False) -> torch.Tensor:
    """out (+)= x x y for motion vectors [6, ...] (angular, linear)."""
    if out is None:
        out = x.new_empty(torch.broadcast_shapes(x.shape, y.shape))
    _cross(x[:3], y[:3], out[:3], accumulate)
    _cross(x[:3], y[3:], out[3:], accumulate)
    _cross(x[3:], y[:3], out[3:], accumulate=True)
    return out


def _force_cross(x: torch.Tensor, f: torch.Tensor, out: torch.Tensor | None = None, accumulate: bool = False,
                 sign: float = 1.0) -> torch.Tensor:
    """out (+)= sign (x x* f) for a motion vector x and a force f (moment, force), [6, ...]."""
    if out is None:
        out = x.new_empty(torch.broadcast_shapes(x.shape, f.shape))
    _cross(x[:3], f[:3], out[:3], accumulate, sign)
    _cross(x[3:], f[3:], out[:3], accumulate=True, sign=sign)
    _cross(x[:3], f[3:], out[3:], accumulate, sign)
    return out


def _apply_inertia(rotational: torch.Tensor, moment: torch.Tensor, mass: torch.Tensor | None, x: torch.Tensor,
                   out: torch.Tensor | None = None) -> torch.Tensor:
    """(I_o w + h x v, m v - h x w): a spatial inertia about the origin (I_o [3, 3, n, M], h = m c
    [3, n, M], m [n, 1]; ``mass=None`` for an inertia rate, whose mass part is 0) applied to motion
    vectors x [6, K, n, M]."""
    w, v = x[:3], x[3:]
    out = torch.empty_like(x) if out is None else out
    for r in range(3):
        torch.mul(rotational[r, 0, None], w[0], out=out[r])
        out[r].addcmul_(rotational[r, 1, None], w[1]).addcmul_(rotational[r, 2, None], w[2])
    _cross(moment[:, None], v, out[:3], accumulate=True)
    if mass is None:
        _cross(moment[:, None], w, out[3:], sign=-1.0)
    else:
        torch.mul(v, mass, out=out[3:])
        _cross(moment[:, None], w, out[3:], accumulate=True, sign=-1.0)
    return out


def _world_poses(k, w: _WorldConstants, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Base-frame rotations of the aligned body frames, [3, 3, n, M] and body-first [n, 3, 3, M],
    and their origins [3, n, M]."""
    n, M = q.shape
    cos, sin = torch.cos(q), torch.sin(q)
    rotations = q.new_empty(n, 3, 3, M)
    origins = q.new_empty(n, 3, M)
    for i, parent in enumerate(k.parents):
        if parent < 0:
            placed = w.rotation_t[i].T[..., None]
            origins[i] = w.translation[i, 0][:, None]
        else:
            placed = torch.matmul(w.rotation_t[i], rotations[parent])  # R_parent @ R_joint
            torch.add(origins[parent], torch.matmul(w.translation[i], rotations[parent])[:, 0], out=origins[i])
        rotation = rotations[i]  # placed @ Rz(q_i), column by column
        torch.mul(placed[:, 0], cos[i], out=rotation[:, 0]).addcmul_(placed[:, 1], sin[i])
        torch.mul(placed[:, 1], cos[i], out=rotation[:, 1]).addcmul_(placed[:, 0], sin[i], value=-1.0)
        rotation[:, 2] = placed[:, 2]
    return rotations.permute(1, 2, 0, 3).contiguous(), rotations, origins.transpose(0, 1).contiguous()


def _world_derivatives(k, q, qd, qdd=None, tau=None):
    """RNEA's partials at (q, qd, qdd), or forward dynamics and its partials at (q, qd, tau).

    Inputs [n, M] batch-last; returns (qdd [n, M], L, d tau/dq, d tau/dqd) with the Cholesky factor L
    of M(q) (None when qdd is given) and the partials [M, n (torque), n (direction)] batch-first.
    Stacked quantities are written into slices of shared buffers, so that the operations run on
    several vectors at once without concatenations.
    """
    w = _world_constants(k)
    n, M = q.shape

    def tree_sum(matrix, x):
        return torch.matmul(matrix, x.reshape(-1, n, M)).reshape(x.shape)

    R, R_body_first, p = _world_poses(k, w, q)
    S_u = q.new_empty(6, 2, n, M)  # (S, u) per joint
    S = S_u[:, 0]
    S[:3] = R[:, 2]
    _cross(p, S[:3], out=S[3:])
    own = q.new_empty(6, 2, n, M)  # each joint's own terms of (v, a): S qd and (v x S) qd (+ S qdd)
    torch.mul(S, qd, out=own[:, 0])
    v = tree_sum(w.ancestors, own[:, 0])
    v_parent = v - own[:, 0]
    _motion_cross(v, S, out=own[:, 1]).mul_(qd)
    v_a = tree_sum(w.ancestors, own)  # (v, a) without the joint accelerations
    v_a[3:, 1] += w.gravity
    # world inertias: I_o = R I R^T - (p h'^T + h' p^T + m p p^T) + (2 h'.p + m |p|^2) 1, h' = R h_body,
    # and their rates Idot_o = [w x] I_o - I_o [w x] + 2 (h . v) 1 - v h^T - h v^T, hdot = w x h + m v
    m = w.mass
    inertias = q.new_empty(2, 3, 3, n, M)
    rotational, rate = inertias[0], inertias[1]
    summed = q.new_empty(18, n, M)  # h, hdot, I v, I a + v x* I v (momentum and force) per body
    moment, moment_rate = summed[:3], summed[3:6]
    body = summed[6:].view(2, 6, n, M).transpose(0, 1)
    turned_moment = (R * w.first_moment[None]).sum(1)
    torch.addcmul(turned_moment, p, m, out=moment)
    turned = torch.matmul(w.inertia_t, R_body_first).permute(1, 2, 0, 3)  # (R I)[a, c]: [3, 3, n, M] view
    for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):  # (R I R^T)[a, b], symmetric
        torch.sum(turned[a] * R[b], 0, out=rotational[a, b])
    for a, b in ((1, 0), (2, 0), (2, 1)):
        rotational[a, b] = rotational[b, a]
    half = torch.addcmul(turned_moment, p, m, value=0.5)
    rotational -= p[:, None] * half[None]
    rotational -= half[:, None] * p[None]
    diagonal = 2 * (turned_moment * p).sum(0) + (p * p).sum(0) * m
    w_cross = _cross(v[:3, None], rotational)
    torch.add(w_cross, w_cross.transpose(0, 1), out=rate)
    rate -= v[3:, None] * moment[None]
    rate -= moment[:, None] * v[3:][None]
    rate_diagonal = 2 * (moment * v[3:]).sum(0)
    for r in range(3):
        rotational[r, r] += diagonal
        rate[r, r] += rate_diagonal
    _cross(v[:3], moment, out=moment_rate).addcmul_(v[3:], m)
    _apply_inertia(rotational, moment, m, v_a, out=body)
    _force_cross(v, body[:, 0], out=body[:, 1], accumulate=True)
    Y_rot, Ydot_rot = tree_sum(w.descendants, inertias).unbind(0)
    totals = tree_sum(w.descendants, summed)
    Y_moment, Ydot_moment, H, F = totals[:3], totals[3:6], totals[6:12], totals[12:]
    Y_mass = w.descendants @ m
    _motion_cross(S, v_parent, out=S_u[:, 1])
    u = S_u[:, 1]
    composite = _apply_inertia(Y_rot, Y_moment, Y_mass, S_u)  # beta = Y S, Y u
    # the pair operands, batch-first: near = [alpha, beta] . [u, -z | S, 2u], far = S . [G_q | G_qd]
    near_left, near_right = q.new_empty(M, n, 12), q.new_empty(M, 12, 2 * n)
    far_left, far_right = q.new_empty(M, n, 6), q.new_empty(M, 6, 2 * n)
    alpha, beta = near_left.permute(2, 1, 0).split(6)
    beta.copy_(composite[:, 0])
    far_left.permute(2, 1, 0).copy_(S)
    factor = None
    if qdd is None:
        lower = torch.bmm(near_left[..., 6:], far_left.mT) * w.ancestors  # M[i, k] = beta_i . S_k, k <= i
        mass_matrix = lower + lower.mT - torch.diag_embed(lower.diagonal(dim1=1, dim2=2))
        factor, _ = torch.linalg.cholesky_ex(mass_matrix)
        bias = (S * F).sum(0)
        qdd = torch.cholesky_solve((tau - bias).T[..., None], factor)[..., 0].T
    S_qdd = S * qdd
    own[:, 1] += S_qdd
    extra = tree_sum(w.ancestors, S_qdd)
    v_a[:, 1] += extra
    F += tree_sum(w.descendants, _apply_inertia(rotational, moment, m, extra[:, None])[:, 0])
    right = near_right.permute(1, 2, 0)  # [12, 2n, M]
    right_q, right_qd = right[:, :n], right[:, n:]
    right_q[:6] = u
    z = right_q[6:]
    _motion_cross(S, v_a[:, 1] - own[:, 1], out=z)
    _motion_cross(v_parent, u, out=z, accumulate=True)
    z.neg_()  # -z
    right_qd[:6] = S
    torch.mul(u, 2.0, out=right_qd[6:])
    rates = _apply_inertia(Ydot_rot, Ydot_moment, None, S_u)  # Ydot S, Ydot u
    Y_z = _apply_inertia(Y_rot, Y_moment, Y_mass, z[:, None])[:, 0]  # Y (-z)
    S_H_F = _force_cross(S[:, None], totals[6:].view(2, 6, n, M).transpose(0, 1))  # S x* H, S x* F
    torch.sub(S_H_F[:, 0], rates[:, 0], out=alpha)
    G = far_right.permute(1, 2, 0)  # [6, 2n, M]
    G_q, G_qd = G[:, :n], G[:, n:]
    torch.add(S_H_F[:, 1], Y_z, out=G_q).sub_(rates[:, 1])
    _force_cross(u, H, out=G_q, accumulate=True, sign=-1.0)
    torch.sub(rates[:, 0], composite[:, 1], alpha=2.0, out=G_qd).add_(S_H_F[:, 0])
    near = torch.bmm(near_left, near_right)
    far = torch.bmm(far_left, far_right)
    d_q = torch.where(w.lower, near[..., :n], far[..., :n])
    d_qd = torch.where(w.lower, near[..., n:].neg_(), far[..., n:])
    if w.related is not None:  # a branched tree: unrelated joints do not interact
        d_q *= w.related
        d_qd *= w.related
    return qdd, factor, d_q, d_qd


def rnea_derivatives(robot: RobotModel, q, qd, qdd) -> tuple[torch.Tensor, torch.Tensor]:
    """Partial derivatives of inverse dynamics: (d tau/dq, d tau/dqd), each [..., n, n]."""
    batch, (q, qd, qdd) = _columns(robot, q=q, qd=qd, qdd=qdd)
    k = constants(robot)
    n = robot.nq
    d_q, d_qd = _in_batch_first_chunks(lambda *c: _world_derivatives(k, *c)[2:], DERIVATIVE_CHUNK, q, qd, qdd)
    return d_q.reshape(*batch, n, n), d_qd.reshape(*batch, n, n)


def _forward_dynamics_partials(k, q, qd, tau):
    """qdd [M, n] and d qdd/dq, d qdd/dqd, d qdd/dtau = M^-1, each [M, n, n] (batch-first, in
    cache-sized slices)."""
    return _in_batch_first_chunks(lambda *c: _forward_dynamics_partials_slice(k, *c), DERIVATIVE_CHUNK, q, qd, tau)


def _forward_dynamics_partials_slice(k, q, qd, tau):
    n = q.shape[0]
    qdd, factor, d_q, d_qd = _world_derivatives(k, q, qd, tau=tau)
    eye = torch.eye(n, dtype=q.dtype, device=q.device).expand(q.shape[1], n, n)
    solved = torch.cholesky_solve(torch.cat((-d_q, -d_qd, eye), -1), factor)
    return qdd.T, solved[..., :n], solved[..., n : 2 * n], solved[..., 2 * n :]


def forward_dynamics_derivatives(robot: RobotModel, q, qd, tau):
    """(qdd, d qdd/dq, d qdd/dqd, d qdd/dtau): [..., n] and three [..., n, n]."""
    batch, (q, qd, tau) = _columns(robot, q=q, qd=qd, tau=tau)
    n = robot.nq
    qdd, d_q, d_qd, d_tau = _forward_dynamics_partials(constants(robot), q, qd, tau)
    return (qdd.reshape(*batch, n), d_q.reshape(*batch, n, n), d_qd.reshape(*batch, n, n), d_tau.reshape(*batch, n, n))


# --------------------------------------------------------------------------------------------------
# Integrators


def _state_and_control(robot: RobotModel, x, u, dt):
    """Checked inputs: batch shape, x [2n, M], u [n, M] (batch-last) and dt [M]."""
    x = check_vector(robot, "x", x, robot.nx)
    u = check_vector(robot, "u", u, robot.nu)
    batch = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    dt = torch.as_tensor(dt, dtype=robot.dtype, device=robot.device)
    if not bool(torch.isfinite(dt).all()) or bool((dt <= 0).any()):
        raise DynamicsInputError(f"dt must be positive and finite, got {dt.tolist()}")
    try:
        batch = torch.broadcast_shapes(batch, dt.shape)
    except RuntimeError:
        raise DynamicsInputError(f"dt of shape {list(dt.shape)} does not broadcast to the batch {list(batch)}") from None
    x = x.expand(*batch, robot.nx).reshape(-1, robot.nx).T.contiguous()
    u = u.expand(*batch, robot.nu).reshape(-1, robot.nu).T.contiguous()
    return batch, x, u, dt.expand(batch).reshape(-1)


def _state_derivative(robot: RobotModel, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """xdot = (qd, qdd), [2n, M] (the forward-dynamics method chosen as in ``forward_dynamics``)."""
    n = u.shape[0]
    if _records_graph(x, u):
        k = constants(robot)
        qdd = _in_chunks(lambda q, qd, tau: _forward_dynamics(k, q, qd, tau), FORWARD_CHUNK, x[:n], x[n:], u)
        return torch.cat((x[n:], qdd))
    xdot = torch.empty_like(x)
    xdot[:n] = x[n:]
    _aba_columns(aba_constants(robot), x[:n], x[n:], u, out=xdot[n:])
    return xdot


def _stage_jacobian(k, x: torch.Tensor, u: torch.Tensor):
    """xdot [2n, M] and the bottom rows of [A_c | B_c] batch-first, [M, n, 3n] = [dqdd/dq, dqdd/dqd, M^-1]."""
    n = u.shape[0]
    qdd, d_q, d_qd, d_tau = _forward_dynamics_partials(k, x[:n], x[n:], u)
    return torch.cat((x[n:], qdd.T)), torch.cat((d_q, d_qd, d_tau), -1)


# The RK4 Jacobian compositions run in scaled coordinates: with S = diag(I, h I, h I) on (q, qd, u),
# a stage matrix h [A_c | B_c; 0 0] becomes S (h [A_c | B_c]) S^-1 = [[0, I, 0], [h^2 P, h V, h M^-1]]
# (P = dqdd/dq, V = dqdd/dqd): its velocity rows are constant, so each stage product is two small
# batched matrix products on [M, n, 3n] halves and every coefficient is a scalar. The result is
# unscaled once at the end. Measured on the 2-core CPU (docs/dynamics.md) against the direct
# [M, 2n, 3n] composition with concatenations.


def _scaled_bottom(k, x: torch.Tensor, u: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
    """[h^2 dqdd/dq, h dqdd/dqd, h M^-1] batch-first, [M, n, 3n] contiguous, at the states x [2n, M]."""
    n, batch = u.shape
    h = dt[None]
    count = max(1, -(-batch // DERIVATIVE_CHUNK))  # even slices of at most DERIVATIVE_CHUNK states
    bounds = [batch * j // count for j in range(count + 1)]
    pieces = [_scaled_partials_slice(k, x[:n, a:b], x[n:, a:b], u[:, a:b], h[:, a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
    return pieces[0].contiguous() if len(pieces) == 1 else torch.cat(pieces, 0)


def _scaled_partials_slice(k, q, qd, tau, h):
    """One slice of ``_scaled_bottom``, batch-last inputs, h [1, M]: the scales are folded into the
    right-hand sides of the solve, so that the result comes out scaled, batch-first."""
    n = q.shape[0]
    _, factor, d_q, d_qd = _world_derivatives(k, q, qd, tau=tau)
    h = h.T[..., None]  # [M, 1, 1]
    eye = torch.eye(n, dtype=q.dtype, device=q.device)
    return torch.cholesky_solve(torch.cat((d_q * (-h * h), d_qd * -h, eye * h), -1), factor)


def _scaled_stage(g: torch.Tensor, top: torch.Tensor, bottom: torch.Tensor) -> torch.Tensor:
    """Acceleration rows of [[0, I, 0], g] @ [top; bottom; 0 0 I] (the velocity rows are ``bottom``)."""
    n = g.shape[1]
    rows = torch.baddbmm(torch.bmm(g[..., :n], top), g[..., n : 2 * n], bottom)
    rows[..., 2 * n :] += g[..., 2 * n :]
    return rows


def _unscaled(top: torch.Tensor, bottom: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
    """S^-1 [top; bottom] S for the scaled top (q) and bottom (qd) rows: [M, 2n, 3n]."""
    n = top.shape[1]
    h = dt[:, None, None]
    return torch.cat((torch.cat((top[..., :n], top[..., n:] * h), -1), torch.cat((bottom[..., :n] / h, bottom[..., n:]), -1)), 1)


STACKED_STAGES_MAX_BATCH = 2048  # states; above it one call per stage is faster (memory traffic)


def rk4_step(robot: RobotModel, x, u, dt) -> torch.Tensor:
    """One explicit RK4 step with zero-order-hold u: [..., 2n], [..., n], dt -> [..., 2n]."""
    batch, x, u, dt = _state_and_control(robot, x, u, dt)
    k1 = _state_derivative(robot, x, u)
    k2 = _state_derivative(robot, x + 0.5 * dt * k1, u)
    k3 = _state_derivative(robot, x + 0.5 * dt * k2, u)
    k4 = _state_derivative(robot, x + dt * k3, u)
    return _rows(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), batch, robot.nx)


def rk4_jacobians(robot: RobotModel, x, u, dt, stages: str = "exact") -> tuple[torch.Tensor, torch.Tensor]:
    """Jacobians (A, B) of ``rk4_step``: [..., 2n, 2n] and [..., 2n, n].

    ``stages="exact"``: the chain rule through all four stages, k_1 = f(x, u),
    k_2 = f(x + dt/2 k_1, u), ..., each stage's derivatives at its own state -- the exact derivative
    of the step. ``stages="first"``: all stage Jacobians taken at the knot,
    A = sum_{j<=4} (dt A_c)^j / j!, B = dt sum_{j<=3} (dt A_c)^j / (j+1)! B_c -- one derivative
    evaluation instead of four, an approximation (error O(dt^2) relative to the exact Jacobian)
    that DDP can use as its linearisation while the rollout stays exact.
    """
    if stages not in ("exact", "first"):
        raise ValueError(f"stages must be 'exact' or 'first', got {stages!r}")
    batch, x, u, dt = _state_and_control(robot, x, u, dt)
    k = constants(robot)
    n, nx, nu = robot.nq, robot.nx, robot.nu
    eye = torch.eye(nx, nx + nu, dtype=x.dtype, device=x.device)
    eye_top, eye_bottom = eye[:n].expand(x.shape[1], n, nx + nu), eye[n:].expand(x.shape[1], n, nx + nu)
    if stages == "first":
        g = _scaled_bottom(k, x, u, dt)
        # Horner, Y <- I + c (S h A~ S^-1) Y for c = 1/4, 1/3, 1/2, 1, from Y = I (rows q: top, qd: bottom).
        top, bottom = eye_top, eye_bottom
        for c in (0.25, 1 / 3, 0.5, 1.0):
            top, bottom = torch.add(eye_top, bottom, alpha=c), torch.add(eye_bottom, _scaled_stage(g, top, bottom), alpha=c)
    else:
        # The stage states need only forward dynamics; their derivatives are then evaluated in one
        # call over 4M states while M is small enough for per-call overhead to dominate.
        k1 = _state_derivative(robot, x, u)
        k2 = _state_derivative(robot, x + 0.5 * dt * k1, u)
        k3 = _state_derivative(robot, x + 0.5 * dt * k2, u)
        states = (x, x + 0.5 * dt * k1, x + 0.5 * dt * k2, x + dt * k3)
        if x.shape[1] <= STACKED_STAGES_MAX_BATCH:
            gs = _scaled_bottom(k, torch.cat(states, 1), u.repeat(1, 4), dt.repeat(4)).chunk(4)
        else:
            gs = [_scaled_bottom(k, state, u, dt) for state in states]
        # h dk_j = (S h A~_j S^-1)(I + a_j h dk_{j-1}) in scaled coordinates, a = 0, 1/2, 1/2, 1;
        # the Jacobian is I + (h dk_1 + 2 h dk_2 + 2 h dk_3 + h dk_4) / 6.
        top, bottom = eye_top, eye_bottom
        sum_top = sum_bottom = None
        for j, g in enumerate(gs):
            stage_top, stage_bottom = bottom, _scaled_stage(g, top, bottom)
            weight = 1 / 6 if j in (0, 3) else 1 / 3
            if sum_top is None:
                sum_top, sum_bottom = torch.add(eye_top, stage_top, alpha=weight), torch.add(eye_bottom, stage_bottom, alpha=weight)
            else:
                sum_top = sum_top.add(stage_top, alpha=weight)
                sum_bottom = sum_bottom.add(stage_bottom, alpha=weight)
            if j < 3:
                a = 1.0 if j == 2 else 0.5
                top, bottom = torch.add(eye_top, stage_top, alpha=a), torch.add(eye_bottom, stage_bottom, alpha=a)
        top, bottom = sum_top, sum_bottom
    jac = _unscaled(top, bottom, dt)
    return jac[..., :nx].reshape(*batch, nx, nx), jac[..., nx:].reshape(*batch, nx, nu)


def euler_step(robot: RobotModel, x, u, dt) -> torch.Tensor:
    """Semi-implicit Euler: qd' = qd + dt qdd(x, u), q' = q + dt qd'."""
    batch, x, u, dt = _state_and_control(robot, x, u, dt)
    n = robot.nq
    qd_next = x[n:] + dt * _state_derivative(robot, x, u)[n:]
    return _rows(torch.cat((x[:n] + dt * qd_next, qd_next)), batch, robot.nx)


def euler_jacobians(robot: RobotModel, x, u, dt) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact Jacobians (A, B) of ``euler_step``."""
    batch, x, u, dt = _state_and_control(robot, x, u, dt)
    n, nx, nu = robot.nq, robot.nx, robot.nu
    _, bottom = _stage_jacobian(constants(robot), x, u)
    h = dt[:, None, None]
    identity = torch.eye(nx, nx + nu, dtype=x.dtype, device=x.device).expand(x.shape[1], nx, nx + nu)
    d_qd_next = identity[:, n:] + h * bottom  # d qd'/d(x, u)
    d_q_next = identity[:, :n] + h * d_qd_next
    jac = torch.cat((d_q_next, d_qd_next), 1)
    return jac[..., :nx].reshape(*batch, nx, nx), jac[..., nx:].reshape(*batch, nx, nu)
