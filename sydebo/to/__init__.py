"""Trajectory optimisation: batched DDP and DDP-ADMM (SyDeBO §IV, Algorithm 2).

Pieces, as in Crocoddyl: dynamics model (`models`) -> cost (`costs`) -> problem (`problem`) ->
solver (`ddp`, `admm`, with projection `blocks`) -> result (`result`). See docs/to.md. The contact
modes (hold, push, throw: the `contact` package -- models, modes, blocks, problem builders and the
solve entry point) register in ``MODES``; see docs/contact.md.
"""

from .admm import ADMMOptions, solve_admm
from .blocks import BoxBlock, ProjectionBlock, default_blocks, joint_position_box, joint_velocity_box, torque_box
from .contact import CONTACT_MODES, FrictionConeBlock, HoldModel, PushModel, ThrowModel, contact_blocks, normal_force_block
from .costs import Proximal, QuadraticCost
from .ddp import DDPOptions, solve_ddp
from .models import ArmModel, DynamicsModel, LinearModel
from .problem import MODES, OCProblem
from .result import TOResult
from .warm_start import cubic_warm_start

__all__ = [
    "ADMMOptions", "ArmModel", "BoxBlock", "CONTACT_MODES", "DDPOptions", "DynamicsModel", "FrictionConeBlock",
    "HoldModel", "LinearModel", "MODES", "OCProblem", "ProjectionBlock", "Proximal", "PushModel", "QuadraticCost",
    "TOResult", "ThrowModel", "contact_blocks", "cubic_warm_start", "default_blocks", "joint_position_box", "joint_velocity_box",
    "normal_force_block", "solve_admm", "solve_ddp", "torque_box",
]
