"""Contact-force blocks for DDP-ADMM: unilateral normal force and the Coulomb friction cone.

Both act on the contact force lambda that the contact modes carry in the state (component
``"lambda"``, knots 0..N; x_{k+1}'s lambda is the force over interval k). Their residuals join the
result's ``residuals`` under the block name like any other block's.
"""

from __future__ import annotations

import dataclasses

import torch

from ..blocks import BoxBlock, ProjectionBlock, joint_position_box, joint_velocity_box, torque_box

RHO_FORCE = 1e3  # the authors' experimental force block (notes §5.6)
# The friction cone's penalty in contact_blocks. The authors' 1e3 left the dynamics gaps open on the
# Fig. 9 Push segment (defect 2e-2 after 700 ADMM iterations at N = 100, 8e-2 at N = 50, with the first
# DDP-block steps breaking the velocity box); at 10 the gaps stay below 2e-6 and the cone residual
# falls by 1e-7 (docs/contact.md).
RHO_FRICTION = 10.0
DEFAULT_FRICTION = 1.0  # the boxes' friction coefficient in the authors' URDFs (notes §6.3)


@dataclasses.dataclass(frozen=True)
class FrictionConeBlock(ProjectionBlock):
    """{(f_n, f_t): ||f_t||_2 <= mu f_n} (which implies f_n >= 0), the exact Euclidean projection.

    ``normal`` is the index of f_n inside the component; the other entries are tangential. ``mu``: a
    float or per problem ``[B]``.
    """

    mu: float | torch.Tensor = DEFAULT_FRICTION
    normal: int = 0

    def __post_init__(self):
        super().__post_init__()
        mu = torch.as_tensor(self.mu)
        if not torch.isfinite(mu).all() or (mu <= 0).any():
            raise ValueError(f"block {self.name!r}: mu must be finite and > 0, got {self.mu}")

    def project(self, z):
        mu = torch.as_tensor(self.mu, dtype=z.dtype, device=z.device)
        if mu.ndim == 1:
            mu = mu.reshape(-1, *([1] * (z.ndim - 2)))  # per problem, over the knots
        fn = z[..., self.normal]
        tangent = torch.cat((z[..., :self.normal], z[..., self.normal + 1:]), -1)
        ft = tangent.norm(dim=-1)
        inside = ft <= mu * fn
        polar = mu * ft <= -fn
        fn_proj = (fn + mu * ft) / (1 + mu * mu)
        scale = torch.where(ft > 0, mu * fn_proj / ft.clamp_min(1e-300), 0.0)
        new_fn = torch.where(inside, fn, torch.where(polar, 0.0, fn_proj))
        new_t = torch.where((inside | polar)[..., None], torch.where(polar[..., None], 0.0, tangent), scale[..., None] * tangent)
        return torch.cat((new_t[..., :self.normal], new_fn[..., None], new_t[..., self.normal:]), -1)

    def violation(self, z: torch.Tensor) -> torch.Tensor:
        """max(0, ||f_t|| - mu f_n) per knot, ``[B, K]`` (in newtons)."""
        return (z - self.project(z)).norm(dim=-1)


def normal_force_block(name: str, component: str, size: int, normal: int = 0, rho=RHO_FORCE) -> BoxBlock:
    """f_n >= 0 alone (the other force entries free), a box on the contact-force component."""
    lower = torch.full((size,), -float("inf"), dtype=torch.float64)
    lower[normal] = 0.0
    return BoxBlock(name=name, variable="x", component=component, rho=rho, lower=lower, upper=float("inf"))


def contact_blocks(robot, mode: str, mu=DEFAULT_FRICTION, rho_force=RHO_FRICTION, rho_position=1e4, rho_velocity=1e3,
                   rho_torque=1.0) -> list[ProjectionBlock]:
    """The blocks of a contact mode: joint position/velocity and torque boxes with the robot's contact
    limits (tighter torques, notes §9), and for "push" the friction cone of the gripper-box contact.

    "hold" and "throw" carry the grasp wrench as lambda; the grasp is a weld, so no cone applies
    there (the grip force is not modelled).
    """
    if mode not in ("hold", "push", "throw"):
        raise ValueError(f"contact_blocks is for the contact modes 'hold', 'push', 'throw', got {mode!r}")
    limits = robot.contact_limits or robot.planning_limits
    limited = dataclasses.replace(robot, planning_limits=limits)
    blocks: list[ProjectionBlock] = [joint_position_box(limited, rho_position), joint_velocity_box(limited, rho_velocity),
                                     torque_box(limited, rho_torque)]
    if mode == "push":
        blocks.append(FrictionConeBlock(name="friction", variable="x", component="lambda", rho=rho_force, mu=mu))
    return blocks
