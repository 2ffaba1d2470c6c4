"""Collision avoidance in DDP-ADMM: a toy problem against scipy's SLSQP, the linearised block's projection
against SLSQP's, pair selection, bad input."""

import numpy as np
import pytest
import scipy.optimize
import torch

from sydebo.collision import CollisionError, ObstacleSet, load_collision_model, signed_distances
from sydebo.to import ADMMOptions, LinearModel, OCProblem, solve_ddp
from sydebo.to.collision_block import (CollisionConstraint, LinearisedCollision, collision_constraint, required_distances,
                                       solve_admm_avoiding)

F64 = torch.float64
MARGIN = 0.005
START = (-0.6, 0.6, 0.0, -1.2, 0.0, 1.0, 0.0)
GOAL = (0.6, 0.6, 0.0, -1.2, 0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def model(robot):
    return load_collision_model(robot, torch.eye(4, dtype=F64))


def joint_steps(N=2):
    """q_{k+1} = q_k + u_k from START, cost 1/2 sum ||u_k||^2 + 1/2 1e3 ||q_N - GOAL||^2: the unconstrained
    optimum moves every joint by equal steps, so its middle knot swings the gripper across the front."""
    eye = torch.eye(7, dtype=F64)
    return OCProblem(None, torch.tensor(START, dtype=F64), torch.tensor(GOAL, dtype=F64), N, 1.0,
                     Q=torch.zeros(7, dtype=F64), R=torch.ones(7, dtype=F64), Qf=torch.full((7,), 1e3, dtype=F64),
                     model=LinearModel(eye, eye), state_layout={"q": slice(0, 7)})


def block_in_the_way(model, q_middle):
    """A 12 x 12 x 10 cm box under the gripper's base at the middle knot q_middle ``[7]``, its top 1 cm below
    the centre of the base's sphere cover."""
    spheres = [s for s, part in enumerate(model.sphere_part) if part == "wsg_50_base"]
    to = dict(dtype=F64, device=q_middle.device)
    centre = model.sphere_centres(q_middle)[spheres].mean(0) + torch.tensor([0.0, 0.0, -0.06], **to)
    return ObstacleSet(("block",), centre[None], torch.eye(3, **to)[None], torch.tensor([[0.12, 0.12, 0.1]], **to))


def two_knot_solves(model):
    """The two-knot problem with a box under the gripper at the free optimum's middle knot: (DDP's free
    solution, the sequential convex programming solve, its constraint, SLSQP's best of 6 starts on the same
    discretised problem)."""
    problem = joint_steps()
    free = solve_ddp(problem)
    obstacles = block_in_the_way(model, free.x[0, 1])
    pairs = model.pairs(obstacles)
    assert float(signed_distances(model, obstacles, pairs, free.x[0, 1]).min()) < -0.03  # the free optimum collides
    constraint = collision_constraint(model, obstacles, pairs, free.x[0], margin=MARGIN)
    result = solve_admm_avoiding(problem, [], constraint, ADMMOptions(max_iterations=500), x_init=free.x, u_init=free.u)

    def rollout(u):
        return torch.tensor(START, dtype=F64) + torch.cumsum(torch.as_tensor(u, dtype=F64).reshape(2, 7), 0)

    def cost(u):
        u = np.asarray(u).reshape(2, 7)
        return 0.5 * (u ** 2).sum() + 0.5e3 * ((rollout(u)[-1].numpy() - GOAL) ** 2).sum()

    def gradient(u):
        u = np.asarray(u).reshape(2, 7)
        end = 1e3 * (rollout(u)[-1].numpy() - GOAL)
        return (u + end).reshape(-1)  # both steps move the end

    def distances(u):
        return (signed_distances(model, obstacles, pairs, rollout(u)) - MARGIN).reshape(-1).numpy()

    def distance_jacobian(u):
        _, jacobian = signed_distances(model, obstacles, pairs, rollout(u), jacobian=True)  # [2, P, 7]
        jacobian = jacobian.numpy()
        rows = np.zeros((2, jacobian.shape[1], 2, 7))
        rows[0, :, 0], rows[1, :, 0], rows[1, :, 1] = jacobian[0], jacobian[1], jacobian[1]
        return rows.reshape(2 * jacobian.shape[1], 14)

    # the problem has several local optima (the gripper passes the box on either side): SLSQP from 6 starts
    starts = free.u[0].reshape(-1).numpy() + np.random.default_rng(0).normal(0.0, 0.05, (6, 14))
    solves = [scipy.optimize.minimize(cost, start, jac=gradient, method="SLSQP", options={"maxiter": 500, "ftol": 1e-12},
                                      constraints=[{"type": "ineq", "fun": distances, "jac": distance_jacobian}])
              for start in starts]
    reference = min((solve for solve in solves if solve.success), key=lambda solve: solve.fun)
    assert distances(reference.x).min() > -1e-8
    return free, result, constraint, reference


def test_a_two_knot_problem_keeps_the_margin(model):
    free, result, constraint, reference = two_knot_solves(model)
    assert result.status == ("converged",)
    assert float(constraint.violation(result.x[:, :, :7]).max()) <= 2e-4
    assert float(result.cost[0]) > float(free.cost[0]) * 1.02  # the margin costs something


@pytest.mark.xfail(strict=True, reason="the linearisation at the free optimum, where the gripper's cover is 4 cm "
                   "inside the box, sends the arm round the box's far side: cost 2.13 against SLSQP's 0.373 "
                   "(docs/collision.md, Limits)")
def test_a_two_knot_problem_costs_what_slsqp_finds(model):
    _, result, _, reference = two_knot_solves(model)
    assert abs(float(result.cost[0]) - reference.fun) <= 0.01 * reference.fun


def test_the_linearised_projection_is_the_nearest_point_of_the_polyhedron(model):
    problem = joint_steps(N=4)
    free = solve_ddp(problem)
    obstacles = block_in_the_way(model, free.x[0, 2])
    pairs = model.pairs(obstacles)
    constraint = collision_constraint(model, obstacles, pairs, free.x[0], margin=MARGIN)
    q = free.x[:, :, :7]
    block = constraint.linearised(q)
    assert isinstance(block, LinearisedCollision)
    moving = block.rows.any(-1)[0]
    assert moving.any() and not moving.all()
    z = q + 0.05 * torch.sin(torch.arange(7, dtype=F64))  # a point off the linearisation point
    projected = block.project(z)
    assert torch.equal(projected[0, ~moving], z[0, ~moving])  # knots without rows are left where they are
    for knot in moving.nonzero().squeeze(1).tolist():
        rows = block.rows[0, knot]
        A, b, target = block.A[0, knot][rows].numpy(), block.b[0, knot][rows].numpy(), z[0, knot].numpy()
        reference = scipy.optimize.minimize(lambda y: 0.5 * ((y - target) ** 2).sum(), target, jac=lambda y: y - target,
                                            constraints=[{"type": "ineq", "fun": lambda y: A @ y - b, "jac": lambda y: A}],
                                            method="SLSQP", options={"ftol": 1e-14, "maxiter": 200})
        assert reference.success
        y = projected[0, knot].numpy()
        assert (A @ y - b).min() > -1e-4  # inside the polyhedron, to 0.1 mm (the regularised dual on near-parallel rows)
        # as near to z as SLSQP's projection, to the dual solve's regularisation (1e-6 of the rows' scale)
        assert np.linalg.norm(y - target) <= np.linalg.norm(reference.x - target) * 1.01 + 1e-6
    # ADMM adds the block's proximal term only where the projection has moved a knot
    assert torch.equal(block.proximal_knots(projected - z)[0, :, 0], (projected - z).abs().amax(-1)[0] > 0)


def test_required_distances_relax_only_pairs_in_contact_at_the_ends():
    start = torch.tensor([0.1, 0.002, 0.1, -0.004])
    end = torch.tensor([0.1, 0.1, 0.003, 0.2])
    assert required_distances(start, end, 0.005).tolist() == pytest.approx([0.005, 0.002, 0.003, -0.004])


def test_pairs_beyond_reach_are_left_out_unless_kept(model):
    problem = joint_steps()
    free = solve_ddp(problem)
    obstacles = block_in_the_way(model, free.x[0, 1])
    pairs = model.pairs(obstacles)
    distance = signed_distances(model, obstacles, pairs, free.x[0]).amin(0)
    constraint = collision_constraint(model, obstacles, pairs, free.x[0], reach=0.05)
    assert len(constraint.pairs.part) == int((distance < MARGIN + 0.05).sum()) < len(pairs.part)
    far = distance >= MARGIN + 0.05
    kept = collision_constraint(model, obstacles, pairs, free.x[0], reach=0.05, keep=far)
    assert len(kept.pairs.part) == len(pairs.part)


def test_bad_collision_constraints_are_reported(model):
    obstacles = block_in_the_way(model, torch.tensor(START, dtype=F64))
    pairs = model.pairs(obstacles)
    q = torch.tensor([START, GOAL], dtype=F64)
    with pytest.raises(CollisionError, match="margin must be >= 0"):
        collision_constraint(model, obstacles, pairs, q, margin=-0.001)
    with pytest.raises(CollisionError, match="reach must be >= 0"):
        collision_constraint(model, obstacles, pairs, q, reach=-1.0)
    with pytest.raises(CollisionError, match="required distances must be finite"):
        CollisionConstraint(model, obstacles, pairs, torch.zeros(3, dtype=F64))
    with pytest.raises(CollisionError, match="rho must be > 0"):
        CollisionConstraint(model, obstacles, pairs, torch.zeros(len(pairs.part), dtype=F64), rho=0.0)


@pytest.mark.gpu
def test_cuda_solve_equals_the_cpu_one(robot):
    """The two-knot solve with the model, obstacles and problem on CUDA ends where the CPU's does."""
    results = []
    for device in ("cpu", "cuda"):
        model = load_collision_model(robot.to(device=device), torch.eye(4, dtype=F64, device=device))
        eye = torch.eye(7, dtype=F64, device=device)
        problem = OCProblem(None, torch.tensor(START, dtype=F64, device=device), torch.tensor(GOAL, dtype=F64, device=device),
                            2, 1.0, Q=torch.zeros(7, dtype=F64, device=device), R=torch.ones(7, dtype=F64, device=device),
                            Qf=torch.full((7,), 1e3, dtype=F64, device=device), model=LinearModel(eye, eye),
                            state_layout={"q": slice(0, 7)})
        free = solve_ddp(problem)
        obstacles = block_in_the_way(model, free.x[0, 1])
        constraint = collision_constraint(model, obstacles, model.pairs(obstacles), free.x[0], margin=MARGIN)
        results.append(solve_admm_avoiding(problem, [], constraint, ADMMOptions(max_iterations=500), x_init=free.x,
                                           u_init=free.u))
    cpu, cuda = results
    assert cuda.x.device.type == "cuda" and cuda.status == cpu.status
    assert (cuda.x.cpu() - cpu.x).abs().max() <= 1e-8
