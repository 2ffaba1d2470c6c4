"""Dynamics models of the contact modes: the arm coupled to an object by a holonomic contact constraint.

Generalised velocities v = (qd, nu): the arm's 7 joint rates and the object's velocity nu. With
M = blockdiag(M_arm(q), M_obj), the free forces F = (tau - b(q, qd), F_obj) (b: Coriolis, centrifugal
and gravity torques of the arm; F_obj: gravity, gyroscopic and table friction forces of the object)
and a constraint phi(q, c) = 0 with velocity Jacobian J = [J_arm | J_obj] (object minus gripper),

    M vdot = F + J^T lambda,       J vdot + Jdot v = -2 alpha J v - alpha^2 phi      (Baumgarte)

so lambda = (J M^-1 J^T)^-1 (gamma - J M^-1 F), gamma = -Jdot v - 2 alpha J v - alpha^2 phi (the
contact-space inverse inertia; critically damped drift correction with position and
velocity terms). lambda is the force the gripper applies to the object, in the constraint's frame;
the arm feels -lambda through J_arm^T.

The discrete step is RK4 (or semi-implicit Euler) with zero-order-hold torques. The state carries,
after the physical part (q, qd, object configuration, object velocity), the interval's contact force
lambda (x_{k+1}'s lambda = the RK4-weighted mean (l1 + 2 l2 + 2 l3 + l4) / 6 of the stage forces over
[t_k, t_{k+1}], so knot 0 holds the force given in x0) and mode outputs such as the throw's predicted
landing point. These output components do not influence the dynamics.

Per-problem parameters (object mass, grasp offset, ...) are tensors ``[B or 1, k]``; the solvers call
`take` to follow the problems they iterate on. Jacobians are exact: implicit differentiation of
the constrained dynamics with the analytic RNEA derivatives (`ConstrainedArmModel.rate_jacobian`),
forward-mode AD only for the kinematic and object terms, and the chain rule through the RK4 stages.
Settings (integrator, Baumgarte rate, friction coefficients) are a `ContactConfig`, the model's
``config``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import torch
from torch.func import jvp, vmap

from sydebo import dynamics
from sydebo.config import setting, validate
from sydebo.ballistics import landing_point
from sydebo.kinematics import body_poses
from sydebo.robot import STANDARD_GRAVITY
from sydebo.spatial import constants, least_squares, quaternion_to_matrix, rotation_error

BAUMGARTE_RATE = 50.0  # 1/s: critically damped, time constant 20 ms (2 dt at dt = 0.01)
SLIDING_SPEED = 1e-3  # m/s: Coulomb friction smoothed as v / sqrt(|v|^2 + SLIDING_SPEED^2)


@dataclasses.dataclass(frozen=True)
class ContactConfig:
    """Settings of a contact model (carried by the model: ``problem.model.config``).

    ``integrator``: "rk4" or "euler" (semi-implicit); ``stabilisation``: the Baumgarte rate alpha
    (1/s, >= 0); ``table_friction``: Coulomb coefficient between a pushed box and the table (>= 0);
    ``gripper_friction``: gripper-box coefficient mu of the friction-cone block (> 0, push).
    """

    integrator: Literal["rk4", "euler"] = "rk4"
    stabilisation: float = setting("non_negative", default=BAUMGARTE_RATE)
    table_friction: float = setting("non_negative", default=0.3)
    gripper_friction: float = setting("positive", default=1.0)

    def __post_init__(self):
        validate(self)


def gripper_point(robot, q: torch.Tensor, qd: torch.Tensor, offset: torch.Tensor):
    """A point fixed to the gripper at ``offset`` (TCP frame), for flat samples ``[M, n]``.

    Returns its world position p [M, 3], the TCP rotation [M, 3, 3], the point's linear velocity
    Jacobian J_p [M, 3, n] (column j: z_j x (p - o_j) for the joints j on the TCP's chain, z_j the
    world axis and o_j the origin of joint j), the angular Jacobian J_w [M, 3, n] (column j: z_j) and
    the drift accelerations (Jdot_p qd, Jdot_w qd) [M, 3] each (the accelerations at qdd = 0), in
    closed form: with w_j = sum_{i<j} qd_i z_i (the angular velocity of joint j's parent body) and
    odot_j = sum_{i<j} qd_i z_i x (o_j - o_i) (the velocity of o_j),

        Jdot_w qd = sum_j qd_j w_j x z_j,
        Jdot_p qd = sum_j qd_j [(w_j x z_j) x (p - o_j) + z_j x (J_p qd - odot_j)].
    """
    k = constants(robot)
    spec = robot.frame(robot.tcp_frame)
    rotations, positions = body_poses(robot, q)
    tcp_rotation = rotations[:, spec.body] @ spec.rotation
    point = positions[:, spec.body] + (rotations[:, spec.body] @ spec.translation[:, None])[..., 0] \
        + (tcp_rotation @ offset[..., None])[..., 0]
    chain = list(k.ancestors[spec.body])  # joints moving the TCP, root first
    axes = (rotations[:, chain] @ k.align[chain][:, :, 2:3])[..., 0]  # z_j [M, c, 3]
    origins = positions[:, chain]  # o_j [M, c, 3]
    rates = qd[:, chain, None]  # [M, c, 1]
    arms = point[:, None] - origins
    linear = torch.linalg.cross(axes, arms)  # [M, c, 3]
    spin = rates * axes  # qd_j z_j
    parent_omega = torch.cumsum(spin, 1) - spin  # w_j
    origin_velocity = torch.linalg.cross(parent_omega, origins) - (torch.cumsum(torch.linalg.cross(spin, origins), 1)
                                                                   - torch.linalg.cross(spin, origins))
    point_velocity = (rates * linear).sum(1)
    axis_rate = torch.linalg.cross(parent_omega, axes)  # dz_j/dt
    drift_angular = (rates * axis_rate).sum(1)
    drift_point = (rates * (torch.linalg.cross(axis_rate, arms)
                            + torch.linalg.cross(axes, point_velocity[:, None] - origin_velocity))).sum(1)
    if len(chain) < robot.nq:  # joints off the TCP's chain have zero columns
        scatter = torch.zeros(len(chain), robot.nq, dtype=q.dtype, device=q.device)
        scatter[range(len(chain)), chain] = 1.0
        linear, axes = scatter.mT @ linear, scatter.mT @ axes
    point_jacobian, angular_jacobian = linear.mT, axes.mT
    return point, tcp_rotation, point_jacobian, angular_jacobian, drift_point, drift_angular


@dataclasses.dataclass(frozen=True)
class ObjectTerms:
    """The object's part of the constrained dynamics for flat samples (r constraint rows, k = dim nu)."""

    config_rate: torch.Tensor  # [M, dim c]: dc/dt
    inverse_inertia: torch.Tensor  # [M, k, k]
    force: torch.Tensor  # [M, k] free forces (gravity, gyroscopic, friction)
    arm_jacobian: torch.Tensor  # [M, r, n]
    object_jacobian: torch.Tensor  # [M, r, k]
    violation: torch.Tensor  # [M, r] phi
    drift: torch.Tensor  # [M, r] Jdot v


def _mv(matrix: torch.Tensor, vector: torch.Tensor) -> torch.Tensor:
    """Batched matrix-vector product [M, a, b] x [M, b] -> [M, a]."""
    return (matrix @ vector[..., None])[..., 0]


def _jacobian(function, state: torch.Tensor, held: dict[str, torch.Tensor]) -> torch.Tensor:
    """d function(state, held)/d state for flat samples ``[M, P]`` -> ``[M, out, P]``, the entries of
    ``held`` (``[M, k]`` each) constant: one forward-mode jvp with the P unit directions folded into
    the batch (for maps without the arm's dynamics, which have analytic derivatives)."""
    M, P = state.shape
    basis = torch.eye(P, dtype=state.dtype, device=state.device)[:, None].expand(P, M, P)
    d = vmap(lambda direction: jvp(lambda s: function(s, held), (state,), (direction,))[1])(basis)  # [P, M, out]
    return d.permute(1, 2, 0)


@dataclasses.dataclass(frozen=True)
class _Solution:
    """The constrained dynamics solved at flat samples, with the factorisations for their derivatives."""

    terms: ObjectTerms
    rate: torch.Tensor  # [M, P] d phys/dt
    lam: torch.Tensor  # [M, r]
    factor: torch.Tensor  # [M, n, n] Cholesky factor of M_arm
    arm_mobility: torch.Tensor  # [M, n, r] M_arm^-1 J_arm^T
    obj_mobility: torch.Tensor  # [M, k, r] M_obj^-1 J_obj^T
    contact_inertia: tuple[torch.Tensor, torch.Tensor]  # LU factors of C = J M^-1 J^T [M, r, r]


class ConstrainedArmModel:
    """Base of the contact models (module docstring). Subclasses define the object and the constraint.

    Subclass interface: ``object_config`` / ``object_velocity`` sizes, ``output_names`` with
    ``outputs(phys, params)`` (extra state components computed from the next physical state), and
    ``object_terms(q, qd, c, nu, params) -> ObjectTerms``, ``normalise_config(c)``.
    """

    config_size: int
    velocity_size: int
    constraint_rows: int
    output_size: int = 0

    def __init__(self, robot, params: dict[str, torch.Tensor], config: ContactConfig = ContactConfig()):
        rows = {v.shape[0] for v in params.values()}
        if len(rows - {1}) > 1 or any(v.ndim != 2 for v in params.values()):
            raise ValueError(f"parameters must be [B or 1, k] tensors with one B, got {[tuple(v.shape) for v in params.values()]}")
        self.robot, self.params, self.config = robot, params, config
        self.integrator, self.stabilisation = config.integrator, config.stabilisation
        n = robot.nq
        self.physical_size = 2 * n + self.config_size + self.velocity_size
        self.nx = self.physical_size + self.constraint_rows + self.output_size
        self.nu = robot.nu

    def layout(self) -> dict[str, slice]:
        n = self.robot.nq
        c0 = 2 * n
        v0 = c0 + self.config_size
        l0 = v0 + self.velocity_size
        layout = {"q": slice(0, n), "qd": slice(n, 2 * n), "object_config": slice(c0, v0),
                  "object_velocity": slice(v0, l0), "lambda": slice(l0, l0 + self.constraint_rows)}
        if self.output_size:
            layout["outputs"] = slice(l0 + self.constraint_rows, self.nx)
        return layout

    def take(self, index: torch.Tensor) -> "ConstrainedArmModel":
        """The model of the problems ``index`` (per-problem parameters gathered)."""
        taken = {k: (v if v.shape[0] == 1 else v[index]) for k, v in self.params.items()}
        clone = object.__new__(type(self))
        clone.__dict__.update(self.__dict__, params=taken)
        return clone

    # -- flat helpers -----------------------------------------------------------------------------
    def _flat_params(self, batch: torch.Size) -> dict[str, torch.Tensor]:
        out = {}
        for name, value in self.params.items():
            if value.shape[0] not in (1, batch[0]):
                raise ValueError(f"parameter {name!r} has {value.shape[0]} rows for a batch of {batch[0]} problems")
            shaped = value.reshape(value.shape[0], *([1] * (len(batch) - 1)), value.shape[-1])
            out[name] = shaped.expand(*batch, value.shape[-1]).reshape(-1, value.shape[-1])
        return out

    def _split(self, phys):
        n, c = self.robot.nq, self.config_size
        return phys[:, :n], phys[:, n:2 * n], phys[:, 2 * n:2 * n + c], phys[:, 2 * n + c:]

    def _solve(self, phys: torch.Tensor, tau: torch.Tensor, params) -> _Solution:
        q, qd, c, nu = self._split(phys)
        terms = self.object_terms(q, qd, c, nu, params)
        mass = dynamics.mass_matrix(self.robot, q)
        bias = dynamics.bias_forces(self.robot, q, qd)
        factor = torch.linalg.cholesky(mass)
        arm_free = torch.cholesky_solve((tau - bias)[..., None], factor)[..., 0]
        arm_mobility = torch.cholesky_solve(terms.arm_jacobian.mT, factor)  # M^-1 J_arm^T [M, n, r]
        obj_mobility = terms.inverse_inertia @ terms.object_jacobian.mT  # [M, k, r]
        obj_free = (terms.inverse_inertia @ terms.force[..., None])[..., 0]
        contact_inertia = torch.linalg.lu_factor(terms.arm_jacobian @ arm_mobility + terms.object_jacobian @ obj_mobility)
        velocity = (terms.arm_jacobian @ qd[..., None] + terms.object_jacobian @ nu[..., None])[..., 0]
        alpha = self.stabilisation
        gamma = -terms.drift - 2 * alpha * velocity - alpha * alpha * terms.violation
        free_acc = (terms.arm_jacobian @ arm_free[..., None] + terms.object_jacobian @ obj_free[..., None])[..., 0]
        lam = torch.linalg.lu_solve(*contact_inertia, (gamma - free_acc)[..., None])[..., 0]
        qdd = arm_free + (arm_mobility @ lam[..., None])[..., 0]
        nu_dot = obj_free + (obj_mobility @ lam[..., None])[..., 0]
        return _Solution(terms, torch.cat((qd, qdd, terms.config_rate, nu_dot), -1), lam, factor, arm_mobility,
                         obj_mobility, contact_inertia)

    def rate(self, phys: torch.Tensor, tau: torch.Tensor, params) -> tuple[torch.Tensor, torch.Tensor]:
        """Continuous dynamics of flat samples: (d phys/dt [M, P], lambda [M, r]), P = physical_size."""
        solution = self._solve(phys, tau, params)
        return solution.rate, solution.lam

    def rate_jacobian(self, phys: torch.Tensor, tau: torch.Tensor, params):
        """The continuous dynamics and their exact derivatives at flat samples: (rate [M, P], lambda [M, r],
        d rate/d(phys, tau) [M, P, P + nu], d lambda/d(phys, tau) [M, r, P + nu]).

        Implicit differentiation of the constrained dynamics (as Pinocchio's constraint-dynamics
        derivatives): with the residuals, zero at the solution (qdd, nu_dot, lambda),

            E_arm = RNEA(q, qd, qdd) - tau - J_arm^T lambda                     [n]
            E_obj = nu_dot - M_obj^-1 (F_obj + J_obj^T lambda)                  [k]
            E_c   = J_arm qdd + J_obj nu_dot + Jdot v + 2 alpha J v + alpha^2 phi   [r]

        a variation dp of (phys, tau) gives [M_arm, 0, -J_arm^T; 0, I, -M_obj^-1 J_obj^T; J_arm, J_obj, 0]
        (dqdd, dnu_dot, dlambda) = -dE/dp (qdd, nu_dot, lambda held), solved through the contact-space
        inertia C = J M^-1 J^T of the forward solve:

            C dlambda = J_arm M_arm^-1 R_arm + J_obj R_obj - R_c,
            dqdd = M_arm^-1 (J_arm^T dlambda - R_arm),   dnu_dot = M_obj^-1 J_obj^T dlambda - R_obj,

        R = dE/dp. dRNEA/d(q, qd) is `sydebo.dynamics.rnea_derivatives` (analytic); the kinematic and
        object terms (J, Jdot v, phi, M_obj^-1, F_obj, dc/dt) are differentiated by one forward-mode
        `torch.func.jvp` along the P state directions (folded into the batch), with qdd, nu_dot,
        lambda held fixed: no mass matrix, RNEA or factorisation inside the AD.
        """
        solution = self._solve(phys, tau, params)
        terms, n, c, k, r = solution.terms, self.robot.nq, self.config_size, self.velocity_size, self.constraint_rows
        M, P, nu = phys.shape[0], self.physical_size, self.nu
        q, qd, _, _ = self._split(phys)
        qdd, nu_dot = solution.rate[:, n:2 * n], solution.rate[:, 2 * n + c:]
        alpha = self.stabilisation

        def residuals(state, held):
            sq, sqd, sc, snu = self._split(state)
            t = self.object_terms(sq, sqd, sc, snu, held)
            arm = -_mv(t.arm_jacobian.mT, held["lam"])
            obj = held["nu_dot"] - _mv(t.inverse_inertia, t.force + _mv(t.object_jacobian.mT, held["lam"]))
            velocity = _mv(t.arm_jacobian, sqd) + _mv(t.object_jacobian, snu)
            contact = (_mv(t.arm_jacobian, held["qdd"]) + _mv(t.object_jacobian, held["nu_dot"]) + t.drift
                       + 2 * alpha * velocity + alpha * alpha * t.violation)
            return torch.cat((arm, obj, contact, t.config_rate), -1)

        d = _jacobian(residuals, phys, dict(params, qdd=qdd, nu_dot=nu_dot, lam=solution.lam))  # [M, n + k + r + c, P]
        rnea_q, rnea_qd = dynamics.rnea_derivatives(self.robot, q, qd, qdd)
        zeros = phys.new_zeros
        eye_u = torch.eye(nu, dtype=phys.dtype, device=phys.device).expand(M, nu, nu)
        r_arm = torch.cat((d[:, :n] + torch.cat((rnea_q, rnea_qd, zeros(M, n, P - 2 * n)), -1), -eye_u), -1)
        r_obj = torch.cat((d[:, n:n + k], zeros(M, k, nu)), -1)
        r_c = torch.cat((d[:, n + k:n + k + r], zeros(M, r, nu)), -1)
        arm_solved = torch.cholesky_solve(r_arm, solution.factor)  # M_arm^-1 R_arm
        d_lam = torch.linalg.lu_solve(*solution.contact_inertia, terms.arm_jacobian @ arm_solved
                                      + terms.object_jacobian @ r_obj - r_c)
        d_qd = zeros(M, n, P + nu)  # dq/dt = qd
        d_qd[:, :, n:2 * n] = torch.eye(n, dtype=phys.dtype, device=phys.device)
        d_rate = torch.cat((d_qd, solution.arm_mobility @ d_lam - arm_solved,
                            torch.cat((d[:, n + k + r:], zeros(M, c, nu)), -1), solution.obj_mobility @ d_lam - r_obj), 1)
        return solution.rate, solution.lam, d_rate, d_lam

    def _physical_step(self, phys, tau, dt, params, jacobians: bool = False):
        """One step of the physical state before the configuration is renormalised: (raw next [M, P],
        lambda of the interval [M, r]) and, with ``jacobians``, their derivatives by (phys, tau)
        ``[M, P, P + nu]`` and ``[M, r, P + nu]`` (the chain rule through the RK4 stages, each stage's
        `rate_jacobian` at its own state: exact)."""
        n, c, P = self.robot.nq, self.config_size, self.physical_size
        h = dt[:, None]
        eye = torch.eye(P + self.nu, dtype=phys.dtype, device=phys.device).expand(phys.shape[0], P + self.nu, P + self.nu)
        eye, controls = eye[:, :P], eye[:, P:]  # d phys/d(phys, tau), d tau/d(phys, tau)
        velocities = torch.cat((torch.arange(n, 2 * n), torch.arange(2 * n + c, P))).to(phys.device)
        if self.integrator == "euler":
            rate, lam, d_rate, d_lam = (self.rate_jacobian(phys, tau, params) if jacobians
                                        else (*self.rate(phys, tau, params), None, None))
            velocity = phys[:, velocities] + h * rate[:, velocities]
            qd_next, nu_next = velocity[:, :n], velocity[:, n:]
            q, _, cfg, _ = self._split(phys)
            probe = torch.cat((q, qd_next, cfg, nu_next), -1)
            cfg_rate = self.rate_of_config(probe, params)
            raw = torch.cat((q + h * qd_next, qd_next, cfg + h * cfg_rate, nu_next), -1)
            if not jacobians:
                return raw, lam
            d_velocity = eye[:, velocities] + h[..., None] * d_rate[:, velocities]
            d_probe = torch.cat((eye[:, :n], d_velocity[:, :n], eye[:, 2 * n:2 * n + c], d_velocity[:, n:]), 1)
            d_cfg_rate = _jacobian(self.rate_of_config, probe, params)
            d_raw = torch.cat((eye[:, :n] + h[..., None] * d_velocity[:, :n], d_velocity[:, :n],
                               eye[:, 2 * n:2 * n + c] + h[..., None] * (d_cfg_rate @ d_probe), d_velocity[:, n:]), 1)
            return raw, lam, d_raw, d_lam
        if not jacobians:
            k1, l1 = self.rate(phys, tau, params)
            k2, l2 = self.rate(phys + 0.5 * h * k1, tau, params)
            k3, l3 = self.rate(phys + 0.5 * h * k2, tau, params)
            k4, l4 = self.rate(phys + h * k3, tau, params)
            return phys + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), (l1 + 2 * l2 + 2 * l3 + l4) / 6
        # Stage states by three forward solves, then all four stage derivatives in one batched call.
        k1, _ = self.rate(phys, tau, params)
        k2, _ = self.rate(phys + 0.5 * h * k1, tau, params)
        k3, _ = self.rate(phys + 0.5 * h * k2, tau, params)
        states = torch.cat((phys, phys + 0.5 * h * k1, phys + 0.5 * h * k2, phys + h * k3))
        stacked = self.rate_jacobian(states, tau.repeat(4, 1), {name: v.repeat(4, 1) for name, v in params.items()})
        rates, lams, d_rates, d_lams = (t.chunk(4) for t in stacked)
        sensitivity, d_k, d_l = eye, [], []
        for fraction, d_rate, d_lam in zip((0.5, 0.5, 1.0, None), d_rates, d_lams):
            z = torch.cat((sensitivity, controls), 1)  # d(stage state, tau)/d(phys, tau)
            d_k.append(d_rate @ z)
            d_l.append(d_lam @ z)
            if fraction is not None:
                sensitivity = eye + fraction * h[..., None] * d_k[-1]
        weights = (1.0, 2.0, 2.0, 1.0)
        raw = phys + h / 6 * sum(w * k for w, k in zip(weights, rates))
        d_raw = eye + h[..., None] / 6 * sum(w * d for w, d in zip(weights, d_k))
        return raw, sum(w * l for w, l in zip(weights, lams)) / 6, d_raw, sum(w * d for w, d in zip(weights, d_l)) / 6

    def _post(self, raw, params):
        """The stored part of the next state from the raw physical step: (renormalised physical state
        [M, P], mode outputs [M, output_size])."""
        n, c = self.robot.nq, self.config_size
        phys = torch.cat((raw[:, :2 * n], self.normalise_config(raw[:, 2 * n:2 * n + c]), raw[:, 2 * n + c:]), -1)
        return phys, (self.outputs(phys, params) if self.output_size else raw[:, :0])

    def _flat_step(self, x, u, dt, params):
        raw, lam = self._physical_step(x[:, :self.physical_size], u, dt, params)
        phys, outputs = self._post(raw, params)
        return torch.cat((phys, lam, outputs), -1)

    def _flatten(self, x, u, dt):
        batch = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        dt = torch.as_tensor(dt, dtype=x.dtype, device=x.device)
        batch = torch.broadcast_shapes(batch, dt.shape)
        return (batch, x.expand(*batch, self.nx).reshape(-1, self.nx), u.expand(*batch, self.nu).reshape(-1, self.nu),
                dt.expand(batch).reshape(-1), self._flat_params(batch))

    # -- DynamicsModel ----------------------------------------------------------------------------
    def step(self, x, u, dt):
        batch, x, u, dt, params = self._flatten(x, u, dt)
        return self._flat_step(x, u, dt, params).reshape(*batch, self.nx)

    def linearize(self, x, u, dt):
        """Exact Jacobians of `step`: A [..., nx, nx] (zero columns for lambda and the outputs, which
        do not feed back), B [..., nx, nu]. The raw step's derivatives come from `_physical_step`
        (analytic stage derivatives, `rate_jacobian`); the renormalisation and the outputs (cheap,
        no dynamics) by a forward-mode jvp."""
        batch, x, u, dt, params = self._flatten(x, u, dt)
        P = self.physical_size
        raw, _, d_raw, d_lam = self._physical_step(x[:, :P], u, dt, params, jacobians=True)
        d_post = _jacobian(lambda state, p: torch.cat(self._post(state, p), -1), raw, params)  # [M, P + outputs, P]
        rows = d_post @ d_raw
        columns = torch.cat((rows[:, :P], d_lam, rows[:, P:]), 1)  # [M, nx, P + nu]
        A = x.new_zeros(x.shape[0], self.nx, self.nx)
        A[..., :P] = columns[..., :P]
        return A.reshape(*batch, self.nx, self.nx), columns[..., P:].reshape(*batch, self.nx, self.nu)

    def contact_force(self, x, u):
        """lambda at the knots (x, u) themselves (not the interval mean stored in the state), ``[..., r]``."""
        batch, x, u, _, params = self._flatten(x, u, torch.ones((), dtype=x.dtype, device=x.device))
        return self.rate(x[:, :self.physical_size], u, params)[1].reshape(*batch, self.constraint_rows)

    def quasi_static_control(self, x):
        """Arm torques that hold a state at rest still: tau = b(q, 0) - J_arm^T lambda_static."""
        batch = x.shape[:-1]
        flat = x.reshape(-1, self.nx)
        params = self._flat_params(batch)
        q, qd, c, nu = self._split(flat[:, :self.physical_size])
        terms = self.object_terms(q, torch.zeros_like(qd), c, torch.zeros_like(nu), params)
        lam = self.static_force(terms)
        tau = dynamics.gravity_torques(self.robot, q) - (terms.arm_jacobian.mT @ lam[..., None])[..., 0]
        return tau.reshape(*batch, self.nu)

    # -- subclass hooks -----------------------------------------------------------------------------
    def object_terms(self, q, qd, c, nu, params) -> ObjectTerms:
        raise NotImplementedError

    def rate_of_config(self, phys, params):
        q, qd, c, nu = self._split(phys)
        return self.object_terms(q, qd, c, nu, params).config_rate

    def normalise_config(self, c):
        return c

    def static_force(self, terms: ObjectTerms) -> torch.Tensor:
        """lambda that holds the object at rest (J_obj^T lambda = -F_obj), least squares."""
        return least_squares(terms.object_jacobian.mT, -terms.force[..., None])[..., 0]

    def outputs(self, phys, params):
        raise NotImplementedError


