"""Dynamics models of the contact modes: the arm coupled to an object by a holonomic contact constraint.

Generalised velocities v = (qd, nu): the arm's 7 joint rates and the object's velocity nu. With
M = blockdiag(M_arm(q), M_obj), the free forces F = (tau - b(q, qd), F_obj) (b: Coriolis, centrifugal
and gravity torques of the arm; F_obj: gravity, gyroscopic and table friction forces of the object)
and a constraint phi(q, c) = 0 with velocity Jacobian J = [J_arm | J_obj] (object minus gripper),

    M vdot = F + J^T lambda,       J vdot + Jdot v = -2 alpha J v - alpha^2 phi      (Baumgarte)

so lambda = (J M^-1 J^T)^-1 (gamma - J M^-1 F), gamma = -Jdot v - 2 alpha J v - alpha^2 phi (the
contact-space inverse inertia of the issue; critically damped drift correction with position and
velocity terms). lambda is the force the gripper applies to the object, in the constraint's frame;
the arm feels -lambda through J_arm^T.

The discrete step is RK4 (or semi-implicit Euler) with zero-order-hold torques. The state carries,
after the physical part (q, qd, object configuration, object velocity), the interval's contact force
lambda (x_{k+1}'s lambda = the RK4-weighted mean (l1 + 2 l2 + 2 l3 + l4) / 6 of the stage forces over
[t_k, t_{k+1}], so knot 0 holds the force given in x0) and mode outputs such as the throw's predicted
landing point. These output components do not influence the dynamics.

Per-problem parameters (object mass, grasp offset, ...) are tensors ``[B or 1, k]``; the solvers call
`take` to follow the problems they iterate on. Jacobians are exact: forward-mode AD (`torch.func.jvp`)
of the step along all physical-state and control directions at once, the directions folded into the
batch (one batched call per linearisation).
"""

from __future__ import annotations

import dataclasses

import torch
from torch.func import jvp

from sydebo import dynamics
from sydebo.kinematics import frame_jacobian, frame_pose

TCP_FRAME = "wsg_tcp"
BAUMGARTE_RATE = 50.0  # 1/s: critically damped, time constant 20 ms (2 dt at dt = 0.01)
SLIDING_SPEED = 1e-3  # m/s: Coulomb friction smoothed as v / sqrt(|v|^2 + SLIDING_SPEED^2)
GRAVITY = 9.81


def skew(v: torch.Tensor) -> torch.Tensor:
    """[..., 3] -> [..., 3, 3] cross-product matrices."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    return torch.stack((torch.stack((zero, -z, y), -1), torch.stack((z, zero, -x), -1),
                        torch.stack((-y, x, zero), -1)), -2)


def quaternion_to_matrix(quat: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (w, x, y, z) ``[..., 4]`` (normalised here) -> rotations ``[..., 3, 3]``."""
    w, x, y, z = (quat / quat.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack((
        torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
        torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
        torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1)), -2)


def matrix_to_quaternion(rotation: torch.Tensor) -> torch.Tensor:
    """Rotations ``[..., 3, 3]`` -> unit quaternions (w, x, y, z) with w >= 0 (Shepperd's method)."""
    m = rotation
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = torch.stack((
        torch.stack((1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1),
        torch.stack((m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - trace, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]), -1),
        torch.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - trace, m[..., 1, 2] + m[..., 2, 1]), -1),
        torch.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 + 2 * m[..., 2, 2] - trace), -1),
    ), -2)
    pivots = torch.stack((trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]), -1).argmax(-1)
    quat = torch.gather(candidates, -2, pivots[..., None, None].expand(*pivots.shape, 1, 4))[..., 0, :]
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return quat * torch.where(quat[..., :1] < 0, -1.0, 1.0)


