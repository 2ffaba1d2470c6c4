"""ADMM projection blocks: a convex set for one named component of the state or the control.

A block is (name, variable "x" or "u", component of the problem's layout, penalty rho, projection).
DDP-ADMM (`sydebo.to.admm`) adds rho/2 ||S x - xbar + w||^2 for every block with rho > 0 and
projects S x + w onto the block's set; rho = 0 switches the block off (stage 1 of the paper). New
constraint kinds (the contact-force blocks of the contact modes: normal force >= 0, friction cone)
subclass `ProjectionBlock` and implement `project`; nothing else in the solver changes.
"""

from __future__ import annotations

import dataclasses

import torch

# The paper code's penalties (notes §5.5/§9): positions, velocities, torques.
RHO_POSITION, RHO_VELOCITY, RHO_TORQUE = 1e4, 1e3, 1.0


@dataclasses.dataclass(frozen=True)
class ProjectionBlock:
    """Base class: ``project(z)`` maps ``[B, K, k]`` (K knots, k = size of the component) onto the set.

    ``rho`` is a float or a ``[k]`` tensor (per-component penalties, e.g. the contact ADMM's scaled
    velocity weights). Knots: a state block acts on x_0..x_N, a control block on u_0..u_{N-1}.
    """

    name: str
    variable: str  # "x" or "u"
    component: str  # a key of the problem's state_layout / control_layout
    rho: float | torch.Tensor

    def __post_init__(self):
        if self.variable not in ("x", "u"):
            raise ValueError(f"block {self.name!r}: variable must be 'x' or 'u', got {self.variable!r}")
        rho = torch.as_tensor(self.rho)
        if not torch.isfinite(rho).all() or (rho < 0).any():
            raise ValueError(f"block {self.name!r}: rho must be finite and >= 0, got {self.rho}")

    @property
    def active(self) -> bool:
        return bool((torch.as_tensor(self.rho) > 0).any())

    def rho_vector(self, size: int, dtype, device) -> torch.Tensor:
        rho = torch.as_tensor(self.rho, dtype=dtype, device=device)
        if rho.ndim == 1 and rho.shape[0] != size:
            raise ValueError(f"block {self.name!r}: rho has {rho.shape[0]} entries, the component has {size}")
        return rho.expand(size)

    def with_rho(self, rho) -> "ProjectionBlock":
        return dataclasses.replace(self, rho=rho)

    def project(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def proximal_knots(self, w: torch.Tensor) -> torch.Tensor | None:
        """[B, K, 1] bool: the knots where the DDP block gets this block's proximal term, given the scaled
        dual w ``[B, K, k]``; None: every knot (a box). A block whose set most knots are far inside (the
        linearised collision block) returns the knots its projection has moved, so it does not damp the others."""
        return None

    def check_inside(self, z: torch.Tensor, what: str, tol: float = 1e-9) -> None:
        """Raise ValueError naming the first problem/entry of z ``[B, k]`` that lies outside the set."""
        gap = (z - self.project(z[:, None])[:, 0]).abs()
        if (gap > tol).any():
            b, i = (int(j) for j in (gap > tol).nonzero()[0])
            raise ValueError(f"{what} of problem {b} violates block {self.name!r} at {self.component}[{i}] = "
                             f"{z[b, i].item():.6g} (distance to the set {gap[b, i].item():.3g})")


@dataclasses.dataclass(frozen=True)
class BoxBlock(ProjectionBlock):
    """lower <= z <= upper elementwise; bounds are ``[k]`` or per problem ``[B, k]``. Projection = clamp."""

    lower: torch.Tensor | float = -float("inf")
    upper: torch.Tensor | float = float("inf")

    def __post_init__(self):
        super().__post_init__()
        lower, upper = torch.as_tensor(self.lower), torch.as_tensor(self.upper)
        if torch.isnan(lower).any() or torch.isnan(upper).any() or (lower > upper).any():
            raise ValueError(f"block {self.name!r}: need lower <= upper, got {self.lower} and {self.upper}")

    def project(self, z):
        lower = torch.as_tensor(self.lower, dtype=z.dtype, device=z.device)
        upper = torch.as_tensor(self.upper, dtype=z.dtype, device=z.device)
        if lower.ndim == 2:
            lower = lower[:, None]
        if upper.ndim == 2:
            upper = upper[:, None]
        return torch.maximum(torch.minimum(z, upper), lower)


def _symmetric_box(name, variable, component, bound, rho):
    bound = torch.as_tensor(bound)
    return BoxBlock(name=name, variable=variable, component=component, rho=rho, lower=-bound, upper=bound)


def joint_position_box(robot, rho=RHO_POSITION) -> BoxBlock:
    """|q| <= q_max from the robot's planning limits (data/robots/*_limits.yaml)."""
    return _symmetric_box("joint_position", "x", "q", robot.planning_limits.q_max, rho)


def joint_velocity_box(robot, rho=RHO_VELOCITY) -> BoxBlock:
    """|qd| <= qd_max from the robot's planning limits."""
    return _symmetric_box("joint_velocity", "x", "qd", robot.planning_limits.qd_max, rho)


def torque_box(robot, rho=RHO_TORQUE) -> BoxBlock:
    """|tau| <= tau_max from the robot's planning limits."""
    return _symmetric_box("torque", "u", "tau", robot.planning_limits.tau_max, rho)


def default_blocks(robot, rho_position=RHO_POSITION, rho_velocity=RHO_VELOCITY, rho_torque=RHO_TORQUE) -> list[BoxBlock]:
    """The free-motion blocks of the paper: joint-position, joint-velocity and torque boxes."""
    return [joint_position_box(robot, rho_position), joint_velocity_box(robot, rho_velocity), torque_box(robot, rho_torque)]
