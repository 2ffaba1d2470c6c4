"""The trajectory-optimisation segments of the paper's experiments, shared by the notebooks and tests.

`fig9_move_problem` is the free-motion ("Move") segment of the Fig. 9 residual experiment
(docs/to.md, "Checks"): a joint-space move (paper size 100 knots, 1 s) whose unconstrained (stage-1) DDP solution breaks the
robot's joint-velocity and torque boxes, so that DDP-ADMM has active constraints to enforce.
`reach_problem` is a gentler reach that stays inside every box (the tracking notebook's segment).
`fig9_push_problem` is the Fig. 9 "Push" segment (docs/contact.md): the gripper pushes the large box
along its approach axis; stage 1 leans on the box outside the friction cone, so DDP-ADMM has the
cone (and, on its first iterations, the velocity box) to enforce.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..kinematics import frame_pose
from ..robot import RobotModel
from ..scenes import LARGE_BOX
from .contact import push_problem
from .problem import OCProblem

# Start and goal joint positions (rad) of the Fig. 9 Move segment, both at rest.
FIG9_MOVE_START = (2.0, 0.2, 0.0, -1.5, 0.0, 0.5, 0.0)
FIG9_MOVE_GOAL = (2.75, 1.0, 0.0, -0.5, 0.0, 1.5, 0.0)
# A reach from a bent home pose to a goal in front of the robot, both at rest (docs/to.md, "IIWA7 reach").
REACH_START = (0.0, 0.3, 0.0, -1.2, 0.0, 0.8, 0.0)
REACH_GOAL = (0.8, 0.6, -0.4, -0.9, 0.5, 1.0, 0.3)
# The Fig. 9 Push stroke: the arm at rest with the TCP's approach axis level, against the large box's
# rear face (box centre half a box depth ahead of the TCP).
FIG9_PUSH_START = (0.0, 0.7, 0.0, -1.3, 0.0, -0.6, 0.0)


def rest_state(q: Sequence[float], dtype: torch.dtype = torch.float64, device="cpu") -> torch.Tensor:
    """The state x = (q, 0) [14] of the arm at rest at joint positions ``q`` (rad)."""
    q = torch.as_tensor(q, dtype=dtype, device=device)
    return torch.cat([q, torch.zeros_like(q)])


def fig9_move_problem(robot: RobotModel, N: int = 100, dt: float = 0.01) -> OCProblem:
    """The Fig. 9 Move segment: ``N`` knots ``dt`` seconds apart (paper size: N = 100, dt = 0.01 s).

    A smaller N at the same dt asks for the same move in less time: at N = 30 (0.3 s) the stage-1
    solution breaks the velocity and the torque boxes, as at N = 100. (Keeping 1 s on a coarser grid
    instead leaves the torque box inactive: at N = 30, dt = 1/30 s only the velocity box is violated.)
    """
    return OCProblem(robot, rest_state(FIG9_MOVE_START, robot.dtype, robot.device),
                     rest_state(FIG9_MOVE_GOAL, robot.dtype, robot.device), N, dt)


def reach_problem(robot: RobotModel, N: int = 100, dt: float = 0.01) -> OCProblem:
    """The reach `REACH_START` -> `REACH_GOAL`: ``N`` knots ``dt`` seconds apart."""
    return OCProblem(robot, rest_state(REACH_START, robot.dtype, robot.device),
                     rest_state(REACH_GOAL, robot.dtype, robot.device), N, dt)


def fig9_push_problem(robot: RobotModel, N: int = 100, dt: float = 0.01, travel: float = 0.15) -> OCProblem:
    """The Fig. 9 Push segment: from `FIG9_PUSH_START` at rest the large box (`sydebo.scenes.LARGE_BOX`,
    centre 0.09 m ahead of the TCP along its approach axis on the table) is pushed ``travel`` metres
    along that axis in ``N`` knots ``dt`` seconds apart (paper size N = 100, dt = 0.01 s). The box's
    target is ``problem.x_goal[:, problem.layout_slice("x", "box_position")]``.
    """
    q = torch.as_tensor(FIG9_PUSH_START, dtype=robot.dtype, device=robot.device)
    pose = frame_pose(robot, q, robot.tcp_frame)
    direction = pose[:2, 0] / pose[:2, 0].norm()
    box = pose[:2, 3] + LARGE_BOX.size[0] / 2 * direction
    return push_problem(robot, rest_state(FIG9_PUSH_START, robot.dtype, robot.device), box, box + travel * direction,
                        N, dt, box=LARGE_BOX)