class HoldModel(ConstrainedArmModel):
    """mode "hold": a box welded to the gripper by a 6-D holonomic constraint (the grasp).

    Object state: position p (world, its centre of mass), unit quaternion (w, x, y, z) of its axes,
    linear velocity v and angular velocity w, both in world axes (dquat/dt = 1/2 (0, w) * quat, the
    world-frame formula; the original used the body-frame one with a world w). The constraint holds
    p = p_tcp + R_tcp d and R = R_tcp R_g (grasp offset d, rotation R_g in the TCP frame);
    lambda = (force on the box at its centre, torque), world axes. Gravity acts on arm and box.

    Parameters (``[B or 1, k]``): ``mass`` [1], ``inertia`` [3] (principal, box axes),
    ``grasp_position`` [3], ``grasp_rotation`` [9] (row-major R_g).
    """

    config_size, velocity_size, constraint_rows = 7, 6, 6

    def object_terms(self, q, qd, c, nu, params) -> ObjectTerms:
        mass, inertia = params["mass"], params["inertia"]
        offset, grasp_rotation = params["grasp_position"], params["grasp_rotation"].reshape(-1, 3, 3)
        position, quat = c[:, :3], c[:, 3:]
        velocity, omega = nu[:, :3], nu[:, 3:]
        rotation = quaternion_to_matrix(quat)
        point, tcp_rotation, point_jacobian, angular_jacobian, drift_point, drift_angular = gripper_point(
            self.robot, q, qd, offset)
        world_inertia = rotation @ (inertia[:, :, None] * rotation.mT)
        inverse = torch.zeros(q.shape[0], 6, 6, dtype=q.dtype, device=q.device)
        inverse[:, :3, :3] = torch.eye(3, dtype=q.dtype, device=q.device) / mass[:, :, None]
        inverse[:, 3:, 3:] = rotation @ ((1.0 / inertia)[:, :, None] * rotation.mT)
        gravity = self.robot.gravity.to(q)
        force = torch.cat((mass * gravity, -torch.linalg.cross(omega, (world_inertia @ omega[..., None])[..., 0])), -1)
        w, xyz = quat[:, :1], quat[:, 1:]
        quat_rate = 0.5 * torch.cat((-(omega * xyz).sum(-1, keepdim=True), w * omega + torch.linalg.cross(omega, xyz)), -1)
        arm_jacobian = -torch.cat((point_jacobian, angular_jacobian), 1)
        violation = torch.cat((position - point, rotation_error(rotation, tcp_rotation @ grasp_rotation)), -1)
        drift = -torch.cat((drift_point, drift_angular), -1)
        eye = torch.eye(6, dtype=q.dtype, device=q.device).expand(q.shape[0], 6, 6)
        return ObjectTerms(torch.cat((velocity, quat_rate), -1), inverse, force, arm_jacobian, eye, violation, drift)

    def normalise_config(self, c):
        return torch.cat((c[:, :3], c[:, 3:] / c[:, 3:].norm(dim=-1, keepdim=True)), -1)

    def layout(self):
        layout = super().layout()
        c, v, lam = layout["object_config"].start, layout["object_velocity"].start, layout["lambda"].start
        layout.update(object_position=slice(c, c + 3), object_quaternion=slice(c + 3, c + 7),
                      object_linear_velocity=slice(v, v + 3), object_angular_velocity=slice(v + 3, v + 6),
                      contact_force=slice(lam, lam + 3), contact_torque=slice(lam + 3, lam + 6))
        return layout


