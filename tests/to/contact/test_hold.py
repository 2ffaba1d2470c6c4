"""Hold mode: the box welded to the gripper (constrained dynamics against a Pinocchio + numpy KKT
solve, weight balance at rest, drift over an optimised segment) and bad input (a box too heavy)."""

import numpy as np
import pytest
import torch

from sydebo.scenes import BLACK_BOX, RED_BLOCK, BoxBody
from sydebo.spatial import quaternion_to_matrix, rotation_error
from sydebo.to.contact import BOX_TOO_HEAVY, diagnose, hold_problem, solve_contact
from sydebo.robot import load_robot
from sydebo.to import ADMMOptions, DDPOptions, solve_ddp
from sydebo.to.contact import gripper_point

from ..oracles import pinocchio_model

DT = torch.float64
Q_START = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], dtype=DT)
Q_MOVE = torch.tensor([0.4, 0.2, 0.0, 0.2, 0.0, -0.2, 0.3], dtype=DT)
GRASP = [0.0, 0.0, 0.02]


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


def _rest(q):
    return torch.cat((q, torch.zeros(7, dtype=DT)))


def test_weight_balanced_at_rest(robot):
    """Quasi-static torque: nothing moves and lambda is exactly the box's weight (two boxes batched)."""
    problem = hold_problem(robot, torch.stack((_rest(Q_START), _rest(Q_START + 0.1))), None, 10, 0.01,
                           box=[RED_BLOCK, BLACK_BOX], grasp_position=GRASP)
    model, x0 = problem.model, problem.x0
    x1 = model.step(x0, model.quasi_static_control(x0), problem.dt)
    lam = x1[:, problem.layout_slice("x", "lambda")]
    expected = torch.zeros(2, 6, dtype=DT)
    expected[:, 2] = 9.81 * torch.tensor([RED_BLOCK.mass, BLACK_BOX.mass], dtype=DT)
    assert (lam - expected).abs().max() < 1e-6
    assert (x1[:, :model.physical_size] - x0[:, :model.physical_size]).abs().max() < 1e-12


