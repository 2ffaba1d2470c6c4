"""Checks shared by the planner tests: symbolic replay, per-knot dynamics against Pinocchio, limits, where
boxes end, thrown boxes' landing (independent ballistic integration) and a push's torques."""

import dataclasses
from pathlib import Path

import numpy as np
import torch

from sydebo.dynamics import rk4_step
from sydebo.planner import PlannerConfig
from sydebo.query.geometry import base_pose
from sydebo.scenes import scene_from_dict
from sydebo.symbolic import problem_from_scene
from sydebo.to import DDPOptions

QUICK_YAML = Path(__file__).resolve().parents[2] / "experiments/configs/planner_quick.yaml"
QUICK = PlannerConfig(dt=0.05, ddp=DDPOptions(max_iterations=30))  # planner_quick.yaml's optimiser settings
STAGE1 = dataclasses.replace(QUICK, refine=False)

# Tolerance (N m) of `push_torque_residuals`' identity: the midpoint quadrature error at dt 0.05, measured
# 0.03-0.04 N m on the conveyor strokes and 0.12 N m on free transits (larger accelerations); the box's share
# J_pᵀ f is 0.6-2.8 N m.
PUSH_TORQUE_TOLERANCE = 0.1


def push_torque_residuals(segment, intervals, base: np.ndarray, pin_model, pin_data) -> tuple[np.ndarray, np.ndarray]:
    """Per interval k of ``intervals`` of a pushing segment: max |RNEA_arm(q, q̇, q̈) + J_pᵀ f − τ| and the same
    without the contact force (Pinocchio's RNEA and TCP Jacobian in the base frame; ``base``: the base pose in
    the world). Evaluated at the interval's midpoint (q, q̇ the knots' mean, q̈ = Δq̇ / dt) with f the
    interval's recorded force (world axes), so the identity holds up to that quadrature's error."""
    import pinocchio

    rotation = base[:3, :3]
    tcp = pin_model.getFrameId("wsg_tcp")
    with_force, without = [], []
    for k in intervals:
        q = 0.5 * (segment.q[k] + segment.q[k + 1])
        qd = 0.5 * (segment.qd[k] + segment.qd[k + 1])
        qdd = (segment.qd[k + 1] - segment.qd[k]) / segment.dt[k]
        inverse_dynamics = pinocchio.rnea(pin_model, pin_data, q, qd, qdd)
        pinocchio.computeJointJacobians(pin_model, pin_data, q)
        pinocchio.updateFramePlacements(pin_model, pin_data)
        jacobian = pinocchio.getFrameJacobian(pin_model, pin_data, tcp, pinocchio.LOCAL_WORLD_ALIGNED)[:3]
        pushing = jacobian.T @ (rotation.T @ segment.lam[k, :3])
        with_force.append(np.abs(inverse_dynamics + pushing - segment.tau[k]).max())
        without.append(np.abs(inverse_dynamics - segment.tau[k]).max())
    return np.array(with_force), np.array(without)


def replay_reaches_goal(scene, actions) -> bool:
    """Apply the action strings with pyperplan's operators from the initial state; every one must apply."""
    task = problem_from_scene(scene).load()
    operators = {op.name: op for op in task.operators}
    state = frozenset(task.initial_state)
    for action in actions:
        op = operators[action]
        assert op.applicable(state), f"{action} is not applicable"
        state = op.apply(state)
    return task.goal_reached(state)


def interval_models(segment, robot, pin_model):
    """Per interval of a joined segment: (our model, Pinocchio model) it was optimised with: the bare arm,
    or for a carrying piece the arm with its recorded payload merged in (Pinocchio: the payload's inertia
    added to the TCP link's, built independently of `with_payload`); None for a push piece (the push mode:
    arm, box and contact force; `check_dynamics_per_knot` checks its torques with the recorded force)."""
    import pinocchio

    from sydebo.robot import with_payload

    models, cache = [], {}
    for piece in segment.info["pieces"]:
        if piece["to_mode"] == "push":
            models += [None] * piece["N"]
            continue
        spec = piece["payload"]
        key = None if spec is None else repr(spec)
        if key not in cache:
            if spec is None:
                cache[key] = (robot, pin_model)
            else:
                pose = np.array(spec["pose"])
                ours = with_payload(robot, spec["frame"], pose, spec["mass"], spec["inertia"])
                loaded = pin_model.copy()
                frame = loaded.frames[loaded.getFrameId(spec["frame"])]
                inertia = pinocchio.Inertia(spec["mass"], np.zeros(3), np.diag(spec["inertia"]))
                loaded.inertias[frame.parentJoint] += (frame.placement * pinocchio.SE3(pose[:3, :3], pose[:3, 3])).act(inertia)
                cache[key] = (ours, loaded)
        models += [cache[key]] * piece["N"]
    return models


