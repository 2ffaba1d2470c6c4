"""The contact modes' `ModeSpec` registrations: "hold", "push", "throw" (models: `.models`).

``OCProblem(robot, x0, x_goal, N, dt, mode="hold")`` uses a default object (the red block held at
the TCP; the large box pushed along +x at the TCP); `.problems` builds problems with the segment's
own object, grasp and contact geometry (passed as the problem's ``model``).

Default weights (diagonals; arm blocks as the free mode's paper weights where the arm has a goal):
* hold: arm as "free" (Q = 1000 / 100, Qf = 1e6 / 1e3); object pose, twist and lambda 0 (the box
  follows the gripper, its goal is implied by the arm's).
* push: the goal is the box's pose: Qf = 1e6 on the box position, 1e3 on its velocity and on qd;
  running: 1 on qd only (a q reference would pull the arm back from the stroke).
* throw: Qf = 1e6 on the landing point, nothing on the release q, qd (the optimiser chooses the
  release); running: 1 on q (toward the nominal release pose), 0.1 on qd.
R: the paper's torque weights everywhere.
"""

from __future__ import annotations

import torch

from ...scenes import LARGE_BOX, RED_BLOCK
from ..problem import MODES, PAPER_Q, PAPER_QF, PAPER_R, ModeSpec
from .models import ContactConfig, HoldModel, PushModel, ThrowModel


def _rows(values, dtype=torch.float64) -> torch.Tensor:
    return torch.tensor(values, dtype=dtype).reshape(1, -1)


def default_hold_parameters() -> dict[str, torch.Tensor]:
    return {"mass": _rows([RED_BLOCK.mass]), "inertia": _rows(RED_BLOCK.inertia),
            "grasp_position": _rows([0.0, 0.0, 0.0]), "grasp_rotation": torch.eye(3, dtype=torch.float64).reshape(1, 9)}


def default_push_parameters() -> dict[str, torch.Tensor]:
    return {"mass": _rows([LARGE_BOX.mass]), "table_friction": _rows([ContactConfig().table_friction]),
            "pusher_offset": _rows([0.0, 0.0, 0.0]),
            "contact_offset": _rows([-LARGE_BOX.size[0] / 2, 0.0]), "contact_height": _rows([0.1]),
            "push_direction": _rows([1.0, 0.0]), "support_velocity": _rows([0.0, 0.0])}


def _on(robot, params):
    return {k: v.to(dtype=robot.dtype, device=robot.device) for k, v in params.items()}


def _diagonal(model, robot, running: dict[str, float], terminal: dict[str, float]):
    layout = model.layout()
    Q = torch.zeros(model.nx, dtype=torch.float64)
    Qf = torch.zeros(model.nx, dtype=torch.float64)
    for weights, target in ((running, Q), (terminal, Qf)):
        for name, value in weights.items():
            target[layout[name]] = value
    if robot.nq != len(PAPER_R):
        raise ValueError(f"the default weights are for a 7-joint arm; robot {robot.name!r} has {robot.nq}: pass Q, R, Qf")
    return Q, torch.tensor(PAPER_R, dtype=torch.float64), Qf


def hold_weights(model, robot):
    return _diagonal(model, robot, {"q": PAPER_Q[0], "qd": PAPER_Q[1]}, {"q": PAPER_QF[0], "qd": PAPER_QF[1]})


def push_weights(model, robot):
    return _diagonal(model, robot, {"qd": 1.0}, {"box_position": 1e6, "box_velocity": 1e3, "qd": 1e3})


def throw_weights(model, robot):
    return _diagonal(model, robot, {"q": 1.0, "qd": 0.1}, {"landing": 1e6})


def _hold_model(robot, integrator):
    return HoldModel(robot, _on(robot, default_hold_parameters()), ContactConfig(integrator))


def _throw_model(robot, integrator):
    params = dict(default_hold_parameters(), target_height=_rows([0.0]))
    return ThrowModel(robot, _on(robot, params), ContactConfig(integrator))


def _push_model(robot, integrator):
    return PushModel(robot, _on(robot, default_push_parameters()), ContactConfig(integrator))


def _spec(make_model, weights):
    return ModeSpec(make_model=make_model, state_layout=lambda robot: make_model(robot, "rk4").layout(),
                    control_layout=lambda robot: {"tau": slice(0, robot.nu)},
                    default_weights=lambda robot: weights(make_model(robot, "rk4"), robot))


CONTACT_MODES = {"hold": _spec(_hold_model, hold_weights), "push": _spec(_push_model, push_weights),
                 "throw": _spec(_throw_model, throw_weights)}
MODES.update(CONTACT_MODES)
