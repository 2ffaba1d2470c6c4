"""Plans and scenes made by hand for the simulator's tests."""

import numpy as np
import torch

from sydebo.dynamics import rk4_step, rnea
from sydebo.scenes import scene_from_dict
from sydebo.trajectory import Segment

Q_HOME = np.array([0.0, 0.3, 0.0, -1.2, 0.0, 1.0, 0.0])
Q_GOAL = np.array([0.8, 0.6, -0.4, -0.8, 0.5, 1.2, 0.6])
ROBOT_BASE = (0.0, 0.0, 0.7645)
TABLE_TOP = 0.736


def quintic(q0, q1, duration, t):
    s = np.clip(t / duration, 0, 1)[:, None]
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    return q0 + (q1 - q0) * p, (q1 - q0) * dp, (q1 - q0) * ddp


def planned_segment(robot, q0, q1, duration, t0=0.0, dt=0.01, action="(move iiwa a b)", qd0=None, **kwargs):
    """What a trajectory optimiser returns: torques from inverse dynamics of a quintic (held over each
    interval) and the states they produce on the planning model (RK4), so the segment is
    dynamically consistent."""
    t = np.arange(0.0, duration + dt / 2, dt)
    q, qd, qdd = quintic(q0, q1, duration, t)
    tau = rnea(robot, torch.from_numpy(q), torch.from_numpy(qd), torch.from_numpy(qdd)).numpy()
    tau = 0.5 * (tau[:-1] + tau[1:])
    x = torch.from_numpy(np.r_[q0, np.zeros(7) if qd0 is None else qd0])[None]
    states = [x]
    for k in range(len(t) - 1):
        x = rk4_step(robot, x, torch.from_numpy(tau[k])[None], dt)
        states.append(x)
    states = torch.cat(states).numpy()
    return Segment(action, t0 + t, states[:, :7], states[:, 7:], tau, **kwargs)


def robot_and_tables(*tables, boxes, sorting, name="hand_made", bins=(), belt=None):
    """A scene of the robot on its table plus ``tables`` (dicts of `scene_from_dict`)."""
    data = {"name": name, "robot": {"name": "iiwa", "model": "iiwa7", "position": list(ROBOT_BASE), "yaw": 0.0,
                                    "reach": 0.8},
            "tables": [{"name": "robot_table", "role": "robot", "centre": [0.0, 0.0], "size": [0.3, 0.3],
                        "top_z": TABLE_TOP}, *tables],
            "bins": list(bins), "boxes": list(boxes), "sorting": sorting}
    if belt is not None:
        data["belt"] = belt
    return scene_from_dict(data)


def small_scene(box_xyz=(0.0, -0.9, 0.821)):
    """The robot on its table and one box on a small table of its own (its top under the box)."""
    x, y, z = box_xyz
    return robot_and_tables(
        {"name": "table_0", "role": "init", "centre": [x, y], "size": [0.08, 0.08], "top_z": z - 0.085},
        boxes=[{"name": "box_0", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [x, y, z]}],
        sorting={"red": ["table_0"], "black": []}, name="one_box")


BELT_TOP = 0.746
BELT_VELOCITY = (0.0, 0.033, 0.0)


def belt_scene(box_y=-0.5):
    """The robot and one red block resting on a belt like the paper's (0.033 m/s along +y)."""
    return robot_and_tables(
        boxes=[{"name": "box_0", "colour": "red", "size": [0.06, 0.06, 0.17], "position": [0.6, box_y, BELT_TOP + 0.085]}],
        sorting={"red": [], "black": []}, name="one_box_on_a_belt",
        belt={"name": "belt", "centre": [0.6, 0.0], "size": [0.4, 10.0], "top_z": BELT_TOP, "velocity": list(BELT_VELOCITY)})
