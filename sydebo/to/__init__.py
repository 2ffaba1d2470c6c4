"""Trajectory optimisation: batched DDP and DDP-ADMM (SyDeBO §IV, Algorithm 2).

Pieces, as in Crocoddyl: dynamics model (`models`) -> cost (`costs`) -> problem (`problem`) ->
solver (`ddp`, `admm`, with projection `blocks`) -> result (`result`). See docs/to.md.
"""

from .admm import ADMMOptions, solve_admm
from .blocks import BoxBlock, ProjectionBlock, default_blocks, joint_position_box, joint_velocity_box, torque_box
from .costs import Proximal, QuadraticCost
from .ddp import DDPOptions, solve_ddp
from .models import ArmModel, DynamicsModel, LinearModel
from .problem import MODES, OCProblem
from .result import TOResult

__all__ = [
    "ADMMOptions", "ArmModel", "BoxBlock", "DDPOptions", "DynamicsModel", "LinearModel", "MODES", "OCProblem",
    "ProjectionBlock", "Proximal", "QuadraticCost", "TOResult", "default_blocks", "joint_position_box",
    "joint_velocity_box", "solve_admm", "solve_ddp", "torque_box",
]
