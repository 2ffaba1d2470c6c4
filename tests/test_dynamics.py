"""Batched torch dynamics against Pinocchio built from the same URDF (the independent oracle)."""

import numpy as np
import pytest
import torch

from sydebo import dynamics

pinocchio = pytest.importorskip("pinocchio")

RELATIVE = 1e-9


def _relative_error(actual, expected) -> float:
    actual, expected = np.asarray(actual), np.asarray(expected)
    return float(np.abs(actual - expected).max() / max(np.abs(expected).max(), 1e-12))


def _symmetric(upper):
    return np.triu(upper) + np.triu(upper, 1).T


def test_rnea_mass_matrix_bias_and_forward_dynamics(robot, pin_model, pin_data, random_states):
    q, qd, qdd, tau = random_states
    ours = {
        "rnea": dynamics.rnea(robot, q, qd, qdd),
        "mass": dynamics.mass_matrix(robot, q),
        "bias": dynamics.bias_forces(robot, q, qd),
        "gravity": dynamics.gravity_torques(robot, q),
        "aba": dynamics.forward_dynamics(robot, q, qd, tau),  # articulated-body algorithm (no graph)
        "crba": dynamics.forward_dynamics(robot, q.clone().requires_grad_(), qd, tau).detach(),  # graph path
    }
    worst = dict.fromkeys(ours, 0.0)
    for k in range(len(q)):
        qk, vk, ak, tk = q[k].numpy(), qd[k].numpy(), qdd[k].numpy(), tau[k].numpy()
        pin_aba = pinocchio.aba(pin_model, pin_data, qk, vk, tk)
        expected = {
            "rnea": pinocchio.rnea(pin_model, pin_data, qk, vk, ak),
            "mass": _symmetric(pinocchio.crba(pin_model, pin_data, qk)),
            "bias": pinocchio.nonLinearEffects(pin_model, pin_data, qk, vk),
            "gravity": pinocchio.computeGeneralizedGravity(pin_model, pin_data, qk),
            "aba": pin_aba,
            "crba": pin_aba,
        }
        for name in ours:
            worst[name] = max(worst[name], _relative_error(ours[name][k].numpy(), expected[name]))
    assert max(worst.values()) <= RELATIVE, worst


def _write_tree_robot(folder):
    """A 6-joint tree (two bodies with two children each), tilted axes, off-centre inertias."""
    links = ['<link name="base"/>']
    joints = []
    spec = [("a", "base", "0 0 0.1", "0 0 0", "0 0 1"), ("b", "a", "0.1 0 0.2", "0.3 0 0", "0 1 0"),
            ("c", "b", "0 0.2 0.1", "0 0.5 0.2", "1 0 0"), ("d", "a", "-0.1 0.05 0.2", "0 0 1", "0.6 0 0.8"),
            ("e", "d", "0.1 0.1 0.1", "0.2 0.1 0", "0 0 1"), ("f", "d", "0 -0.1 0.2", "0 0 0", "0 1 0")]
    for j, (child, parent, xyz, rpy, axis) in enumerate(spec):
        links.append(f'<link name="{child}"><inertial><origin xyz="0.0{j} 0.02 0.05" rpy="0.1 -0.2 0.3"/>'
                     f'<mass value="{1 + 0.3 * j}"/><inertia ixx="0.02" iyy="0.03" izz="0.015" ixy="0.001" '
                     'ixz="-0.002" iyz="0.0015"/></inertial></link>')
        joints.append(f'<joint name="j{j}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                      f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
                      '<limit lower="-3" upper="3" effort="50" velocity="5"/></joint>')
    path = folder / "tree.urdf"
    path.write_text("\n".join(['<robot name="tree">', *links, *joints, "</robot>"]))
    (folder / "tree_limits.yaml").write_text("free_motion:\n  q_max: 3.0\n  qd_max: 5.0\n  tau_max: 50.0\n")
    return path


