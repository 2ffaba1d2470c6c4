"""Contact models' derivatives against independent references: the analytic linearisation (implicit
differentiation of the constrained dynamics, RK4 chain rule) vs reverse-mode autograd of the step,
and the closed-form gripper drift Jdot qd vs forward-mode AD of the kinematics module's Jacobian."""

import pytest
import torch
from torch.func import jvp

from sydebo.scenes import BLACK_BOX, LARGE_BOX
from sydebo.spatial import skew
from sydebo.to.contact import ContactConfig, hold_problem, push_problem, throw_problem
from sydebo.kinematics import frame_jacobian, frame_pose
from sydebo.robot import load_robot
from sydebo.to.contact import gripper_point

DT = torch.float64
Q_HOLD = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0], dtype=DT)
Q_PUSH = torch.tensor([0.0, 0.7, 0.0, -1.3, 0.0, -0.6, 0.0], dtype=DT)


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa7")


def _rest(q):
    return torch.cat((q, torch.zeros(7, dtype=DT)))


def _problem(robot, mode, integrator):
    config = ContactConfig(integrator=integrator)
    if mode == "hold":
        return hold_problem(robot, _rest(Q_HOLD).expand(2, 14), None, 3, 0.02, box=[BLACK_BOX, LARGE_BOX],
                            grasp_position=[[0.0, 0.0, 0.02], [0.01, -0.02, 0.05]], config=config)
    if mode == "throw":
        return throw_problem(robot, _rest(Q_HOLD).expand(2, 14), [[1.5, 0.0, 0.0], [1.2, 0.4, 0.2]], 3, 0.02,
                             config=config)
    pose = frame_pose(robot, Q_PUSH, "wsg_tcp")
    direction = pose[:2, 0] / pose[:2, 0].norm()
    box = pose[:2, 3] + 0.09 * direction
    # "push_belt": the box slides on a moving support (a conveyor belt), per problem, across the push
    support = [[0.0, 0.033], [0.02, -0.05]] if mode == "push_belt" else None
    return push_problem(robot, _rest(Q_PUSH).expand(2, 14), box, box + 0.1 * direction, 3, 0.02, config=config,
                        support_velocity=support)


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
@pytest.mark.parametrize("mode", ["hold", "push", "push_belt", "throw"])
def test_linearize_matches_autograd(robot, mode, integrator):
    """A, B of a [2 problems, 2 knots] batch at random states off the constraint manifold, moving,
    with random torques, vs torch.autograd.functional.jacobian (reverse mode) of `step`."""
    problem = _problem(robot, mode, integrator)
    model = problem.model
    generator = torch.Generator().manual_seed(7)
    x = problem.x0[:, None].repeat(1, 2, 1) + 0.03 * torch.randn(2, 2, model.nx, generator=generator, dtype=DT)
    x[..., 7:14] = torch.randn(2, 2, 7, generator=generator, dtype=DT)
    u = model.quasi_static_control(problem.x0)[:, None].repeat(1, 2, 1) + 3 * torch.randn(2, 2, 7, generator=generator, dtype=DT)
    dt = problem.dt[:, None]
    A, B = model.linearize(x, u, dt)
    assert A.shape == (2, 2, model.nx, model.nx) and B.shape == (2, 2, model.nx, model.nu)
    A_ref, B_ref = _autodiff_jacobians(model, x, u, dt)
    assert (A - A_ref).abs().max() <= 1e-10 * A_ref.abs().max()
    assert (B - B_ref).abs().max() <= 1e-10 * B_ref.abs().max()
    assert A[..., model.layout()["lambda"]].abs().max() == 0  # lambda does not feed back


