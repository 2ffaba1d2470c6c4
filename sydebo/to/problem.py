"""The optimal-control problem: a batch of B trajectory segments with N knots each.

For each problem b (rows of every tensor), with x = state, u = control::

    minimise  J = sum_{k=0}^{N-1} [ 1/2 ||x_k - x_g||^2_Q + 1/2 ||u_k - u_ref,k||^2_R ] + 1/2 ||x_N - x_g||^2_Qf
    over      x_0..x_N, u_0..u_{N-1}
    s.t.      x_0 = x0,  x_{k+1} = f(x_k, u_k; dt)

There is no dt factor in J, as in the paper's code, so costs compare with its figures. f is one RK4
(the paper's) or Euler step of the mode's dynamics. Constraint sets (joint, torque, contact-force
boxes and cones) are not part of the problem: they are ADMM projection blocks (`sydebo.to.blocks`),
switched on and off per action.

The state layout is named per mode (``state_layout``: component name -> slice of x), so that blocks
and later modes address "q", "qd" or a contact force "lambda" without hard-coded indices. Mode
"free" (arm only) has x = (q, qd), u = tau. The contact modes (hold, push, throw) extend x with the
object's state and the contact force; they register a `ModeSpec` in ``MODES``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import torch

from .costs import QuadraticCost
from .models import ArmModel, DynamicsModel, LinearModel

# Paper-code weights for free motion (notes §5.4/§9), position block then velocity block.
PAPER_Q = (1000.0, 100.0)
PAPER_QF = (1e6, 1e3)
PAPER_R = (0.005, 0.005, 0.007, 0.007, 0.02, 0.02, 0.05)


@dataclasses.dataclass(frozen=True)
class ModeSpec:
    """How an action mode builds its dynamics model, state layout and default weights from a robot."""

    make_model: Callable[[object, str], DynamicsModel]
    state_layout: Callable[[object], dict[str, slice]]
    control_layout: Callable[[object], dict[str, slice]]
    default_weights: Callable[[object], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]  # (Q, R, Qf) diagonals


def _arm_layout(robot) -> dict[str, slice]:
    return {"q": slice(0, robot.nq), "qd": slice(robot.nq, robot.nx)}


def _free_weights(robot):
    nq = robot.nq
    if nq != len(PAPER_R):
        raise ValueError(f"the paper's default weights are for a 7-joint arm; robot {robot.name!r} has {nq}: pass Q, R, Qf")
    Q = torch.tensor([PAPER_Q[0]] * nq + [PAPER_Q[1]] * nq, dtype=torch.float64)
    Qf = torch.tensor([PAPER_QF[0]] * nq + [PAPER_QF[1]] * nq, dtype=torch.float64)
    return Q, torch.tensor(PAPER_R, dtype=torch.float64), Qf


MODES: dict[str, ModeSpec] = {
    "free": ModeSpec(
        make_model=lambda robot, integrator: ArmModel(robot, integrator),
        state_layout=_arm_layout,
        control_layout=lambda robot: {"tau": slice(0, robot.nu)},
        default_weights=_free_weights,
    ),
}


def _as_tensor(value, name: str, dtype, device) -> torch.Tensor:
    try:
        tensor = torch.as_tensor(value, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as error:
        raise ValueError(f"{name} must be a number or tensor, got {type(value).__name__}: {error}") from None
    bad = ~torch.isfinite(tensor)
    if bad.any():
        where = tuple(int(i) for i in bad.nonzero()[0]) if tensor.ndim else ()
        raise ValueError(f"{name} has a non-finite entry at index {where}: {tensor[where].item()}")
    return tensor


def _weight_matrix(value, name: str, n: int, dtype, device) -> torch.Tensor:
    """[n] diagonal, [n, n] full or [B, n, n] per-problem full weights -> [B or 1, n, n], symmetric PSD."""
    W = _as_tensor(value, name, dtype, device)
    if W.ndim == 1 and W.shape == (n,):
        if (W < 0).any():
            raise ValueError(f"{name} diagonal must be non-negative, got {W.tolist()}")
        return torch.diag(W)[None]
    if W.ndim == 2 and W.shape == (n, n):
        W = W[None]
    if W.ndim != 3 or W.shape[1:] != (n, n):
        raise ValueError(f"{name} must have shape [{n}] (diagonal), [{n}, {n}] or [B, {n}, {n}], got {tuple(W.shape)}")
    if not torch.allclose(W, W.mT, rtol=1e-10, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    if (torch.linalg.eigvalsh(W)[..., 0] < -1e-10 * W.abs().amax((-1, -2)).clamp_min(1.0)).any():
        raise ValueError(f"{name} must be positive semi-definite")
    return W


def _batch_size(named_sizes: dict[str, int]) -> int:
    sizes = {s for s in named_sizes.values() if s != 1}
    if len(sizes) > 1:
        detail = ", ".join(f"{k}: {v}" for k, v in named_sizes.items())
        raise ValueError(f"inconsistent batch sizes ({detail}); each must be 1 or the same B")
    return sizes.pop() if sizes else 1


class OCProblem:
    """B optimal-control problems (module docstring): start x0, goal x_goal, N knots of step dt.

    Args:
        robot: a `sydebo.robot.RobotModel` (or None when ``model`` is given).
        x0: start states ``[B, nx]`` or ``[nx]``.
        x_goal: goal states ``[B, nx]`` or ``[nx]``.
        N: number of control intervals (the trajectory has N + 1 states).
        dt: step in seconds, > 0: a float or a ``[B]`` tensor.
        Q, R, Qf: weights, each a diagonal ``[n]``, a full matrix ``[n, n]`` or per problem ``[B, n, n]``.
            Defaults (mode "free"): the paper code's Q = diag(1000 * 1_7, 100 * 1_7),
            Qf = diag(1e6 * 1_7, 1e3 * 1_7), R = diag(0.005, 0.005, 0.007, 0.007, 0.02, 0.02, 0.05).
        u_ref: control reference: a scalar, ``[nu]``, per knot ``[N, nu]`` or ``[B, N, nu]``; default 0.
        integrator: "rk4" (the paper's) or "euler".
        mode: the action mode (``MODES``); "free" is arm-only motion.
        model: a `DynamicsModel` to use instead of the mode's (tests, other systems); then ``robot``
            may be None, Q, R, Qf are required and ``state_layout``/``control_layout`` name the
            components (default {"x": all of x} / {"u": all of u}).

    dtype and device come from ``x0`` when it is a tensor, else from the robot (float64 CPU without one).
    Bad input raises ``ValueError`` naming the argument, the expected shape and the offending entry.
    """

    def __init__(self, robot, x0, x_goal, N: int, dt, Q=None, R=None, Qf=None, u_ref=None,
                 integrator: str = "rk4", mode: str = "free", model: DynamicsModel | None = None,
                 state_layout: dict[str, slice] | None = None, control_layout: dict[str, slice] | None = None):
        if isinstance(x0, torch.Tensor):
            dtype, device = x0.dtype, x0.device
        elif robot is not None:
            dtype, device = robot.dtype, robot.device
        else:
            dtype, device = torch.float64, torch.device("cpu")
        if not dtype.is_floating_point:
            raise ValueError(f"x0 must be a floating-point tensor, got dtype {dtype}")
        if isinstance(N, bool) or not isinstance(N, int) or N < 1:
            raise ValueError(f"N must be a positive int (number of control intervals), got {N!r}")
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; available: {sorted(MODES)}")
        if model is None:
            if robot is None:
                raise ValueError("OCProblem needs a robot (or an explicit dynamics model)")
            if robot.dtype != dtype or robot.device != device:
                robot = robot.to(device=device, dtype=dtype)
            spec = MODES[mode]
            model = spec.make_model(robot, integrator)
            state_layout, control_layout = spec.state_layout(robot), spec.control_layout(robot)
            defaults = spec.default_weights(robot) if (Q is None or R is None or Qf is None) else (None,) * 3
            Q, R, Qf = (d if w is None else w for w, d in zip((Q, R, Qf), defaults))
        else:
            if Q is None or R is None or Qf is None:
                raise ValueError("with an explicit model, Q, R and Qf are required")
            state_layout = state_layout or {"x": slice(0, model.nx)}
            control_layout = control_layout or {"u": slice(0, model.nu)}
        nx, nu = model.nx, model.nu

        x0 = _as_tensor(x0, "x0", dtype, device)
        x_goal = _as_tensor(x_goal, "x_goal", dtype, device)
        for name, value in (("x0", x0), ("x_goal", x_goal)):
            if value.ndim not in (1, 2) or value.shape[-1] != nx:
                raise ValueError(f"{name} must have shape [B, {nx}] or [{nx}], got {tuple(value.shape)}")
        dt = _as_tensor(dt, "dt", dtype, device)
        if dt.ndim > 1:
            raise ValueError(f"dt must be a float or a [B] tensor, got shape {tuple(dt.shape)}")
        if (dt <= 0).any():
            raise ValueError(f"dt must be > 0, got {dt.tolist()}")
        Qm, Rm, Qfm = (_weight_matrix(w, name, n, dtype, device) for w, name, n in ((Q, "Q", nx), (R, "R", nu), (Qf, "Qf", nx)))
        u_ref = _as_tensor(0.0 if u_ref is None else u_ref, "u_ref", dtype, device)
        if u_ref.ndim == 0:
            u_ref = u_ref.expand(nu)
        if u_ref.ndim > 3 or u_ref.shape[-1] != nu or (u_ref.ndim >= 2 and u_ref.shape[-2] not in (1, N)):
            raise ValueError(f"u_ref must be a scalar or have shape [{nu}], [{N}, {nu}] or [B, {N}, {nu}], got {tuple(u_ref.shape)}")
        u_ref = u_ref.reshape(*([1] * (3 - u_ref.ndim)), *u_ref.shape)

        B = _batch_size({"x0": x0.shape[0] if x0.ndim == 2 else 1, "x_goal": x_goal.shape[0] if x_goal.ndim == 2 else 1,
                         "dt": dt.numel() if dt.ndim == 1 else 1, "u_ref": u_ref.shape[0],
                         "Q": Qm.shape[0], "R": Rm.shape[0], "Qf": Qfm.shape[0]})
        self.robot, self.model, self.mode, self.integrator = robot, model, mode, integrator
        self.B, self.N, self.nx, self.nu = B, N, nx, nu
        self.dtype, self.device = dtype, device
        self.state_layout, self.control_layout = state_layout, control_layout
        self.x0 = x0.expand(B, nx).contiguous()
        self.x_goal = x_goal.expand(B, nx).contiguous()
        self.dt = dt.expand(B).contiguous()
        self.cost = QuadraticCost(
            Q=Qm.expand(B, nx, nx).contiguous(), R=Rm.expand(B, nu, nu).contiguous(), Qf=Qfm.expand(B, nx, nx).contiguous(),
            x_goal=self.x_goal, u_ref=u_ref.expand(B, N, nu).contiguous())

    @property
    def horizon(self) -> torch.Tensor:
        """Segment duration N * dt, ``[B]`` seconds."""
        return self.N * self.dt

    def layout_slice(self, variable: str, component: str) -> slice:
        """The slice of x ("x") or u ("u") that holds a named component, e.g. ("x", "qd")."""
        layout = {"x": self.state_layout, "u": self.control_layout}.get(variable)
        if layout is None:
            raise ValueError(f"variable must be 'x' or 'u', got {variable!r}")
        if component not in layout:
            raise ValueError(f"mode {self.mode!r} has no {variable} component {component!r}; it has {sorted(layout)}")
        return layout[component]

    def integration_error(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """How far one step of the model is from two half steps (step doubling), at the worst knot:
        ``[B]``, the inf-norm over the configuration ("q" when the layout has it, else all of x). An
        optimiser may find controls under which a coarse explicit step jumps (a stiff wrist near a
        singular posture: a joint turning 2 rad in one 50 ms RK4 step with slow knots on both sides);
        the trajectory is then consistent with the discrete model but not with the robot. Needs a model
        that integrates over dt (not a discrete `LinearModel`)."""
        if isinstance(self.model, LinearModel):
            raise ValueError("integration_error needs a model that integrates over dt; a LinearModel is discrete")
        x = self.check_trajectory(x, "x", self.N + 1, self.nx)
        u = self.check_trajectory(u, "u", self.N, self.nu)
        part = self.state_layout.get("q", slice(0, self.nx))
        dt = self.dt[:, None]
        with torch.no_grad():
            full = self.model.step(x[:, :-1], u, dt)
            halves = self.model.step(self.model.step(x[:, :-1], u, dt / 2), u, dt / 2)
        return (full - halves)[..., part].abs().amax((1, 2))

    def cost_of(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """J of trajectories x ``[B, N+1, nx]``, u ``[B, N, nu]`` -> ``[B]``."""
        self.check_trajectory(x, "x", self.N + 1, self.nx)
        self.check_trajectory(u, "u", self.N, self.nu)
        return self.cost.value(x, u, augmented=False)

    def check_trajectory(self, value: torch.Tensor, name: str, knots: int, dim: int) -> torch.Tensor:
        """Validate (and broadcast over the batch) a trajectory warm start ``[B, knots, dim]``."""
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"{name} must be a tensor of shape [{self.B}, {knots}, {dim}]")
        if value.ndim == 2:
            value = value[None]
        if value.ndim != 3 or value.shape[0] not in (1, self.B) or value.shape[1:] != (knots, dim):
            raise ValueError(f"{name} must have shape [{self.B}, {knots}, {dim}] (or [{knots}, {dim}]), got {tuple(value.shape)}")
        value = value.to(dtype=self.dtype, device=self.device).expand(self.B, knots, dim)
        if not torch.isfinite(value).all():
            b, k, i = (int(j) for j in (~torch.isfinite(value)).nonzero()[0])
            raise ValueError(f"{name} has a non-finite entry at problem {b}, knot {k}, index {i}")
        return value

    def __repr__(self) -> str:
        return (f"OCProblem(mode={self.mode!r}, B={self.B}, N={self.N}, nx={self.nx}, nu={self.nu}, "
                f"dt={self.dt[0].item() if bool((self.dt == self.dt[0]).all()) else 'per-problem'}, "
                f"integrator={self.integrator!r}, dtype={self.dtype}, device={self.device})")