def check_dynamics_per_knot(plan_, robot, pin_model, pin_data, every: int = 4) -> None:
    """Knot by knot: our RK4 and an independent Pinocchio-ABA RK4 from each knot reach the next, each with
    the model the interval was optimised with (`interval_models`). Push intervals (the arm coupled to the
    box through the contact force, which the segment records per interval but not per RK4 stage): their
    torques are the arm's inverse dynamics plus J_pᵀ f (`push_torque_residuals`).

    A whole segment re-simulated open loop is not a usable check: the free arm amplifies a 1e-9
    perturbation to ~0.2 rad in 4 s (docs/planner.md), so it measures the arm's instability, not the plan.
    """
    import pinocchio

    def pin_rk4(model, x, u, dt):
        data = model.createData()

        def f(x):
            return np.concatenate([x[7:], pinocchio.aba(model, data, x[:7], x[7:], u)])
        k1 = f(x); k2 = f(x + dt / 2 * k1); k3 = f(x + dt / 2 * k2); k4 = f(x + dt * k3)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    worst_ours = worst_pin = worst_push = 0.0
    base = base_pose(scene_from_dict(plan_.scene_data))
    for s in plan_.segments:
        x = np.hstack([s.q, s.qd])
        models = interval_models(s, robot, pin_model)
        assert len(models) == s.n_intervals
        pushing = [k for k, m in enumerate(models) if m is None]
        if pushing:
            worst_push = max(worst_push, push_torque_residuals(s, pushing, base, pin_model, pin_data)[0].max())
        for k in range(s.n_intervals):
            if models[k] is None:
                continue
            ours = rk4_step(models[k][0], torch.from_numpy(x[k]), torch.from_numpy(s.tau[k]), float(s.dt[k])).numpy()
            worst_ours = max(worst_ours, np.abs(ours - x[k + 1]).max())
            if k % every == 0:  # every few intervals keeps Pinocchio's Python loop short
                worst_pin = max(worst_pin, np.abs(pin_rk4(models[k][1], x[k], s.tau[k], s.dt[k]) - x[k + 1]).max())
    assert worst_ours <= 1e-8
    assert worst_pin <= 1e-6
    assert worst_push <= PUSH_TORQUE_TOLERANCE


def check_limits(plan_, robot) -> None:
    limits = robot.planning_limits
    for s in plan_.segments:
        # a segment chained after a converged one may start up to ADMM's eps_abs past a joint bound
        assert np.all(np.abs(s.q) <= limits.q_max.numpy() + 1e-4), s.action
        assert np.all(np.abs(s.tau) <= limits.tau_max.numpy() * 1.001), s.action
        # x̄ is inside the box and x within ADMM's primal tolerance of it (eps 1e-4 summed over knots)
        assert np.all(np.abs(s.qd) <= limits.qd_max.numpy() * 1.005), s.action
        assert all(p["limit_excess"]["qd"] <= 5e-3 for p in s.info["pieces"])
        assert all(len(history) >= 1 for history in s.residuals.values())


def final_box_positions(plan_) -> dict[str, np.ndarray]:
    """Each moved box's last recorded world position (the plan's object poses)."""
    final = {}
    for s in plan_.segments:
        for name, poses in s.object_poses.items():
            final[name] = poses[-1, :3]
    return final


def check_boxes_on_tables(scene, plan_, expected: dict[str, str]) -> None:
    """Every box in ``expected`` ends resting on that table (centre over its top, bottom on it)."""
    final = final_box_positions(plan_)
    tables = {t.name: t for t in scene.tables}
    sizes = {b.name: b.size for b in scene.boxes}
    for box, table in expected.items():
        position = final[box]
        assert tables[table].contains_xy(position[:2]), (box, table, position)
        assert abs(position[2] - sizes[box][2] / 2 - tables[table].top_z) <= 0.01, (box, table, position)


def check_throws_land(scene, result, robot) -> None:
    """Every thrown box, integrated ballistically (semi-implicit Euler, 0.1 ms) from the refined release
    state (box velocity from TCP(q ± ε q̇) ∘ grasp, independent of the planner's own flight), comes down
    to the rim inside its bin, and its recorded final pose lies in the bin."""
    from sydebo.kinematics import frame_pose
    from sydebo.query.geometry import base_pose

    base = base_pose(scene)
    bins = {b.name: b for b in scene.bins}
    throws = [s for s in result.segments if s.action.startswith("(throw")]
    assert throws
    for s in throws:
        _, _, name, bin_name = s.action.strip("()").split()
        names = [p["name"] for p in s.info["pieces"]]
        k_release = sum(p["N"] for p in s.info["pieces"][: names.index("swing") + 1])  # the swing's last knot
        q, qd = torch.from_numpy(s.q[k_release]), torch.from_numpy(s.qd[k_release])
        grasp = np.linalg.inv(base @ frame_pose(robot, q, "wsg_tcp").numpy()) @ pose_matrix(s.object_poses[name][k_release])
        eps = 1e-6
        ends = [(base @ frame_pose(robot, q + sign * eps * qd, "wsg_tcp").numpy() @ grasp)[:3, 3] for sign in (1, -1)]
        position, v = ends[0] / 2 + ends[1] / 2, (ends[0] - ends[1]) / (2 * eps)
        target, dt = bins[bin_name], 1e-4
        while position[2] > target.rim_z or v[2] > 0:
            v[2] -= 9.81 * dt
            position = position + v * dt
        for point in (position, s.object_poses[name][-1, :3]):
            local = np.abs(point[:2] - np.array(target.centre))
            assert local[0] < target.size[1] / 2 and local[1] < target.size[0] / 2, (s.action, point)


def pose_matrix(pose7: np.ndarray) -> np.ndarray:
    """(x, y, z, qw, qx, qy, qz) -> 4x4."""
    from sydebo.spatial import quaternion_to_matrix

    matrix = np.eye(4)
    matrix[:3, :3] = quaternion_to_matrix(torch.from_numpy(pose7[3:])).numpy()
    matrix[:3, 3] = pose7[:3]
    return matrix