def _autodiff_jacobians(model, x, u, dt):
    """Forward-mode AD of the whole `step` (through every RK4 stage, CRBA, RNEA, the factorisations):
    the nx + nu unit directions folded into a [B, K, nx + nu] batch, one jvp."""
    D = model.nx + model.nu
    eye = torch.eye(D, dtype=DT)

    def fold(t):
        return t[:, :, None].expand(*t.shape[:2], D, t.shape[-1]).contiguous()

    _, columns = jvp(lambda xx, uu: model.step(xx, uu, dt[..., None]), (fold(x), fold(u)),
                     (eye[:, :model.nx].expand(*x.shape[:2], D, model.nx).contiguous(),
                      eye[:, model.nx:].expand(*x.shape[:2], D, model.nu).contiguous()))
    columns = columns.mT  # [B, K, nx, D]
    return columns[..., :model.nx], columns[..., model.nx:]


def test_gripper_drift_matches_autodiff_of_the_kinematics(robot):
    """Closed-form point Jacobian and Jdot qd vs frame_jacobian (kinematics module) and a jvp of it."""
    generator = torch.Generator().manual_seed(0)
    q = torch.randn(6, 7, generator=generator, dtype=DT)
    qd = torch.randn(6, 7, generator=generator, dtype=DT)
    offset = 0.1 * torch.randn(6, 3, generator=generator, dtype=DT)

    def reference(qq):
        pose, jac = frame_pose(robot, qq, "wsg_tcp"), frame_jacobian(robot, qq, "wsg_tcp")
        arm = (pose[..., :3, :3] @ offset[..., None])[..., 0]
        return jac[..., :3, :] - skew(arm) @ jac[..., 3:, :], jac[..., 3:, :], pose[..., :3, 3] + arm, pose[..., :3, :3]

    point_jac, angular_jac, point, rotation = reference(q)
    _, (drift_point, drift_angular) = jvp(lambda qq: tuple((j @ qd[..., None])[..., 0] for j in reference(qq)[:2]), (q,), (qd,))
    ours = gripper_point(robot, q, qd, offset)
    for value, expected in zip(ours, (point, rotation, point_jac, angular_jac, drift_point, drift_angular)):
        torch.testing.assert_close(value, expected, rtol=1e-12, atol=1e-12)


def test_belt_friction_acts_on_the_slip_relative_to_the_support(robot):
    """A box at rest on a belt moving at v is dragged along it with the full Coulomb force μ m g (smoothed);
    one moving with the belt feels none; a static support (the default) gives the old friction −μ m g ν/|ν|."""
    belt = torch.tensor([0.0, 0.033], dtype=DT)
    problem = push_problem(robot, _rest(Q_PUSH).expand(3, 14), torch.zeros(2), torch.tensor([0.1, 0.0]), 3, 0.02,
                           support_velocity=torch.stack((belt, belt, torch.zeros(2, dtype=DT))), direction=[1.0, 0.0])
    model = problem.model
    nu = torch.stack((torch.zeros(2, dtype=DT), belt, torch.tensor([0.3, 0.0], dtype=DT)))
    q = Q_PUSH.expand(3, 7)
    terms = model.object_terms(q, torch.zeros(3, 7, dtype=DT), torch.zeros(3, 2, dtype=DT), nu, model.params)
    weight = LARGE_BOX.mass * 9.81 * ContactConfig().table_friction
    smoothing = 0.033 / (0.033**2 + 1e-6) ** 0.5  # the SLIDING_SPEED smoothing at 33 mm/s slip
    torch.testing.assert_close(terms.force[0], torch.tensor([0.0, weight * smoothing], dtype=DT), rtol=1e-12, atol=1e-12)
    assert terms.force[1].abs().max() == 0.0
    torch.testing.assert_close(terms.force[2], torch.tensor([-weight * 0.3 / (0.09 + 1e-6) ** 0.5, 0.0], dtype=DT),
                               rtol=1e-12, atol=1e-12)
    default = push_problem(robot, _rest(Q_PUSH), torch.zeros(2), torch.tensor([0.1, 0.0]), 3, 0.02).model
    assert default.params["support_velocity"].abs().max() == 0.0