class ThrowModel(HoldModel):
    """mode "throw": the hold model during the swing; the box is released at the segment's end.

    Extra state component ``landing`` (x, y): where the box would land on the plane z = target height
    (parameter ``target_height`` [1]) if released at this knot, by the ballistic flight of its centre.
    The goal's ``landing`` is the bin's target point, so the release state is what the optimiser
    chooses (Qf on ``landing``, none on the release q, qd).
    """

    output_size = 2

    def outputs(self, phys, params):
        layout = self.layout()
        return landing_point(phys[:, layout["object_position"]], phys[:, layout["object_linear_velocity"]],
                                 params["target_height"], STANDARD_GRAVITY)

    def layout(self):
        layout = super().layout()
        layout["landing"] = layout.pop("outputs")
        return layout


class PushModel(ConstrainedArmModel):
    """mode "push": a box sliding on the table, pushed at a sticking point contact by the gripper.

    Object state: the box centre (x, y) and its velocity; its yaw stays fixed (the flat gripper face
    resists turning) and the table carries its weight. Table friction: Coulomb on the velocity
    relative to the support, w = v - v_support (a conveyor belt moves; a table: 0),
    -mu m g w/|w|, smoothed as w / sqrt(|w|^2 + SLIDING_SPEED^2). The contact holds the gripper point
    p_tcp + R_tcp d at the box's contact point (p_box + c, z_c); rows in the contact frame
    (n, t, z): n the horizontal push direction, t = z x n. lambda = (f_n, f_t, f_z), the force of the
    gripper on the box: the friction-cone block asks f_n >= 0, |(f_t, f_z)| <= mu f_n.

    Parameters: ``mass`` [1], ``table_friction`` [1], ``pusher_offset`` [3] (TCP frame),
    ``contact_offset`` [2] (world, from the box centre), ``contact_height`` [1], ``push_direction`` [2],
    ``support_velocity`` [2] (world; zero for a table).
    """

    config_size, velocity_size, constraint_rows = 2, 2, 3

    def contact_frame(self, params):
        n = params["push_direction"]
        n = n / n.norm(dim=-1, keepdim=True)
        zero, one = torch.zeros_like(n[:, 0]), torch.ones_like(n[:, 0])
        return torch.stack((torch.stack((n[:, 0], n[:, 1], zero), -1), torch.stack((-n[:, 1], n[:, 0], zero), -1),
                            torch.stack((zero, zero, one), -1)), 1)  # rows n, t, z: [M, 3, 3]

    def object_terms(self, q, qd, c, nu, params) -> ObjectTerms:
        mass = params["mass"]
        point, _, point_jacobian, _, drift_point, _ = gripper_point(self.robot, q, qd, params["pusher_offset"])
        frame = self.contact_frame(params)
        box_point = torch.cat((c + params["contact_offset"], params["contact_height"]), -1)
        slip = nu - params["support_velocity"]
        speed = torch.sqrt((slip * slip).sum(-1, keepdim=True) + SLIDING_SPEED ** 2)
        force = -params["table_friction"] * mass * STANDARD_GRAVITY * slip / speed
        eye2 = torch.eye(2, dtype=q.dtype, device=q.device)
        inverse = eye2 / mass[:, :, None]
        return ObjectTerms(config_rate=nu, inverse_inertia=inverse, force=force,
                           arm_jacobian=-frame @ point_jacobian, object_jacobian=frame[:, :, :2],
                           violation=(frame @ (box_point - point)[..., None])[..., 0],
                           drift=-(frame @ drift_point[..., None])[..., 0])

    def layout(self):
        layout = super().layout()
        layout.update(box_position=layout["object_config"], box_velocity=layout["object_velocity"])
        return layout


__all__ = ["BAUMGARTE_RATE", "ConstrainedArmModel", "ContactConfig", "HoldModel", "ObjectTerms", "PushModel", "ThrowModel",
           "gripper_point"]