def rotation_error(rotation: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """sin(angle) * axis of rotation @ target^T in world axes, ``[..., 3]``: smooth, = the angle error when small."""
    e = rotation @ target.transpose(-1, -2)
    return 0.5 * torch.stack((e[..., 2, 1] - e[..., 1, 2], e[..., 0, 2] - e[..., 2, 0], e[..., 1, 0] - e[..., 0, 1]), -1)


def gripper_point(robot, q: torch.Tensor, qd: torch.Tensor, offset: torch.Tensor):
    """A point fixed to the gripper at ``offset`` (TCP frame), for flat samples ``[M, n]``.

    Returns its world position [M, 3], the TCP rotation [M, 3, 3], the point's linear velocity
    Jacobian J_p = J_v - [R offset]x J_w [M, 3, n], the angular Jacobian J_w [M, 3, n], and the drift
    accelerations (Jdot_p qd, Jdot_w qd) [M, 3] each (the accelerations at qdd = 0).
    """
    def jacobians(qq):
        pose = frame_pose(robot, qq, TCP_FRAME)
        jac = frame_jacobian(robot, qq, TCP_FRAME)
        arm = (pose[..., :3, :3] @ offset[..., None])[..., 0]
        point_jacobian = jac[..., :3, :] - skew(arm) @ jac[..., 3:, :]
        return point_jacobian, jac[..., 3:, :], pose[..., :3, 3] + arm, pose[..., :3, :3]

    def rates(qq):
        point_jacobian, angular_jacobian, _, _ = jacobians(qq)
        return (point_jacobian @ qd[..., None])[..., 0], (angular_jacobian @ qd[..., None])[..., 0]

    point_jacobian, angular_jacobian, position, rotation = jacobians(q)
    _, (drift_point, drift_angular) = jvp(rates, (q.contiguous(),), (qd.contiguous(),))
    return position, rotation, point_jacobian, angular_jacobian, drift_point, drift_angular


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

    def __init__(self, robot, params: dict[str, torch.Tensor], integrator: str = "rk4",
                 stabilisation: float = BAUMGARTE_RATE):
        if integrator not in ("rk4", "euler"):
            raise ValueError(f"integrator must be 'rk4' or 'euler', got {integrator!r}")
        if stabilisation < 0:
            raise ValueError(f"stabilisation must be >= 0, got {stabilisation}")
        rows = {v.shape[0] for v in params.values()}
        if len(rows - {1}) > 1 or any(v.ndim != 2 for v in params.values()):
            raise ValueError(f"parameters must be [B or 1, k] tensors with one B, got {[tuple(v.shape) for v in params.values()]}")
        self.robot, self.params, self.integrator, self.stabilisation = robot, params, integrator, stabilisation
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

    def rate(self, phys: torch.Tensor, tau: torch.Tensor, params) -> tuple[torch.Tensor, torch.Tensor]:
        """Continuous dynamics of flat samples: (d phys/dt [M, n_phys], lambda [M, r])."""
        q, qd, c, nu = self._split(phys)
        terms = self.object_terms(q, qd, c, nu, params)
        mass = dynamics.mass_matrix(self.robot, q)
        bias = dynamics.bias_forces(self.robot, q, qd)
        factor = torch.linalg.cholesky(mass)
        arm_free = torch.cholesky_solve((tau - bias)[..., None], factor)[..., 0]
        arm_mobility = torch.cholesky_solve(terms.arm_jacobian.mT, factor)  # M^-1 J_arm^T [M, n, r]
        obj_mobility = terms.inverse_inertia @ terms.object_jacobian.mT  # [M, k, r]
        obj_free = (terms.inverse_inertia @ terms.force[..., None])[..., 0]
        contact_inertia = terms.arm_jacobian @ arm_mobility + terms.object_jacobian @ obj_mobility
        velocity = (terms.arm_jacobian @ qd[..., None] + terms.object_jacobian @ nu[..., None])[..., 0]
        alpha = self.stabilisation
        gamma = -terms.drift - 2 * alpha * velocity - alpha * alpha * terms.violation
        free_acc = (terms.arm_jacobian @ arm_free[..., None] + terms.object_jacobian @ obj_free[..., None])[..., 0]
        lam = torch.linalg.solve(contact_inertia, gamma - free_acc)
        qdd = arm_free + (arm_mobility @ lam[..., None])[..., 0]
        nu_dot = obj_free + (obj_mobility @ lam[..., None])[..., 0]
        return torch.cat((qd, qdd, terms.config_rate, nu_dot), -1), lam

    def _physical_step(self, phys, tau, dt, params):
        if self.integrator == "euler":
            rate, lam = self.rate(phys, tau, params)
            n, c = self.robot.nq, self.config_size
            velocity = torch.cat((phys[:, n:2 * n], phys[:, 2 * n + c:]), -1) + dt[:, None] * torch.cat(
                (rate[:, n:2 * n], rate[:, 2 * n + c:]), -1)
            qd_next, nu_next = velocity[:, :n], velocity[:, n:]
            q, _, cfg, _ = self._split(phys)
            probe = torch.cat((q, qd_next, cfg, nu_next), -1)
            cfg_rate = self.rate_of_config(probe, params)
            nxt = torch.cat((q + dt[:, None] * qd_next, qd_next, cfg + dt[:, None] * cfg_rate, nu_next), -1)
            return self._normalised(nxt), lam
        h = dt[:, None]
        k1, l1 = self.rate(phys, tau, params)
        k2, l2 = self.rate(phys + 0.5 * h * k1, tau, params)
        k3, l3 = self.rate(phys + 0.5 * h * k2, tau, params)
        k4, l4 = self.rate(phys + h * k3, tau, params)
        nxt = phys + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return self._normalised(nxt), (l1 + 2 * l2 + 2 * l3 + l4) / 6

    def _normalised(self, phys):
        n, c = self.robot.nq, self.config_size
        return torch.cat((phys[:, :2 * n], self.normalise_config(phys[:, 2 * n:2 * n + c]), phys[:, 2 * n + c:]), -1)

    def _flat_step(self, x, u, dt, params):
        phys, lam = self._physical_step(x[:, :self.physical_size], u, dt, params)
        parts = [phys, lam]
        if self.output_size:
            parts.append(self.outputs(phys, params))
        return torch.cat(parts, -1)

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
        batch, x, u, dt, params = self._flatten(x, u, dt)
        M, n_phys, nu = x.shape[0], self.physical_size, self.nu
        D = n_phys + nu
        eye = torch.eye(D, dtype=x.dtype, device=x.device)
        tangent_x = torch.zeros(M, D, self.nx, dtype=x.dtype, device=x.device)
        tangent_x[..., :n_phys] = eye[:, :n_phys]
        tangent_u = eye[:, n_phys:].expand(M, D, nu)
        rep = lambda t: t[:, None].expand(M, D, *t.shape[1:]).reshape(M * D, *t.shape[1:]).contiguous()  # noqa: E731
        params_rep = {k: rep(v) for k, v in params.items()}
        _, columns = jvp(lambda xx, uu: self._flat_step(xx, uu, rep(dt), params_rep), (rep(x), rep(u)),
                         (tangent_x.reshape(M * D, self.nx), tangent_u.reshape(M * D, nu).contiguous()))
        columns = columns.reshape(M, D, self.nx).mT  # [M, nx, D]
        A = torch.zeros(M, self.nx, self.nx, dtype=x.dtype, device=x.device)
        A[..., :n_phys] = columns[..., :n_phys]
        return A.reshape(*batch, self.nx, self.nx), columns[..., n_phys:].reshape(*batch, self.nx, nu)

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
        return torch.linalg.lstsq(terms.object_jacobian.mT, -terms.force[..., None]).solution[..., 0]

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


def ballistic_landing(position: torch.Tensor, velocity: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
    """Where a point released at ``position`` with ``velocity`` (world, ``[..., 3]``) crosses the plane
    z = ``height`` (``[..., 1]``) on its way down, ``[..., 2]`` (x, y). If it never reaches that height
    the apex is used (the discriminant is clamped at 0), so the result stays finite."""
    vz = velocity[..., 2:3]
    discriminant = (vz * vz + 2 * GRAVITY * (position[..., 2:3] - height)).clamp_min(1e-12)
    flight = (vz + torch.sqrt(discriminant)) / GRAVITY
    return position[..., :2] + velocity[..., :2] * flight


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
        return ballistic_landing(phys[:, layout["object_position"]], phys[:, layout["object_linear_velocity"]],
                                 params["target_height"])

    def layout(self):
        layout = super().layout()
        layout["landing"] = layout.pop("outputs")
        return layout


class PushModel(ConstrainedArmModel):
    """mode "push": a box sliding on the table, pushed at a sticking point contact by the gripper.

    Object state: the box centre (x, y) and its velocity; its yaw stays fixed (the flat gripper face
    resists turning) and the table carries its weight. Table friction: Coulomb, -mu m g v/|v|,
    smoothed as v / sqrt(|v|^2 + SLIDING_SPEED^2). The contact holds the gripper point
    p_tcp + R_tcp d at the box's contact point (p_box + c, z_c); rows in the contact frame
    (n, t, z): n the horizontal push direction, t = z x n. lambda = (f_n, f_t, f_z), the force of the
    gripper on the box: the friction-cone block asks f_n >= 0, |(f_t, f_z)| <= mu f_n.

    Parameters: ``mass`` [1], ``table_friction`` [1], ``pusher_offset`` [3] (TCP frame),
    ``contact_offset`` [2] (world, from the box centre), ``contact_height`` [1], ``push_direction`` [2].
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
        speed = torch.sqrt((nu * nu).sum(-1, keepdim=True) + SLIDING_SPEED ** 2)
        force = -params["table_friction"] * mass * GRAVITY * nu / speed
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


__all__ = ["BAUMGARTE_RATE", "ConstrainedArmModel", "HoldModel", "ObjectTerms", "PushModel", "ThrowModel",
           "ballistic_landing", "gripper_point", "matrix_to_quaternion", "quaternion_to_matrix", "rotation_error",
           "skew"]
