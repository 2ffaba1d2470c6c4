"""The contact modes of the trajectory optimiser: the arm coupled to a box (SyDeBO §IV-B).

Where each piece lives, in the order a contact segment is built and solved:

* `models`: the dynamics -- `ConstrainedArmModel` (arm + object + holonomic contact, the contact force
  λ from the contact-space inertia J M⁻¹ Jᵀ with Baumgarte stabilisation) and its modes `HoldModel`
  (the box held by the gripper), `ThrowModel` (held, then released on a ballistic flight) and
  `PushModel` (a box sliding on its support with Coulomb friction, pushed by the gripper);
  `ContactConfig` (integrator, Baumgarte rate, friction coefficients).
* `modes`: their registration as optimiser modes (``OCProblem(..., mode="hold")``) with default weights.
* `blocks`: the DDP-ADMM blocks of a contact mode (contact limits, the friction cone).
* `problems`: `hold_problem`, `push_problem`, `throw_problem` (a query segment's box, grasp and targets
  as an `OCProblem` batch) and `diagnose` (which problems cannot succeed, and why).
* `solve`: `solve_contact`, DDP-ADMM on a contact batch with a status, not a NaN, for the rest.

See docs/contact.md.
"""

from .blocks import DEFAULT_FRICTION, RHO_FRICTION, FrictionConeBlock, contact_blocks, normal_force_block
from .models import BAUMGARTE_RATE, ConstrainedArmModel, ContactConfig, HoldModel, PushModel, ThrowModel, gripper_point
from .modes import CONTACT_MODES
from .problems import (BOX_TOO_HEAVY, TARGET_BEHIND_BOX, TARGET_OUT_OF_RANGE, diagnose, hold_problem, push_problem,
                       throw_problem, throw_range_bound)
from .solve import solve_contact, subproblem

__all__ = [
    "BAUMGARTE_RATE", "BOX_TOO_HEAVY", "CONTACT_MODES", "ConstrainedArmModel", "ContactConfig", "DEFAULT_FRICTION",
    "FrictionConeBlock", "HoldModel", "PushModel", "RHO_FRICTION", "TARGET_BEHIND_BOX", "TARGET_OUT_OF_RANGE",
    "ThrowModel", "contact_blocks", "diagnose", "gripper_point", "hold_problem", "normal_force_block", "push_problem",
    "solve_contact", "subproblem", "throw_problem", "throw_range_bound",
]