def test_forward_dynamics_of_a_branched_tree_matches_pinocchio(tmp_path):
    """The ABA's and the world-frame derivatives' bookkeeping for several children per body and several
    leaves (the arm is a chain): joints on different branches do not act on each other."""
    from sydebo.robot import load_robot

    path = _write_tree_robot(tmp_path)
    tree = load_robot(str(path))
    assert tree.parents == (-1, 0, 1, 0, 3, 3)
    model = pinocchio.buildModelFromUrdf(str(path))
    data = model.createData()
    generator = torch.Generator().manual_seed(3)
    q, qd, tau = (torch.randn(40, 6, generator=generator, dtype=torch.float64) * s for s in (1.5, 2.0, 5.0))
    aba = dynamics.forward_dynamics(tree, q, qd, tau)
    crba = dynamics.forward_dynamics(tree, q.clone().requires_grad_(), qd, tau).detach()
    expected = np.stack([pinocchio.aba(model, data, q[k].numpy(), qd[k].numpy(), tau[k].numpy()) for k in range(40)])
    assert _relative_error(aba, expected) <= RELATIVE
    assert _relative_error(crba, expected) <= RELATIVE
    d_q, d_qd = dynamics.rnea_derivatives(tree, q, qd, tau)
    fd_q = dynamics.forward_dynamics_derivatives(tree, q, qd, tau)[1]
    for k in range(0, 40, 7):
        pinocchio.computeRNEADerivatives(model, data, q[k].numpy(), qd[k].numpy(), tau[k].numpy())
        assert _relative_error(d_q[k], data.dtau_dq) <= RELATIVE and _relative_error(d_qd[k], data.dtau_dv) <= RELATIVE
        pinocchio.computeABADerivatives(model, data, q[k].numpy(), qd[k].numpy(), tau[k].numpy())
        assert _relative_error(fd_q[k], data.ddq_dq) <= RELATIVE
    assert float(d_q[:, 1, 3].abs().max()) == 0.0  # joint 4 (on the other branch) does not move joint 2


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")  # torch's make_dual setup
def test_forward_dynamics_chooses_its_path_by_the_graph(robot, random_states):
    """Inputs that autograd or torch.func records take CRBA + Cholesky (differentiable); the rest take
    the in-place ABA, also inside inference mode and no_grad, with its buffers reused across calls."""
    q, qd, _, tau = (t[:20] for t in random_states)
    reference = dynamics.forward_dynamics(robot, q, qd, tau)
    recorded = dynamics.forward_dynamics(robot, q.clone().requires_grad_(), qd, tau)
    assert recorded.grad_fn is not None and reference.grad_fn is None
    with torch.no_grad():
        unrecorded = dynamics.forward_dynamics(robot, q.clone().requires_grad_(), qd, tau)
    with torch.inference_mode():
        inferred = dynamics.forward_dynamics(robot, q, qd, tau)
    again = dynamics.forward_dynamics(robot, q, qd, tau)  # same buffers after the inference-mode call
    for other in (recorded.detach(), unrecorded, inferred, again):
        torch.testing.assert_close(other, reference, rtol=1e-12, atol=1e-12)
    assert reference.shape == (20, 7) and reference.is_contiguous()
    direction = torch.randn(20, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    with torch.autograd.forward_ad.dual_level():  # forward-mode duals take the recorded path too
        dual = dynamics.forward_dynamics(robot, torch.autograd.forward_ad.make_dual(q, direction), qd, tau)
        tangent = torch.autograd.forward_ad.unpack_dual(dual).tangent
    d_q = dynamics.forward_dynamics_derivatives(robot, q, qd, tau)[1]
    torch.testing.assert_close(tangent, (d_q @ direction[..., None])[..., 0], rtol=1e-9, atol=1e-9)


def test_analytic_derivatives_match_pinocchio(robot, pin_model, pin_data, random_states):
    q, qd, qdd, tau = random_states
    d_q, d_qd = dynamics.rnea_derivatives(robot, q, qd, qdd)
    fd_qdd, fd_q, fd_qd, fd_tau = dynamics.forward_dynamics_derivatives(robot, q, qd, tau)
    worst = 0.0
    for k in range(len(q)):
        qk, vk, ak, tk = q[k].numpy(), qd[k].numpy(), qdd[k].numpy(), tau[k].numpy()
        pinocchio.computeRNEADerivatives(pin_model, pin_data, qk, vk, ak)
        worst = max(worst, _relative_error(d_q[k], pin_data.dtau_dq), _relative_error(d_qd[k], pin_data.dtau_dv))
        pinocchio.computeABADerivatives(pin_model, pin_data, qk, vk, tk)
        worst = max(worst, _relative_error(fd_qdd[k], pin_data.ddq), _relative_error(fd_q[k], pin_data.ddq_dq),
                    _relative_error(fd_qd[k], pin_data.ddq_dv), _relative_error(fd_tau[k], _symmetric(pin_data.Minv)))
    assert worst <= RELATIVE


def _pin_xdot(model, data, x, u):
    n = model.nq
    return np.concatenate([x[n:], pinocchio.aba(model, data, x[:n], x[n:], u)])


def _pin_rk4(model, data, x, u, dt):
    k1 = _pin_xdot(model, data, x, u)
    k2 = _pin_xdot(model, data, x + 0.5 * dt * k1, u)
    k3 = _pin_xdot(model, data, x + 0.5 * dt * k2, u)
    k4 = _pin_xdot(model, data, x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _pin_rk4_chain(model, data, x, u, dt):
    """Exact RK4 Jacobians from computeABADerivatives at each stage (numpy, independent of sydebo)."""
    n = model.nq
    eye, zero = np.eye(n), np.zeros((n, n))

    def stage(xs):
        pinocchio.computeABADerivatives(model, data, xs[:n], xs[n:], u)
        a_c = np.block([[zero, eye], [data.ddq_dq, data.ddq_dv]])
        b_c = np.vstack([zero, _symmetric(data.Minv)])
        return _pin_xdot(model, data, xs, u), a_c, b_c

    k1, a1, b1 = stage(x)
    k2, a2, b2 = stage(x + 0.5 * dt * k1)
    k3, a3, b3 = stage(x + 0.5 * dt * k2)
    _, a4, b4 = stage(x + dt * k3)
    dx1, du1 = a1, b1
    dx2, du2 = a2 @ (np.eye(2 * n) + 0.5 * dt * dx1), b2 + 0.5 * dt * a2 @ du1
    dx3, du3 = a3 @ (np.eye(2 * n) + 0.5 * dt * dx2), b3 + 0.5 * dt * a3 @ du2
    dx4, du4 = a4 @ (np.eye(2 * n) + dt * dx3), b4 + dt * a4 @ du3
    return (np.eye(2 * n) + dt / 6 * (dx1 + 2 * dx2 + 2 * dx3 + dx4), dt / 6 * (du1 + 2 * du2 + 2 * du3 + du4))


def _states_and_controls(random_states):
    q, qd, _, tau = random_states
    return torch.cat([q, qd], -1), tau


def test_rk4_step_matches_pinocchio_rk4(robot, pin_model, pin_data, random_states):
    x, u = _states_and_controls(random_states)
    ours = dynamics.rk4_step(robot, x, u, 0.01).numpy()
    worst = max(_relative_error(ours[k], _pin_rk4(pin_model, pin_data, x[k].numpy(), u[k].numpy(), 0.01))
                for k in range(len(x)))
    assert worst <= 1e-12


def test_rk4_jacobians_against_finite_differences_and_aba_derivative_chain(robot, pin_model, pin_data, random_states):
    x, u = _states_and_controls(random_states)
    dt, step = 0.01, 1e-6
    a, b = dynamics.rk4_jacobians(robot, x, u, dt)
    worst_fd = worst_chain = 0.0
    nx, nu = robot.nx, robot.nu
    for k in range(len(x)):
        xk, uk = x[k].numpy(), u[k].numpy()
        a_fd, b_fd = np.zeros((nx, nx)), np.zeros((nx, nu))
        for j in range(nx):
            e = np.zeros(nx)
            e[j] = step
            a_fd[:, j] = (_pin_rk4(pin_model, pin_data, xk + e, uk, dt) - _pin_rk4(pin_model, pin_data, xk - e, uk, dt)) / (2 * step)
        for j in range(nu):
            e = np.zeros(nu)
            e[j] = step
            b_fd[:, j] = (_pin_rk4(pin_model, pin_data, xk, uk + e, dt) - _pin_rk4(pin_model, pin_data, xk, uk - e, dt)) / (2 * step)
        a_chain, b_chain = _pin_rk4_chain(pin_model, pin_data, xk, uk, dt)
        worst_fd = max(worst_fd, _relative_error(a[k], a_fd), _relative_error(b[k], b_fd))
        worst_chain = max(worst_chain, _relative_error(a[k], a_chain), _relative_error(b[k], b_chain))
    assert worst_fd <= 1e-6
    assert worst_chain <= 1e-9


def test_first_stage_linearisation_is_second_order_accurate(robot):
    """The one-evaluation linearisation: error O(dt^2) in A, O(dt^2) in B = O(dt) relative to B.

    The error is large at dt = 0.01 for fast states (the distal joints have little inertia), which
    is why ``stages="exact"`` is the default; docs/dynamics.md reports both.
    """
    generator = torch.Generator().manual_seed(7)
    limits = robot.planning_limits
    q = (2 * torch.rand(64, 7, generator=generator, dtype=torch.float64) - 1) * limits.q_max
    qd = (2 * torch.rand(64, 7, generator=generator, dtype=torch.float64) - 1) * limits.qd_max
    u = dynamics.gravity_torques(robot, q) + 0.2 * limits.tau_max * torch.randn(64, 7, generator=generator, dtype=torch.float64)
    x = torch.cat([q, qd], -1)
    a_errors, b_errors = [], []
    for dt in (0.002, 0.001, 0.0005):
        exact_a, exact_b = dynamics.rk4_jacobians(robot, x, u, dt)
        cheap_a, cheap_b = dynamics.rk4_jacobians(robot, x, u, dt, stages="first")
        a_errors.append(float((cheap_a - exact_a).abs().max()))
        b_errors.append(float((cheap_b - exact_b).abs().max()))
    for errors in (a_errors, b_errors):
        assert errors[1] < errors[0] / 3.5 and errors[2] < errors[1] / 3.5, (a_errors, b_errors)


def _direct_rk4_jacobians(robot, x, u, dt, stages):
    """The RK4 Jacobians composed directly on [2n, 3n] matrices from forward_dynamics_derivatives
    (the reference for the scaled composition of ``rk4_jacobians``), per-state dt [M]."""
    n = robot.nq
    eye = torch.eye(2 * n, 3 * n, dtype=x.dtype)
    h = dt[:, None, None]

    def stage_matrix(state):  # [[0, I, 0], [dqdd/dq, dqdd/dqd, M^-1]] and xdot
        qdd, d_q, d_qd, d_tau = dynamics.forward_dynamics_derivatives(robot, state[:, :n], state[:, n:], u)
        top = torch.cat((torch.zeros(len(x), n, n, dtype=x.dtype), torch.eye(n, dtype=x.dtype).expand(len(x), n, n),
                         torch.zeros(len(x), n, n, dtype=x.dtype)), -1)
        return torch.cat((top, torch.cat((d_q, d_qd, d_tau), -1)), 1), torch.cat((state[:, n:], qdd), -1)

    def apply(matrix, y):  # [A_c | B_c] [y; 0 0 I]
        return matrix[..., : 2 * n] @ y + torch.cat((torch.zeros_like(matrix[..., : 2 * n]), matrix[..., 2 * n :]), -1)

    if stages == "first":
        matrix, _ = stage_matrix(x)
        y = eye
        for order in (4, 3, 2, 1):
            y = eye + h / order * apply(matrix, y)
        return y[..., : 2 * n], y[..., 2 * n :]
    state, total, y, previous, previous_xdot = x, eye.clone(), eye, None, None
    for j, (a, weight) in enumerate(((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0))):
        if j:
            state = x + a * dt[:, None] * previous_xdot
            y = eye + a * h * previous
        matrix, previous_xdot = stage_matrix(state)
        previous = apply(matrix, y)
        total = total + h / 6 * weight * previous
    return total[..., : 2 * n], total[..., 2 * n :]


@pytest.mark.parametrize("stages", ["exact", "first"])
def test_scaled_rk4_composition_equals_the_direct_one(robot, random_states, monkeypatch, stages):
    """rk4_jacobians composes in scaled coordinates (S = diag(I, dt I, dt I)) with the scales folded
    into the M^-1 solve: equal to the direct composition, per-state dt, in one slice and in several."""
    q, qd, _, tau = random_states
    x = torch.cat([q, qd], -1)
    dt = torch.linspace(0.003, 0.03, len(x), dtype=torch.float64)
    expected_a, expected_b = _direct_rk4_jacobians(robot, x, tau, dt, stages)
    for chunk in (dynamics.DERIVATIVE_CHUNK, 3):
        monkeypatch.setattr(dynamics, "DERIVATIVE_CHUNK", chunk)
        a, b = dynamics.rk4_jacobians(robot, x, tau, dt, stages=stages)
        assert _relative_error(a, expected_a) < 1e-12 and _relative_error(b, expected_b) < 1e-12


def test_euler_step_and_jacobians(robot, pin_model, pin_data, random_states):
    x, u = _states_and_controls(random_states)
    dt, step, n = 0.01, 1e-6, robot.nq

    def pin_euler(xk, uk):
        qd_next = xk[n:] + dt * pinocchio.aba(pin_model, pin_data, xk[:n], xk[n:], uk)
        return np.concatenate([xk[:n] + dt * qd_next, qd_next])

    ours = dynamics.euler_step(robot, x, u, dt)
    a, b = dynamics.euler_jacobians(robot, x, u, dt)
    for k in range(0, len(x), 16):
        xk, uk = x[k].numpy(), u[k].numpy()
        assert _relative_error(ours[k], pin_euler(xk, uk)) <= 1e-12
        a_fd = np.stack([(pin_euler(xk + e, uk) - pin_euler(xk - e, uk)) / (2 * step) for e in np.eye(2 * n) * step], 1)
        b_fd = np.stack([(pin_euler(xk, uk + e) - pin_euler(xk, uk - e)) / (2 * step) for e in np.eye(n) * step], 1)
        assert _relative_error(a[k], a_fd) <= 1e-6 and _relative_error(b[k], b_fd) <= 1e-6


def test_batched_equals_per_sample_loop_and_any_leading_shape(robot, random_states):
    x, u = _states_and_controls(random_states)
    x, u = x[:12], u[:12]
    batched = dynamics.rk4_jacobians(robot, x, u, 0.01)
    grid = dynamics.rk4_jacobians(robot, x.reshape(3, 4, -1), u.reshape(3, 4, -1), 0.01)
    # Round-off only: the small matrix products sum in a batch-size-dependent order (~1e-12 relative
    # after the solves); a batching error would be O(1).
    for k in range(len(x)):
        single = dynamics.rk4_jacobians(robot, x[k], u[k], 0.01)
        torch.testing.assert_close(batched[0][k], single[0], rtol=1e-11, atol=1e-11)
        torch.testing.assert_close(batched[1][k], single[1], rtol=1e-11, atol=1e-11)
    torch.testing.assert_close(grid[0].reshape(12, 14, 14), batched[0], rtol=1e-11, atol=1e-11)
    # dt per sample broadcasts like the state
    dts = torch.linspace(0.005, 0.02, 12, dtype=torch.float64)
    stepped = dynamics.rk4_step(robot, x, u, dts)
    torch.testing.assert_close(stepped[5], dynamics.rk4_step(robot, x[5], u[5], float(dts[5])), rtol=1e-14, atol=1e-14)


def test_autograd_and_torch_func_agree_with_analytic_derivatives(robot, random_states):
    q, qd, _, tau = (t[:4] for t in random_states)
    _, d_q, d_qd, d_tau = dynamics.forward_dynamics_derivatives(robot, q, qd, tau)
    jac = torch.func.vmap(torch.func.jacrev(lambda a, b, c: dynamics.forward_dynamics(robot, a, b, c), argnums=(0, 1, 2)))
    auto_q, auto_qd, auto_tau = jac(q, qd, tau)
    torch.testing.assert_close(auto_q, d_q, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(auto_qd, d_qd, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(auto_tau, d_tau, rtol=1e-9, atol=1e-9)
    x = torch.cat([q, qd], -1).requires_grad_()
    dynamics.rk4_step(robot, x, tau, 0.01).sum().backward()
    a, _ = dynamics.rk4_jacobians(robot, x.detach(), tau, 0.01)
    torch.testing.assert_close(x.grad, a.sum(-2), rtol=1e-9, atol=1e-9)


def test_float32(robot, random_states):
    single = robot.to(dtype=torch.float32)
    q, qd, _, tau = (t[:16] for t in random_states)
    ours = dynamics.forward_dynamics(single, q.float(), qd.float(), tau.float()).double()
    expected = dynamics.forward_dynamics(robot, q, qd, tau)
    assert float((ours - expected).abs().max() / expected.abs().max()) < 1e-4


@pytest.mark.gpu
def test_cuda_matches_cpu(robot, random_states):
    gpu = robot.to(device="cuda")
    x, u = _states_and_controls(random_states)
    a_cpu, b_cpu = dynamics.rk4_jacobians(robot, x, u, 0.01)
    a_gpu, b_gpu = dynamics.rk4_jacobians(gpu, x.cuda(), u.cuda(), 0.01)
    torch.testing.assert_close(a_gpu.cpu(), a_cpu, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(b_gpu.cpu(), b_cpu, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(dynamics.forward_dynamics(gpu, x[:, :7].cuda(), x[:, 7:].cuda(), u.cuda()).cpu(),
                               dynamics.forward_dynamics(robot, x[:, :7], x[:, 7:], u), rtol=1e-10, atol=1e-10)


def test_bad_inputs_name_the_expected_shape(robot):
    q = torch.zeros(5, 6, dtype=torch.float64)
    with pytest.raises(dynamics.DynamicsInputError, match=r"q must have shape \[\.\.\., 7\], got \[5, 6\]"):
        dynamics.mass_matrix(robot, q)
    with pytest.raises(dynamics.DynamicsInputError, match="dtype torch.float32"):
        dynamics.forward_dynamics(robot, torch.zeros(7), torch.zeros(7, dtype=torch.float64), torch.zeros(7, dtype=torch.float64))
    x, u = torch.zeros(4, 14, dtype=torch.float64), torch.zeros(4, 7, dtype=torch.float64)
    with pytest.raises(dynamics.DynamicsInputError, match="dt must be positive"):
        dynamics.rk4_step(robot, x, u, 0.0)
    with pytest.raises(dynamics.DynamicsInputError, match=r"x must have shape \[\.\.\., 14\]"):
        dynamics.rk4_jacobians(robot, u, u, 0.01)
    with pytest.raises(dynamics.DynamicsInputError, match="does not broadcast"):
        dynamics.rk4_step(robot, x, u, torch.full((3,), 0.01, dtype=torch.float64))
    with pytest.raises(ValueError, match="stages must be"):
        dynamics.rk4_jacobians(robot, x, u, 0.01, stages="midpoint")


def test_small_and_large_batch_code_paths_agree(robot, random_states, monkeypatch):
    """Small batches factor M(q) with LAPACK and stack the RK4 stages into one derivative call; large
    ones factor entry-wise, take the stages one by one and work in cache-sized slices (here uneven:
    50 + 50 + 28 states, and 42 + 43 + 43 for the ABA). Both must give the same answer."""
    q, qd, _, tau = random_states
    x = torch.cat([q, qd], -1)

    def evaluate():
        return (dynamics.forward_dynamics_derivatives(robot, q, qd, tau), dynamics.rk4_jacobians(robot, x, tau, 0.01),
                dynamics.forward_dynamics(robot, q, qd, tau), dynamics.rnea(robot, q, qd, tau),
                dynamics.rnea_derivatives(robot, q, qd, tau), dynamics.euler_step(robot, x, tau, 0.01))

    small_batch_paths = evaluate()
    monkeypatch.setattr(dynamics, "LAPACK_MAX_BATCH", 0)
    monkeypatch.setattr(dynamics, "STACKED_STAGES_MAX_BATCH", 0)
    monkeypatch.setattr(dynamics, "FORWARD_CHUNK", 50)
    monkeypatch.setattr(dynamics, "DERIVATIVE_CHUNK", 50)
    monkeypatch.setattr(dynamics, "ABA_CHUNK", 50)
    large_batch_paths = evaluate()
    for a, b in zip(torch.utils._pytree.tree_leaves(small_batch_paths), torch.utils._pytree.tree_leaves(large_batch_paths)):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
