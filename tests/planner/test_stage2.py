"""Stage 2: refined pieces are dynamically consistent (our RK4 and Pinocchio's), inside the limits, pieces
that cannot meet the velocity box are refused before ADMM, pieces too close to the scene are rejected."""


import numpy as np
import pytest
import torch

from sydebo.planner import make_query
from sydebo.planner.pieces import too_short
from sydebo.planner.avoidance import Geometries
from sydebo.planner.stage2 import _too_close

from .helpers import QUICK, check_dynamics_per_knot, check_limits


def test_refined_segments_are_dynamically_consistent(refined, robot, pin_model, pin_data):
    check_dynamics_per_knot(refined, robot, pin_model, pin_data)


def test_limits_after_refinement(refined, robot):
    check_limits(refined, robot)
    assert any(key.endswith("/joint_velocity") for key in refined.segments[0].residuals)


def test_segments_too_short_for_the_velocity_box_are_rejected_before_admm(scene, robot):
    """A move that some joint cannot make within qd_max * duration is named, not sent to ADMM."""
    from types import SimpleNamespace

    x0 = torch.zeros(14, dtype=torch.float64)
    goal = x0.clone()
    goal[0] = 2.0  # joint 1: 2 rad at 1 rad/s needs 2 s
    assert too_short(robot, SimpleNamespace(x_goal=goal, N=25, dt=0.1), x0) is None  # 2.5 s
    reason = too_short(robot, SimpleNamespace(x_goal=goal, N=15, dt=0.1), x0)  # 1.5 s
    assert reason is not None and "joint 1 must move 2.000 rad in 1.50 s" in reason and "2.00 s" in reason


def test_refined_pieces_too_close_to_the_scene_are_rejected(scene, robot):
    """Stage 2 checks a refined piece's knots with the collision model, every pair: a move that dips the
    gripper 3 cm into table_2 between two clear ends is named with the link, the obstacle, the distance and
    the time; a descent whose last knot is its lowest (a grasp or placement reaching its contact) keeps no
    less than that knot has, and is allowed."""
    from sydebo.kinematics import inverse_kinematics
    from sydebo.query import MotionSegment
    from sydebo.query.geometry import gripper_rotation

    query = make_query(scene, robot, QUICK, seed=0)
    world, _ = query.initial_state()
    geometries = Geometries(query)
    table = next(t for t in scene.tables if t.name == "table_2")

    def ik(z, seed=None):
        pose = np.eye(4)
        pose[:3, :3] = gripper_rotation((0.0, 0.0, -1.0), (1.0, 0.0, 0.0))  # pointing down
        pose[:3, 3] = (0.1, -0.45, z)
        target = torch.from_numpy(query.base_inverse @ pose)
        result = inverse_kinematics(robot, target, robot.tcp_frame, q_seed=seed, position_tolerance=1e-4, rotation_tolerance=1e-3)
        assert bool(result.success)
        return result.q

    high = ik(table.top_z + 0.3)
    low = ik(table.top_z - 0.03, seed=high)

    def check(path):
        q = torch.stack(path)
        N = len(path) - 1
        segment = MotionSegment("(test)", "move", "free", q[0], q[-1], torch.zeros(7, dtype=q.dtype), torch.zeros(7, dtype=q.dtype),
                                N, 0.1, 2.0, None, 0.1, 40.0, False, None, True)
        record, inside = geometries(segment, world, None).check(q, 0.005)
        return (record if bool(inside.any()) else None), record

    s = torch.linspace(0.0, 1.0, 6, dtype=high.dtype)
    down = [high + si * (low - high) for si in s]
    close, record = check(down + down[-2::-1])
    assert close is not None and close["obstacle"] == "table_2" and close["t"] == pytest.approx(2.5)
    assert close["part"].startswith("wsg_50") and close["clearance"] < -0.03 and close["allowed"] == 0.005
    reason = _too_close(close)
    assert reason.startswith(f"{close['part']} comes within -") and "of table_2 at t = 2.50 s" in reason
    assert "5.0 mm required" in reason
    close, record = check(down)  # ends in the table: allowed no deeper than its last knot
    assert close is None and record["allowed"] == pytest.approx(record["clearance"], abs=1e-9)
    close, record = check(down[:3] + down[2::-1])  # stays 18 cm above the table
    assert close is None and record["clearance"] > 0.1