def test_constrained_dynamics_match_pinocchio_kkt(robot):
    """Accelerations and lambda vs the KKT system [M J^T; J 0] built from Pinocchio's M, nle, frame
    Jacobian and classical frame acceleration (the drift), solved in numpy, at perturbed states."""
    import pinocchio as pin

    problem = hold_problem(robot, _rest(Q_START), None, 10, 0.01, box=RED_BLOCK, grasp_position=GRASP)
    model = problem.model
    generator = torch.Generator().manual_seed(3)
    x = problem.x0.repeat(3, 1)
    x[:, :7] += 0.05 * torch.randn(3, 7, generator=generator, dtype=DT)  # violates the constraint a little
    x[:, 7:14] = torch.randn(3, 7, generator=generator, dtype=DT)
    x[:, 21:27] = 0.3 * torch.randn(3, 6, generator=generator, dtype=DT)
    tau = torch.randn(3, 7, generator=generator, dtype=DT) * 5
    rate, lam = model.rate(x[:, :model.physical_size], tau, model._flat_params(x.shape[:1]))

    pmodel, data = pinocchio_model(robot.urdf_path)
    frame = pmodel.getFrameId("wsg_tcp")
    d = np.array(GRASP)
    inertia_body = np.diag(RED_BLOCK.inertia)
    alpha = model.stabilisation
    for i in range(3):
        q, v, tq = x[i, :7].numpy(), x[i, 7:14].numpy(), tau[i].numpy()
        p, quat, vo, wo = x[i, 14:17].numpy(), x[i, 17:21].numpy(), x[i, 21:24].numpy(), x[i, 24:27].numpy()
        pin.forwardKinematics(pmodel, data, q, v, np.zeros(7))
        pin.computeJointJacobians(pmodel, data, q)
        pin.updateFramePlacements(pmodel, data)
        J = pin.getFrameJacobian(pmodel, data, frame, pin.LOCAL_WORLD_ALIGNED)
        acc = pin.getFrameClassicalAcceleration(pmodel, data, frame, pin.LOCAL_WORLD_ALIGNED)
        Rt, pt = data.oMf[frame].rotation, data.oMf[frame].translation
        r = Rt @ d
        w_g = J[3:] @ v
        skew = lambda a: np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])  # noqa: E731
        Jp = J[:3] - skew(r) @ J[3:]
        drift_point = acc.linear + np.cross(acc.angular, r) + np.cross(w_g, np.cross(w_g, r))
        Ro = quaternion_to_matrix(torch.tensor(quat)).numpy()
        Iw = Ro @ inertia_body @ Ro.T
        Marm = pin.crba(pmodel, data, q)
        Marm = np.triu(Marm) + np.triu(Marm, 1).T
        Mfull = np.zeros((13, 13))
        Mfull[:7, :7] = Marm
        Mfull[7:10, 7:10] = RED_BLOCK.mass * np.eye(3)
        Mfull[10:, 10:] = Iw
        F = np.concatenate([tq - pin.nle(pmodel, data, q, v), RED_BLOCK.mass * np.array([0, 0, -9.81]), -np.cross(wo, Iw @ wo)])
        Jc = np.zeros((6, 13))
        Jc[:3, :7], Jc[3:, :7] = -Jp, -J[3:]
        Jc[:, 7:] = np.eye(6)
        err = Ro @ (Rt @ np.eye(3)).T
        phi = np.concatenate([p - (pt + r), 0.5 * np.array([err[2, 1] - err[1, 2], err[0, 2] - err[2, 0], err[1, 0] - err[0, 1]])])
        vel = np.concatenate([v, vo, wo])
        gamma = np.concatenate([drift_point, acc.angular]) - 2 * alpha * Jc @ vel - alpha ** 2 * phi
        kkt = np.block([[Mfull, -Jc.T], [Jc, np.zeros((6, 6))]])
        sol = np.linalg.solve(kkt, np.concatenate([F, gamma]))
        np.testing.assert_allclose(rate[i, 7:14].numpy(), sol[:7], rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(rate[i, 21:27].numpy(), sol[7:13], rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(lam[i].numpy(), sol[13:], rtol=1e-8, atol=1e-8)


def test_held_segment_drift(robot):
    """An optimised hold segment: box-gripper relative velocity <= 1e-3 m/s (and rad/s), pose drift <= 1 mm."""
    problem = hold_problem(robot, _rest(Q_START), _rest(Q_START + Q_MOVE), 50, 0.01, box=BLACK_BOX, grasp_position=GRASP)
    result = solve_ddp(problem)
    assert result.status == ("converged",)
    x = result.x[0]
    layout = problem.state_layout
    point, rotation, point_jac, angular_jac, _, _ = gripper_point(robot, x[:, :7], x[:, 7:14],
                                                                  problem.model.params["grasp_position"].expand(51, 3))
    box_rotation = quaternion_to_matrix(x[:, layout["object_quaternion"]])
    assert (x[:, layout["object_position"]] - point).norm(dim=-1).max() <= 1e-3
    assert rotation_error(box_rotation, rotation).norm(dim=-1).max() <= 1e-3
    relative = x[:, layout["object_linear_velocity"]] - (point_jac @ x[:, 7:14, None])[..., 0]
    relative_w = x[:, layout["object_angular_velocity"]] - (angular_jac @ x[:, 7:14, None])[..., 0]
    assert relative.norm(dim=-1).max() <= 1e-3
    assert relative_w.norm(dim=-1).max() <= 1e-3
    assert (x[:, 7:14].abs().max(0).values > 0.1).any()  # the arm really moved
    assert result.x[..., layout["lambda"]].shape == (1, 51, 6) and torch.isfinite(x[:, layout["lambda"]]).all()


def test_box_too_heavy_gets_a_status(robot):
    heavy = BoxBody.uniform(60.0, (0.2, 0.2, 0.2))
    problem = hold_problem(robot, _rest(Q_START).expand(2, 14), _rest(Q_START + Q_MOVE), 10, 0.05,
                           box=[RED_BLOCK, heavy], grasp_position=GRASP)
    assert diagnose(problem) == (None, BOX_TOO_HEAVY)
    options = ADMMOptions(max_iterations=2, stage1=DDPOptions(max_iterations=5))
    result = solve_contact(problem, options=options)
    assert result.status[1] == BOX_TOO_HEAVY and result.status[0] != BOX_TOO_HEAVY
    assert torch.isfinite(result.x).all() and torch.isfinite(result.u).all()
    assert result.cost[1] == float("inf") and torch.isfinite(result.cost[0])
