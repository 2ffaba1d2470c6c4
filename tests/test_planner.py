"""The bilevel planner end to end on a small generated clutter scene (one red box behind one black box).

One refined plan (dt 0.05, capped DDP) is shared by most tests (about 17 s on the 2-core machine);
the other tests run stage 1 only.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from sydebo.dynamics import rk4_step
from sydebo.errors import ConfigError
from sydebo.planner import Plan, PlannerConfig, plan, resolve_to_modes
from sydebo.records import load_plan, save_plan
from sydebo.query.geometry import base_pose
from sydebo.scenes import generate_clutter_scene, generate_conveyor_scene, load_scene, scene_from_dict
from sydebo.search import SearchConfig
from sydebo.symbolic import problem_from_scene
from sydebo.to import DDPOptions

from planner_helpers import PUSH_TORQUE_TOLERANCE, push_torque_residuals

QUICK = PlannerConfig(dt=0.05, ddp=DDPOptions(max_iterations=30))
QUICK_YAML = Path(__file__).resolve().parents[1] / "experiments/configs/planner_quick.yaml"
STAGE1 = dataclasses.replace(QUICK, refine=False)


@pytest.fixture(scope="module")
def scene():
    return generate_clutter_scene(2, seed=0, group_size=2)


@pytest.fixture(scope="module")
def refined(scene, robot):
    torch.set_num_threads(1)
    return plan(scene, config=QUICK, robot=robot)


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


def test_plan_solves_the_symbolic_task(scene, refined):
    assert refined.solved, refined.explain()
    assert replay_reaches_goal(scene, refined.actions)
    # the black box in front is cleared first, then the red one goes to the goal table
    assert refined.actions[0].endswith("box_1 table_0)") and refined.actions[-1] == "(release iiwa box_0 table_1)"
    assert len(refined.actions) == 8
    # top grasps at 0.8-0.9 m from the base are out of reach: pruned with an IK reason, side grasps taken
    assert all("side" in a for a in refined.actions if a.startswith("(move-to-object"))
    assert refined.stats["edges_pruned"] >= 1


def test_costs_add_up(refined):
    # total = Σ refined J_path + Σ J_discrete; J_discrete = α^p · 10 for the first touch of each box
    discrete = [s.info["discrete_cost"] for s in refined.segments]
    assert sorted(d for d in discrete if d) == [10.0, 15.0]
    assert refined.total_cost == pytest.approx(sum(s.cost for s in refined.segments) + sum(discrete), rel=1e-12)
    for s in refined.segments:
        assert s.cost == pytest.approx(sum(p["cost"] for p in s.info["pieces"]), rel=1e-12)
        assert s.info["stage"] == 2 and s.status == "converged"
    assert np.isfinite(refined.search_cost) and refined.search_cost > 0


def test_segments_are_continuous(refined):
    assert refined.continuity(atol=1e-9) == []
    assert refined.segments[0].t[0] == 0.0
    assert np.abs(refined.segments[0].q[0]).max() == 0.0  # the robot starts at rest at q = 0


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
    torques are the arm's inverse dynamics plus J_pᵀ f (`planner_helpers.push_torque_residuals`).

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


def test_refined_segments_are_dynamically_consistent(refined, robot, pin_model, pin_data):
    check_dynamics_per_knot(refined, robot, pin_model, pin_data)


def test_limits_after_refinement(refined, robot):
    check_limits(refined, robot)
    assert any(key.endswith("/joint_velocity") for key in refined.segments[0].residuals)


def test_held_boxes_are_recorded_and_end_on_their_tables(scene, refined):
    check_boxes_on_tables(scene, refined, {"box_1": "table_2", "box_0": "table_1"})
    grasp, move, release = refined.segments[1], refined.segments[2], refined.segments[3]
    assert set(move.object_poses) == {"box_1"} and set(release.object_poses) == {"box_1"}
    # the grasp starts where the box stood; the box stays put while the gripper opens
    start = {b.name: np.array(b.position) for b in scene.boxes}["box_1"]
    assert np.abs(grasp.object_poses["box_1"][0, :3] - start).max() <= 0.01
    assert np.abs(release.object_poses["box_1"] - release.object_poses["box_1"][0]).max() <= 1e-9
    assert refined.continuity(atol=1e-9) == []  # object poses continue across segments too


def test_plan_metadata_statistics_and_modes(refined, robot):
    modes = {f"stage{k}": resolve_to_modes(robot, k) for k in (1, 2)}
    assert all(m["free"] == "free" for m in modes.values())
    assert refined.metadata["to_modes"] == modes
    # stage 1 is arm-only DDP; stage 2 builds the push mode and optimises held boxes merged into the arm
    assert modes["stage2"]["push"] == "push" and modes["stage1"]["push"] == "free"
    assert refined.metadata["stand_in_modes"] == {k: sorted(q for q, t in m.items() if q != t) for k, m in modes.items()}
    hold_pieces = [p for s in refined.segments for p in s.info["pieces"] if p["mode"] == "hold"]
    assert hold_pieces and all(p["to_mode"] == modes["stage2"]["hold"] for p in hold_pieces)
    assert [s.held_object for s in refined.segments][2] == "box_1"
    stats = refined.stats
    assert stats["nodes_expanded"] >= len(refined.actions)
    assert stats["stage1_problems"] >= stats["stage1_ddp_calls"] >= stats["nodes_expanded"]
    assert stats["stage2_admm_calls"] == sum(len(s.info["pieces"]) for s in refined.segments)
    assert stats["to_calls"] == stats["stage1_ddp_calls"] + stats["stage2_admm_calls"]
    for phase in ("query", "stage1_ddp", "stage2_admm", "total"):
        assert refined.timings[phase] > 0
    assert refined.timings["total"] >= refined.timings["stage1_ddp"] + refined.timings["stage2_admm"]
    assert [e["kind"] for e in refined.search_events].count("expand") == stats["nodes_expanded"]
    assert refined.subtasks[0]["goals"] == ["(on box_0 table_1)"] and refined.subtasks[0]["actions"] == refined.actions
    assert "total cost" in refined.action_table() and refined.actions[3] in refined.action_table()


def test_save_load_round_trip(refined, tmp_path):
    folder = save_plan(refined, tmp_path / "run")
    for name in ("run.mcap", "summary.parquet", "replay.html"):
        assert (folder / name).is_file()
    loaded = load_plan(folder)
    assert loaded.actions == refined.actions and loaded.status == "solved"
    assert loaded.total_cost == refined.total_cost and loaded.search_cost == refined.search_cost
    assert loaded.stats == refined.stats and loaded.subtasks == refined.subtasks
    assert all(a.equals(b) for a, b in zip(loaded.segments, refined.segments))
    assert loaded.metadata["to_modes"] == refined.metadata["to_modes"]


def test_no_decompose_reaches_the_same_goals(scene, robot):
    decomposed = plan(scene, config=STAGE1, robot=robot)
    monolithic = plan(scene, decompose=False, config=STAGE1, robot=robot)
    assert decomposed.solved and monolithic.solved
    assert replay_reaches_goal(scene, decomposed.actions) and replay_reaches_goal(scene, monolithic.actions)
    assert monolithic.actions == decomposed.actions  # one subtask here: the same search
    assert all(s.info["stage"] == 1 for s in monolithic.segments)


def test_several_solutions_come_as_a_list(scene, robot):
    """K = 2 on a scene whose tree holds one plan (side grasps forced, one slot each): a list with it."""
    plans = plan(scene, n_solutions=2, config=STAGE1, robot=robot)
    single = plan(scene, config=STAGE1, robot=robot)
    assert isinstance(plans, list) and [p.actions for p in plans] == [single.actions]
    assert plans[0].total_cost == single.total_cost


def test_unreachable_goal_is_reported(scene, robot):
    far = dataclasses.replace(scene, robot=dataclasses.replace(scene.robot, position=(-1.5, 0.0, scene.robot.position[2])))
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=50))
    result = plan(far, config=config, robot=robot)
    assert not result.solved and result.status == "exhausted"
    assert result.segments == []
    report = result.explain()
    assert "subtask 1" in report and "(on box_0 table_1)" in report and "no IK solution" in report


def test_budget_stops_the_search(scene, robot):
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=2))
    result = plan(scene, config=config, robot=robot)
    assert result.status == "node_budget" and "node budget" in result.explain()


def test_config_from_yaml_mapping():
    config = PlannerConfig.from_dict({"dt": 0.05, "refine": False, "search": {"node_budget": 10},
                                      "ddp": {"max_iterations": 5}, "admm": {"eps_abs": 1e-5, "ddp": {"max_iterations": 2}}})
    assert config.search.node_budget == 10 and config.ddp.max_iterations == 5
    assert config.admm.eps_abs == 1e-5 and config.admm.ddp.max_iterations == 2
    assert PlannerConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match=r"dtt: unknown key \['dtt'\]"):
        PlannerConfig.from_dict({"dtt": 0.05})
    with pytest.raises(ConfigError, match=r"ddp.iterations: unknown key"):
        PlannerConfig.from_dict({"ddp": {"iterations": 3}})
    with pytest.raises(ConfigError, match=r"dt: expected > 0, got -1.0"):
        PlannerConfig(dt=-1.0)
    with pytest.raises(ConfigError, match=r"admm.max_iterations: expected >= 1, got 0"):
        PlannerConfig.from_dict({"admm": {"max_iterations": 0}})


@pytest.mark.slow
def test_real_clutter_stage1(robot):
    """The paper's clutter scene, stage 1 only at dt 0.05: the 24-action plan sorting both red boxes."""
    scene = load_scene("clutter")
    result = plan(scene, config=STAGE1, robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 24 and replay_reaches_goal(scene, result.actions)


@pytest.mark.slow
def test_real_clutter_refined(robot, pin_model, pin_data):
    """The paper's clutter scene with stage 2 (planner_quick.yaml, about 2 min on 2 cores): 24 actions,
    both red boxes on the goal table and the four black ones on the free table, every segment dynamically
    consistent, inside the limits and continuous."""
    torch.set_num_threads(1)
    scene = load_scene("clutter")
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 24 and replay_reaches_goal(scene, result.actions)
    assert all(s.info["stage"] == 2 and s.status == "converged" for s in result.segments)
    assert result.continuity(atol=1e-9) == []
    check_dynamics_per_knot(result, robot, pin_model, pin_data, every=8)
    check_limits(result, robot)
    check_boxes_on_tables(scene, result, {"box_0": "table_1", "box_5": "table_1", **{f"box_{i}": "table_2" for i in range(1, 5)}})


def test_segments_too_short_for_the_velocity_box_are_rejected_before_admm(scene, robot):
    """A move that some joint cannot make within qd_max * duration is named, not sent to ADMM."""
    from types import SimpleNamespace

    from sydebo.planner import _Planner

    planner = _Planner(scene, robot, PlannerConfig(), seed=0, progress=None)
    x0 = torch.zeros(14, dtype=torch.float64)
    goal = x0.clone()
    goal[0] = 2.0  # joint 1: 2 rad at 1 rad/s needs 2 s
    assert planner._too_short(SimpleNamespace(x_goal=goal, N=25, dt=0.1), x0) is None  # 2.5 s
    reason = planner._too_short(SimpleNamespace(x_goal=goal, N=15, dt=0.1), x0)  # 1.5 s
    assert reason is not None and "joint 1 must move 2.000 rad in 1.50 s" in reason and "2.00 s" in reason


@pytest.mark.slow
def test_real_conveyor_refined(robot, pin_model, pin_data):
    """The paper's conveyor scene with stage 2 (planner_quick.yaml, 2-4 min on 2 cores): all 9 boxes to their
    bins (box_0 and box_7 thrown, box_4 pushed), each belt box grasped where the belt has carried it by
    then, thrown boxes landing in bin_3 by an independent ballistic integration of the refined release."""
    torch.set_num_threads(1)
    scene = load_scene("conveyor")
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert len(result.actions) == 32 and replay_reaches_goal(scene, result.actions)
    verbs = [a.split()[0][1:] for a in result.actions]
    assert verbs.count("throw") == 2 and verbs.count("push") == 1
    assert [a for a in result.actions if a.startswith("(push")] == ["(push iiwa box_4 bin_0)"]
    assert all(s.info["stage"] == 2 and s.status == "converged" for s in result.segments)
    assert result.continuity(atol=1e-9) == []
    check_dynamics_per_knot(result, robot, pin_model, pin_data, every=8)
    check_limits(result, robot)
    boxes = {b.name: b for b in scene.boxes}
    velocity = np.array(scene.belt.velocity)
    for s in result.segments:
        if s.action.startswith("(grasp"):  # the box stands where the belt has carried it when the fingers close
            (name,) = s.object_poses
            expected = np.array(boxes[name].position) + velocity * s.t[0]
            assert np.linalg.norm(s.object_poses[name][-1, :2] - expected[:2]) <= 0.01, (s.action, name)
    check_throws_land(scene, result, robot)
    # the push stroke is refined in the push mode: box_4 ends over bin_0 (where the stroke leaves it; the model
    # does not drop it in), pushed inside the friction cone
    (push,) = [s for s in result.segments if s.action.startswith("(push")]
    (stroke,) = push.info["pieces"]
    assert stroke["to_mode"] == "push" and stroke["friction_violation"] <= 1e-3
    bin_0 = next(b for b in scene.bins if b.name == "bin_0")
    local = np.abs(push.object_poses["box_4"][-1, :2] - np.array(bin_0.centre))
    assert local[0] < bin_0.size[1] / 2 and local[1] < bin_0.size[0] / 2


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


def test_small_conveyor_throw_lands_in_the_far_bin(robot):
    """One red belt box, refined (about 25 s): grasped on the belt, thrown into bin_3."""
    torch.set_num_threads(1)
    scene = generate_conveyor_scene(1, seed=0)
    result = plan(scene, config=PlannerConfig.load(QUICK_YAML), robot=robot)
    assert result.solved, result.explain()
    assert result.actions == ["(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)", "(throw iiwa box_0 bin_3)"]
    check_limits(result, robot)
    assert result.continuity(atol=1e-9) == []
    check_throws_land(scene, result, robot)


def pose_matrix(pose7: np.ndarray) -> np.ndarray:
    """(x, y, z, qw, qx, qy, qz) -> 4x4."""
    from sydebo.spatial import quaternion_to_matrix

    matrix = np.eye(4)
    matrix[:3, :3] = quaternion_to_matrix(torch.from_numpy(pose7[3:])).numpy()
    matrix[:3, 3] = pose7[:3]
    return matrix


@pytest.mark.slow
def test_real_clutter_eight_solutions(robot):
    """`--solutions 8` on the paper's clutter scene, stage 1 (about 70 s): 8 distinct 24-action sequences
    with distinct costs, best first, all reaching the goal; they differ in grasp choices and ordering."""
    scene = load_scene("clutter")
    plans = plan(scene, n_solutions=8, config=STAGE1, robot=robot)
    assert len(plans) == 8 and all(p.solved for p in plans)
    assert len({tuple(p.actions) for p in plans}) == 8
    costs = [p.total_cost for p in plans]
    assert costs == sorted(costs) and len(set(costs)) == 8
    assert all(len(p.actions) == 24 and replay_reaches_goal(scene, p.actions) for p in plans)
    verbs = {tuple(a.split()[0] for a in p.actions) for p in plans}  # grasp choices (top/side) vary
    order = {tuple(a.split()[2] for a in p.actions if a.startswith("(grasp")) for p in plans}  # box order varies
    assert len(verbs) > 1 and len(order) > 1


def test_carried_boxes_are_in_the_dynamics_and_their_wrench_is_recorded(scene, refined):
    """Carrying pieces are optimised with the box merged into the arm (its weight is in τ): λ, the
    gripper's wrench on the box, balances the box's weight while the arm is still (release), and its
    force is m (a − g) with a from finite differences of the recorded box positions while it moves."""
    from sydebo.scenes import box_body

    release = refined.segments[3]
    assert release.action.startswith("(release") and release.lam.shape == (release.n_intervals, 6)
    mass = box_body({b.name: b.size for b in scene.boxes}["box_1"]).mass
    weight = np.array([0.0, 0.0, 9.81 * mass])
    # the optimised "still" arm drifts ~1 mm with accelerations up to ~0.3 m/s^2: λ within 5 % of the weight
    assert np.abs(release.lam[:, :3] - weight).max() <= 0.05 * weight[2]
    assert all(p["payload"]["box"] == "box_1" for p in release.info["pieces"])
    move = refined.segments[2]  # (move-to-free-table iiwa box_1 table_2)
    assert all((p["payload"] is not None) == (p["mode"] in ("hold", "throw")) for p in move.info["pieces"])
    position, dt = move.object_poses["box_1"][:, :3], move.dt[0]
    acceleration = (position[2:] - 2 * position[1:-1] + position[:-2]) / dt**2  # at knots 1..N-1
    expected = mass * (acceleration + np.array([0.0, 0.0, 9.81]))
    force = 0.5 * (move.lam[:-1, :3] + move.lam[1:, :3])  # intervals around each knot
    assert np.abs(force - expected).max() <= 0.1 * weight[2] + 0.1 * np.abs(expected).max()
    free = refined.segments[0]  # approaching: no contact
    assert np.all(free.lam == 0.0)


def test_blocked_bin_is_reported_with_its_subgoal(robot):
    """A lid over bin_1 (a slab just above its rim): the black box bound for it cannot be released there;
    the plan ends with a report naming the subgoal and the reason, not an exception or an endless search."""
    from sydebo.scenes import Table

    scene = generate_conveyor_scene(2, seed=0)
    bin_1 = [b for b in scene.bins if b.name == "bin_1"][0]
    lid = Table(name="lid", centre=bin_1.centre, size=(bin_1.size[1] + 0.1, bin_1.size[0] + 0.1),
                top_z=bin_1.rim_z + 0.03, yaw=bin_1.yaw, role="robot")
    blocked = dataclasses.replace(scene, tables=(*scene.tables, lid))
    config = dataclasses.replace(STAGE1, search=SearchConfig(node_budget=100, time_budget=120.0))
    result = plan(blocked, config=config, robot=robot)
    assert not result.solved and result.segments == []
    report = result.explain()
    assert "(in box_1 bin_1)" in report and "bin_1 has no open area" in report, report


def test_refined_pieces_too_close_to_the_scene_are_rejected(scene, robot):
    """Stage 2 checks a refined piece's knots with the query's clearance check: a move that dips the gripper
    3 cm into table_2 between two clear ends is named with the obstacle, clearance and time; a descent whose
    last knot is its lowest (a grasp or placement reaching its contact) is allowed down to that knot."""
    from sydebo.kinematics import inverse_kinematics
    from sydebo.planner import SegmentSolution, _Planner, _too_close
    from sydebo.query import MotionSegment
    from sydebo.query.geometry import gripper_rotation

    planner = _Planner(scene, robot, QUICK, seed=0, progress=None)
    world, _ = planner.query.initial_state()
    table = next(t for t in scene.tables if t.name == "table_2")

    def ik(z, seed=None):
        pose = np.eye(4)
        pose[:3, :3] = gripper_rotation((0.0, 0.0, -1.0), (1.0, 0.0, 0.0))  # pointing down
        pose[:3, 3] = (0.1, -0.45, z)
        target = torch.from_numpy(planner.query.base_inverse @ pose)
        result = inverse_kinematics(robot, target, "wsg_tcp", q_seed=seed, position_tolerance=1e-4, rotation_tolerance=1e-3)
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
        return dataclasses.replace(solution, clearance=planner._clearance(solution, world))

    s = torch.linspace(0.0, 1.0, 6, dtype=high.dtype)
    down = [high + si * (low - high) for si in s]
    dip = piece(down + down[-2::-1], checked=False)
    reason = _too_close(dip)
    assert reason is not None and reason.startswith("the gripper comes within -0.03") and "of table_2 at t = 2.50 s" in reason
    assert dip.clearance["clearance"] < -0.03 and dip.clearance["allowed"] == pytest.approx(-0.005)
    assert _too_close(piece(down, checked=False)) is None and _too_close(piece(down, checked=True)) is None
    clear = piece(down[:3] + down[2::-1], checked=True)  # stays 18 cm above the table
    assert _too_close(clear) is None and clear.clearance["clearance"] > 0.15
