"""Stage 2: refined pieces are dynamically consistent (our RK4 and Pinocchio's), inside the limits, pieces
that cannot meet the velocity box are refused before ADMM, pieces too close to the scene are rejected."""

import dataclasses

import numpy as np
import pytest
import torch

from sydebo.planner import SegmentSolution, make_query
from sydebo.planner.pieces import too_short
from sydebo.planner.stage2 import clearance, too_close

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
    """Stage 2 checks a refined piece's knots with the query's clearance check: a move that dips the gripper
    3 cm into table_2 between two clear ends is named with the obstacle, clearance and time; a descent whose
    last knot is its lowest (a grasp or placement reaching its contact) is allowed down to that knot."""
    from sydebo.kinematics import inverse_kinematics
    from sydebo.query import MotionSegment
    from sydebo.query.geometry import gripper_rotation

    query = make_query(scene, robot, QUICK, seed=0)
    world, _ = query.initial_state()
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

    def piece(path, checked):
        q = torch.stack(path)
        x = torch.cat((q, torch.zeros_like(q)), -1)
        N = len(path) - 1
        segment = MotionSegment("(test)", "move", "free", q[0], q[-1], x[0, 7:], x[-1, 7:], N, 0.1, 2.0, None, 0.1, 40.0,
                                False, None, checked)
        solution = SegmentSolution(segment, "free", x, torch.zeros(N, 7, dtype=x.dtype), 0.0, "converged", 0.0)
        return dataclasses.replace(solution, clearance=clearance(solution, world, query))

    s = torch.linspace(0.0, 1.0, 6, dtype=high.dtype)
    down = [high + si * (low - high) for si in s]
    dip = piece(down + down[-2::-1], checked=False)
    reason = too_close(dip)
    assert reason is not None and reason.startswith("the gripper comes within -0.03") and "of table_2 at t = 2.50 s" in reason
    assert dip.clearance["clearance"] < -0.03 and dip.clearance["allowed"] == pytest.approx(-0.005)
    assert too_close(piece(down, checked=False)) is None and too_close(piece(down, checked=True)) is None
    clear = piece(down[:3] + down[2::-1], checked=True)  # stays 18 cm above the table
    assert too_close(clear) is None and clear.clearance["clearance"] > 0.15
