"""The geometric query (sydebo.query): waypoints against independent geometry, belt timing, slots,
pruning, batching, and IK feasibility of the paper scenes' whole plans."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import yaml
from pyperplan.heuristics.relaxation import hFFHeuristic
from pyperplan.search import greedy_best_first_search

from sydebo.kinematics import frame_pose
from sydebo.query import (
    BoxPlacement,
    GeometricQuery,
    QueryConfig,
    QueryConfigError,
    QueryError,
    batch_segments,
    load_query_config,
    push_wait,
    request_totals,
)
from sydebo.query.config import QUERY_DIR
from sydebo.scenes import load_scene
from sydebo.symbolic import plan_by_decomposition, problem_from_scene

POSITION_TOL, ROTATION_TOL = 5e-3, 0.05
# moves whose gripper turns between pointing down and level (the first approach from rest, gripper up, too)
TRANSITS_IN_CLUTTER_PLAN = 4


# ------------------------------------------------------------------------------------------------
# helpers (independent of the module under test: base pose and TCP from the scene and FK directly)
# ------------------------------------------------------------------------------------------------
def world_tcp(robot, scene, q) -> np.ndarray:
    """TCP pose in the world from the scene's base pose and plain FK."""
    c, s = math.cos(scene.robot.yaw), math.sin(scene.robot.yaw)
    base = np.eye(4)
    base[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    base[:3, 3] = scene.robot.position
    return base @ frame_pose(robot, q, "wsg_tcp").numpy()


def pose_residual(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    position = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return position, float(math.acos(max(-1.0, min(1.0, cos))))


def segment(request, name):
    (found,) = [s for s in request.segments if s.name == name]
    return found


def run_plan(query, actions):
    """Apply actions one after another; returns the requests (all must be feasible)."""
    world, robot_state = query.initial_state()
    requests = []
    for action in actions:
        (request,) = query.expand(world, robot_state, [action])
        assert request.feasible, str(request.failure)
        requests.append(request)
        world, robot_state = request.world, request.robot
    return requests


def pyperplan_plan(scene):
    task = problem_from_scene(scene).load()
    plan = plan_by_decomposition(task, lambda t: greedy_best_first_search(t, hFFHeuristic(t)))
    return task, [op.name for op in plan]


def with_side_grasps(plan, boxes):
    """The plan with the top grasps of ``boxes`` replaced by side grasps (the authors' recorded choice)."""
    result = []
    for name in plan:
        verb, *args = name[1:-1].split()
        if args[1] in boxes and verb in ("move-to-object-top", "grasp-top"):
            verb = verb.replace("top", "side")
        result.append(f"({' '.join([verb, *args])})")
    return result


@pytest.fixture(scope="module")
def clutter():
    return load_scene("clutter")


@pytest.fixture(scope="module")
def conveyor():
    return load_scene("conveyor")


@pytest.fixture(scope="module")
def clutter_query(clutter, robot):
    return GeometricQuery(clutter, robot)


@pytest.fixture(scope="module")
def conveyor_query(conveyor, robot):
    return GeometricQuery(conveyor, robot)


@pytest.fixture(scope="module")
def clutter_run(clutter, clutter_query):
    task, plan = pyperplan_plan(clutter)
    plan = with_side_grasps(plan, {"box_0", "box_5"})
    state = task.initial_state
    operators = {op.name: op for op in task.operators}
    for name in plan:  # still a valid plan of the task
        assert operators[name].applicable(state), name
        state = operators[name].apply(state)
    assert task.goal_reached(state)
    return plan, run_plan(clutter_query, plan)


@pytest.fixture(scope="module")
def conveyor_run(conveyor, conveyor_query):
    _, plan = pyperplan_plan(conveyor)
    return plan, run_plan(conveyor_query, plan)


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
def test_builtin_configs_load():
    clutter, conveyor = load_query_config("clutter"), load_query_config("conveyor")
    assert clutter.timing.dt == 0.01 and conveyor.timing.dt == 0.005
    assert clutter.push is None and clutter.throw is None and conveyor.table is None
    assert conveyor.throw.durations == (2.0, 0.25, 0.5)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["lift"].pop("height"), "lift.height: missing"),
    (lambda d: d["lift"].update(hight=0.2), "unknown key(s) ['hight']"),
    (lambda d: d["top_grasp"].update(approach=-0.1), "top_grasp.approach must be > 0"),
    (lambda d: d["top_grasp"].update(durations=[2.5]), "top_grasp.durations must list 2 durations"),
    (lambda d: d["timing"].update(dt="fast"), "timing.dt: expected a finite number"),
    (lambda d: d["table"].update(slot_reach_top=[0.8, 0.4]), "table.slot_reach_top must be [low, high]"),
    (lambda d: d["ik"].update(n_seeds=2.5), "ik.n_seeds: expected an integer"),
    (lambda d: d["timing"].update(velocity_margin=0.9), "timing.velocity_margin must be >= 1"),
    (lambda d: d["clearance"].update(gripper_min=[0.0, 0.0]), "clearance.gripper_min/gripper_max must be 3 values"),
    (lambda d: d["transit"].update(rise=0.0), "transit.rise must be > 0"),
])
def test_bad_config_is_rejected_with_the_key(edit, message):
    data = yaml.safe_load((QUERY_DIR / "clutter.yaml").read_text())
    edit(data)
    with pytest.raises(QueryConfigError) as error:
        QueryConfig.from_dict(data)
    assert message in str(error.value)


def test_unknown_config_name_lists_the_known_ones():
    with pytest.raises(QueryConfigError, match="clutter"):
        load_query_config("nonesuch")


def test_missing_section_prunes_the_action_naming_it(conveyor, robot):
    data = yaml.safe_load((QUERY_DIR / "conveyor.yaml").read_text())
    del data["push"]
    query = GeometricQuery(conveyor, robot, QueryConfig.from_dict(data))
    (child,) = query.expand(*query.initial_state(), ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert not child.feasible and "'push' section" in child.failure.reason


def test_bad_actions_raise(clutter_query):
    world, robot_state = clutter_query.initial_state()
    for action in ["(fly iiwa box_3)", "grasp-top iiwa box_3", "(grasp-top iiwa box_99)"]:
        with pytest.raises(QueryError):
            clutter_query.expand(world, robot_state, [action])


# ------------------------------------------------------------------------------------------------
# waypoint geometry
# ------------------------------------------------------------------------------------------------
def test_top_grasp_waypoints_sit_above_the_box_centre(clutter, clutter_query, robot):
    config = clutter_query.config.top_grasp
    (child,) = clutter_query.expand(*clutter_query.initial_state(), ["(move-to-object-top iiwa box_3 table_0)"])
    assert child.feasible
    box = clutter.box("box_3")
    grasp_point = np.array(box.position) + [0, 0, box.size[2] / 2 - config.depth]
    grasp, pre = segment(child, "grasp"), segment(child, "pre-grasp")
    np.testing.assert_allclose(grasp.target[:3, 3], grasp_point, atol=1e-12)
    np.testing.assert_allclose(pre.target[:3, 3], grasp_point + [0, 0, config.approach], atol=1e-12)
    np.testing.assert_allclose(grasp.target[:3, 0], [0, 0, -1], atol=1e-12)  # pointing down
    assert abs(grasp.target[:3, 1] @ [0, 1, 0]) == pytest.approx(1.0)  # fingers close across the box's y
    for seg in (pre, grasp):  # FK of the IK solution reaches the waypoint
        position, rotation = pose_residual(world_tcp(robot, clutter, seg.goal_q), seg.target)
        assert position <= POSITION_TOL and rotation <= ROTATION_TOL
    assert pre.interaction == grasp.interaction == "free" and grasp.gripper_width == clutter_query.config.gripper.open_width


def test_side_grasp_approaches_along_the_robot_forward_axis(clutter, clutter_query, robot):
    config = clutter_query.config.side_grasp
    world, robot_state = clutter_query.initial_state()
    (blocked,) = clutter_query.expand(world, robot_state, ["(move-to-object-side iiwa box_1 table_0)"])
    # box_3 stands in box_1's side corridor at the start: the gripper would pass through it
    assert not blocked.feasible and "box_3" in blocked.failure.reason and blocked.failure.waypoint == "pre-grasp"
    away = np.eye(4)
    away[:3, 3] = (0.0, -0.7, 0.821)  # box_3 set aside on table_2
    world = world.with_box("box_3", BoxPlacement(away, "table_2"))
    (child,) = clutter_query.expand(world, robot_state, ["(move-to-object-side iiwa box_1 table_0)"])
    assert child.feasible
    box = clutter.box("box_1")
    grasp, pre = segment(child, "grasp"), segment(child, "pre-grasp")
    np.testing.assert_allclose(grasp.target[:3, 3], np.array(box.position) + [0, 0, box.size[2] / 2 - config.depth], atol=1e-12)
    np.testing.assert_allclose(grasp.target[:3, 0], [1, 0, 0], atol=1e-12)  # level, along the base's x
    np.testing.assert_allclose(grasp.target[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(pre.target[:3, 3], grasp.target[:3, 3] - [config.approach, 0, 0], atol=1e-12)
    for seg in (pre, grasp):
        position, rotation = pose_residual(world_tcp(robot, clutter, seg.goal_q), seg.target)
        assert position <= POSITION_TOL and rotation <= ROTATION_TOL


def set_aside(world, boxes):
    """The world with ``boxes`` moved off to table_2's far edge (out of every path)."""
    for k, name in enumerate(boxes):
        pose = np.eye(4)
        pose[:3, 3] = (-0.3 + 0.1 * k, -1.1, 0.821)
        world = world.with_box(name, BoxPlacement(pose, "table_2"))
    return world


def test_far_box_is_pruned_with_action_waypoint_pose_and_residual(clutter_query):
    world, robot_state = clutter_query.initial_state()
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.821)  # 2 m in front of the base
    world = world.with_box("box_3", BoxPlacement(far, "table_0"))
    (child,) = clutter_query.expand(world, robot_state, ["(move-to-object-top iiwa box_3 table_0)"])
    failure = child.failure
    assert not child.feasible and child.segments == () and child.world is None
    assert failure.action == "(move-to-object-top iiwa box_3 table_0)" and failure.waypoint == "pre-grasp"
    assert failure.pose[0, 3] == pytest.approx(2.0) and failure.position_error > 0.5
    assert "pre-grasp" in str(failure) and "2.000" in str(failure) and "residual" in str(failure)


def test_far_boxes_are_out_of_top_grasp_reach_but_side_grasps_work(clutter_query):
    """box_0 and box_5 stand 0.84-0.87 m from the base: beyond a vertical gripper's reach, which is why
    the authors grasped them from the side (once the boxes in their side corridors are gone: with them the
    gripper's pre-grasp overlaps them and the clearance check prunes it)."""
    world, robot_state = clutter_query.initial_state()
    world = set_aside(world, ("box_1", "box_2", "box_6", "box_7"))
    actions = [f"(move-to-object-{mode} iiwa {box} table_0)" for box in ("box_0", "box_5") for mode in ("top", "side")]
    top_0, side_0, top_5, side_5 = clutter_query.expand(world, robot_state, actions)
    assert not top_0.feasible and not top_5.feasible and side_0.feasible and side_5.feasible
    assert top_0.failure.position_error > POSITION_TOL


# ------------------------------------------------------------------------------------------------
# belt timing and pushing
# ------------------------------------------------------------------------------------------------
def test_belt_box_is_grasped_where_it_is_when_the_motion_ends(conveyor, conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    later = dataclasses.replace(robot_state, time=4.0)
    for state in (robot_state, later):
        (child,) = conveyor_query.expand(world, state, ["(move-to-object-top iiwa box_0 belt)"])
        box = conveyor.box("box_0")
        t_end = child.end_time
        assert t_end >= state.time + sum(conveyor_query.config.top_grasp.durations) - 1e-9  # stretched at most
        assert t_end == pytest.approx(child.segments[-1].t_start + child.segments[-1].duration)
        expected = np.array(box.position) + np.array(conveyor.belt.velocity) * t_end
        np.testing.assert_allclose(segment(child, "grasp").target[:2, 3], expected[:2], atol=1e-12)


def test_push_wait_reproduces_the_recorded_example():
    # notes §7.2: box_4 2.05 m upstream of the push lane, belt 0.033 m/s, gripper in place at 36.5 s.
    wait = push_wait((0.655, -1.6, 0.846), 0.0, (0.8, 0.45, 0.0), (0.0, 0.033, 0.0), 36.5)
    assert wait == pytest.approx(2.05 / 0.033 - 36.5) and round(wait, 2) == 25.62


def test_move_to_push_waits_for_the_box_then_push_meets_it(conveyor, conveyor_query, robot):
    world, robot_state = conveyor_query.initial_state()
    (pre,) = conveyor_query.expand(world, robot_state, ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert pre.feasible
    start = segment(pre, "push-start")
    arrival = start.t_start + start.duration
    lane_y = start.target[1, 3]
    expected_wait = (lane_y - conveyor.box("box_4").position[1]) / conveyor.belt.velocity[1] - arrival
    assert pre.wait == pytest.approx(expected_wait)
    assert pre.end_time - arrival == pytest.approx(expected_wait, abs=conveyor_query.config.timing.dt)
    assert segment(pre, "wait").stationary
    (push,) = conveyor_query.expand(pre.world, pre.robot, ["(push iiwa box_4 bin_0)"])
    assert push.feasible and push.segments[0].interaction == "push"
    landed = push.world.boxes["box_4"]
    bin_0 = [b for b in conveyor.bins if b.name == "bin_0"][0]
    assert landed.where == "bin_0" and not landed.moving
    assert abs(landed.pose[0, 3] - bin_0.centre[0]) < bin_0.size[1] / 2 and abs(landed.pose[1, 3] - bin_0.centre[1]) < bin_0.size[0] / 2
    end = push.segments[0]
    position, rotation = pose_residual(world_tcp(robot, conveyor, end.goal_q), end.target)
    assert position <= POSITION_TOL and rotation <= ROTATION_TOL


def test_a_push_after_the_box_has_passed_is_pruned(conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    late = dataclasses.replace(robot_state, time=100.0)
    (child,) = conveyor_query.expand(world, late, ["(move-to-push iiwa box_4 bin_0 belt)"])
    assert not child.feasible and "crosses the push lane" in child.failure.reason and child.wait < 0


def test_push_without_waiting_is_pruned(conveyor_query):
    world, robot_state = conveyor_query.initial_state()
    (child,) = conveyor_query.expand(world, robot_state, ["(push iiwa box_4 bin_0)"])
    assert not child.feasible and "not in front of the gripper" in child.failure.reason


# ------------------------------------------------------------------------------------------------
# world state: slots, copy-on-write
# ------------------------------------------------------------------------------------------------
def grasped(query, box, mode="top"):
    world, robot_state = query.initial_state()
    for action in (f"(move-to-object-{mode} iiwa {box} table_0)", f"(grasp-{mode} iiwa {box})"):
        (request,) = query.expand(world, robot_state, [action])
        assert request.feasible, request.failure
        world, robot_state = request.world, request.robot
    return world, robot_state


def test_table_slots_are_independent_across_branches(clutter_query):
    world, robot_state = grasped(clutter_query, "box_3")
    first, second = clutter_query.expand(world, robot_state, ["(move-to-free-table iiwa box_3 table_2)"] * 2)
    assert first.world.occupied_slots["table_2"] == second.world.occupied_slots["table_2"] == {0}
    assert "table_2" not in world.occupied_slots  # the parent is untouched
    assert world.held.destination is None and first.world.held.destination == ("table_2", 0)
    with pytest.raises(ValueError):
        world.boxes["box_3"].pose[0, 3] = 0.0  # placements are read-only


def test_table_slots_are_never_reused_along_a_branch(clutter_run, clutter_query, clutter):
    plan, requests = clutter_run
    final = requests[-1].world
    table_2 = [t for t in clutter.tables if t.name == "table_2"][0]
    slots = clutter_query.slots("table_2")
    placed = {name: p for name, p in final.boxes.items() if p.where == "table_2"}
    assert set(placed) == {"box_1", "box_2", "box_3", "box_4"}
    assert len({p.slot for p in placed.values()}) == 4 == len(final.occupied_slots["table_2"])
    for placement in placed.values():  # resting on the table, at its slot (to the IK tolerance)
        assert placement.pose[2, 3] == pytest.approx(table_2.top_z + clutter.box("box_1").size[2] / 2)
        assert np.linalg.norm(placement.pose[:2, 3] - slots[placement.slot]) < 2 * POSITION_TOL
        assert table_2.contains_xy(placement.pose[:2, 3])
    assert {final.boxes[b].where for b in ("box_0", "box_5")} == {"table_1"}


# ------------------------------------------------------------------------------------------------
# throw
# ------------------------------------------------------------------------------------------------
def test_throw_release_lands_the_box_in_the_far_bin(conveyor, conveyor_query, robot):
    world, robot_state = conveyor_query.initial_state()
    for action in ("(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)"):
        (request,) = conveyor_query.expand(world, robot_state, [action])
        world, robot_state = request.world, request.robot
    (throw,) = conveyor_query.expand(world, robot_state, ["(throw iiwa box_0 bin_3)"])
    assert throw.feasible and [s.interaction for s in throw.segments] == ["hold", "hold", "throw", "free", "free"]
    landing = throw.segments[-1]  # the arm waits, still, until the box rests in the bin
    assert landing.name == "landing" and landing.stationary
    release = throw.throw
    # Independent ballistic integration (semi-implicit Euler, 0.1 ms) until the box falls to rim height.
    position, velocity, t, dt = release.position.copy(), release.velocity.copy(), 0.0, 1e-4
    bin_3 = [b for b in conveyor.bins if b.name == "bin_3"][0]
    while position[2] > bin_3.rim_z or velocity[2] > 0:
        velocity[2] -= 9.81 * dt
        position += velocity * dt
        t += dt
    assert np.linalg.norm(position - release.target) < 0.01 and t == pytest.approx(release.flight_time, abs=1e-3)
    assert abs(position[0] - bin_3.centre[0]) < bin_3.size[1] / 2 and abs(position[1] - bin_3.centre[1]) < bin_3.size[0] / 2
    # The release joint velocity moves the box centre (carried rigidly by the TCP) at the launch velocity.
    grasp = world.held.grasp
    eps = 1e-6
    ahead = (world_tcp(robot, conveyor, release.q + eps * release.qd) @ grasp)[:3, 3]
    behind = (world_tcp(robot, conveyor, release.q - eps * release.qd) @ grasp)[:3, 3]
    np.testing.assert_allclose((ahead - behind) / (2 * eps), release.velocity, atol=1e-4)
    swing, follow = segment(throw, "swing"), segment(throw, "follow-through")
    assert torch.equal(swing.goal_qd, release.qd) and torch.equal(follow.start_qd, release.qd)
    assert swing.gripper_width < follow.gripper_width  # the gripper opens at the release
    assert throw.world.boxes["box_0"].where == "bin_3" and throw.world.held is None and not throw.robot.at_contact
    # inside the velocity box, and placed for a uniform acceleration over the swing and deceleration after it
    limits = robot.planning_limits
    assert float((release.qd.abs() / limits.qd_max).max()) == pytest.approx(release.speed_ratio, rel=1e-9)
    assert release.speed_ratio <= conveyor_query.config.throw.max_speed_ratio
    windup = segment(throw, "windup")
    torch.testing.assert_close(windup.goal_q, release.q - release.qd * swing.duration / 2)
    torch.testing.assert_close(follow.goal_q, release.q + release.qd * follow.duration / 2)
    assert bool((follow.goal_q.abs() <= limits.q_max).all()) and bool((windup.goal_q.abs() <= limits.q_max).all())
    # clear of the belt (and bins, boxes) along lift -> wind-up, the swing and the follow-through: independent
    # FK of the fingertips, the TCP and (until the release) the held box's corners on the straight paths
    margin = conveyor_query.config.clearance.margin
    lowest = {name: lowest_clearance_along(robot, conveyor, world, segment(throw, name), {"box_0"}, samples=101)
              for name in ("windup", "swing", "follow-through")}
    assert min(lowest.values()) >= margin - 1e-9, lowest
    assert lowest["swing"] > 0.05  # the grid's choice clears the belt by 63 mm (data/query/conveyor.yaml)
    belt = conveyor.belt
    for name in ("windup", "swing"):  # explicitly: nothing of gripper or box below the belt top over the belt
        points = throw_points(robot, conveyor, world, segment(throw, name))
        on_belt = np.abs(points[:, 0] - belt.centre[0]) <= belt.size[0] / 2
        assert on_belt.any() and points[on_belt, 2].min() >= belt.top_z + margin, name


def throw_points(robot, scene, world, seg, samples=101):
    """World points of the fingertips, the TCP and the held box's corners along a segment's straight path."""
    s = torch.linspace(0, 1, samples, dtype=torch.float64)[:, None]
    path = seg.start_q + s * (seg.goal_q - seg.start_q)
    tcp = world_frame(robot, scene, path, "wsg_tcp")
    points = [world_frame(robot, scene, path, frame)[:, :3, 3] for frame in GRIPPER_FRAMES]
    size = np.array(scene.box(world.held.name).size)
    for corner in np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size / 2:
        points.append((tcp @ world.held.grasp @ np.r_[corner, 1.0])[:, :3])
    return np.concatenate(points)


def world_frame(robot, scene, q, frame):
    """World poses [S, 4, 4] of a robot frame along joint vectors q [S, nq] (scene base pose, plain FK)."""
    c, s = math.cos(scene.robot.yaw), math.sin(scene.robot.yaw)
    base = np.eye(4)
    base[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    base[:3, 3] = scene.robot.position
    return base @ frame_pose(robot, q, frame).numpy()


def test_a_throw_through_the_belt_is_pruned_naming_it(conveyor, robot):
    """The previous release (0.90 m, 0.20 m, -1.0 rad; 1.0 rad launch; 1 s swing, chosen for the speed ratio
    alone) swings box_0 under the belt top: the clearance check prunes it."""
    config = load_query_config("conveyor")
    old = dataclasses.replace(config.throw, release=dataclasses.replace(config.throw.release, radius=0.90, height=0.20),
                              launch_angle=1.0, durations=(2.0, 1.0, 1.0),
                              release_seed=(0.18, 1.15, -0.57, -0.68, 0.65, 0.84, -0.22))
    query = GeometricQuery(conveyor, robot, dataclasses.replace(config, throw=old))
    requests = run_plan(query, ["(move-to-object-top iiwa box_0 belt)", "(grasp-top iiwa box_0)"])
    (child,) = query.expand(requests[-1].world, requests[-1].robot, ["(throw iiwa box_0 bin_3)"])
    assert not child.feasible and child.failure.waypoint in ("windup", "swing")
    assert "above belt" in child.failure.reason and "clearance margin 20 mm" in child.failure.reason


def test_release_seed_of_the_wrong_length_is_named(conveyor, robot):
    config = load_query_config("conveyor")
    bad = dataclasses.replace(config, throw=dataclasses.replace(config.throw, release_seed=(0.0, 1.0)))
    with pytest.raises(QueryError, match="release_seed has 2 joint values"):
        GeometricQuery(conveyor, robot, bad)


def test_min_max_solution_against_random_solutions():
    """min ||y||_inf s.t. A y = b: no other solution (particular + null-space samples) has a smaller max."""
    from sydebo.query.geometry import min_max_solution

    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(3, 7)), rng.normal(size=3)
    y = min_max_solution(A, b)
    np.testing.assert_allclose(A @ y, b, atol=1e-9)
    best = np.abs(y).max()
    assert best < np.abs(np.linalg.pinv(A) @ b).max()  # strictly better than the least 2-norm one here
    null = np.linalg.svd(A)[2][3:]
    others = np.linalg.pinv(A) @ b + rng.normal(size=(20000, 4)) @ null
    assert np.abs(others).max(1).min() >= best - 1e-9
    assert min_max_solution(np.zeros((3, 7)), np.ones(3)) is None  # no solution


# ------------------------------------------------------------------------------------------------
# batching for the trajectory optimiser
# ------------------------------------------------------------------------------------------------
def test_children_batch_by_mode_and_knots(clutter_query):
    world, robot_state = clutter_query.initial_state()
    world = set_aside(world, ("box_1", "box_2", "box_6", "box_7"))
    actions = [f"(move-to-object-{m} iiwa {b} table_0)" for b in ("box_3", "box_4", "box_0") for m in ("top", "side")]
    children = clutter_query.expand(world, robot_state, actions)
    assert children[0].feasible and not children[4].feasible and children[5].feasible  # box_0: side only
    batches = batch_segments(children)
    rows = [(r, s) for batch in batches for r, s in batch.members]
    expected = [(r, s) for r, c in enumerate(children) if c.feasible for s, seg in enumerate(c.segments) if not seg.stationary]
    assert sorted(rows) == sorted(expected)
    for batch in batches:
        for b, (r, s) in enumerate(batch.members):
            seg = children[r].segments[s]
            assert seg.interaction == batch.interaction and seg.N == batch.N and batch.dt[b] == seg.dt
            assert torch.equal(batch.x0[b], torch.cat((seg.start_q, seg.start_qd)))
            assert torch.equal(batch.x_goal[b], torch.cat((seg.goal_q, torch.zeros(7, dtype=torch.float64))))
    # Continuity: each segment starts where the previous one ends; the first at the parent's q.
    for child in children:
        q = robot_state.q
        for seg in child.segments:
            assert torch.equal(seg.start_q, q)
            q = seg.goal_q
    totals = request_totals(batches, [torch.ones(batch.B, dtype=torch.float64) for batch in batches], len(children))
    assert totals.tolist() == [float(len(c.motion_segments)) for c in children]


def test_fixed_knots_make_one_batch_per_mode(clutter, robot):
    data = yaml.safe_load((QUERY_DIR / "clutter.yaml").read_text())
    data["timing"]["knots_per_segment"] = 40
    query = GeometricQuery(clutter, robot, QueryConfig.from_dict(data))
    children = query.expand(*query.initial_state(), ["(move-to-object-top iiwa box_3 table_0)", "(move-to-object-side iiwa box_4 table_0)"])
    (batch,) = batch_segments(children)
    # from rest (gripper pointing up) the top grasp turns at a transit before its pre-grasp (the side one's
    # transit is out of reach: it goes straight)
    names = [s.name for c in children for s in c.segments]
    assert names == ["transit", "pre-grasp", "grasp", "pre-grasp", "grasp"]
    assert batch.N == 40 and batch.B == len(names)
    durations = [seg.duration for child in children for seg in child.segments]
    np.testing.assert_allclose(batch.dt.numpy() * 40, durations)
    margin, qd_max = query.config.timing.velocity_margin, robot.planning_limits.qd_max
    nominal_durations = [2.5, query.config.transit.descent_duration, 0.75, 2.5, 0.75]
    for duration, nominal, seg in zip(durations, nominal_durations, [s for c in children for s in c.segments]):
        # the configured duration, or just long enough for the velocity limits (dt stretches, N stays)
        needed = margin * float(((seg.goal_q - seg.start_q).abs() / qd_max).max())
        assert duration == pytest.approx(max(nominal, needed))


# ------------------------------------------------------------------------------------------------
# the paper scenes' whole plans
# ------------------------------------------------------------------------------------------------
def assert_waypoints_reached(robot, scene, requests):
    residuals = []
    for request in requests:
        for seg in request.motion_segments:
            residuals.append(pose_residual(world_tcp(robot, scene, seg.goal_q), seg.target))
    residuals = np.array(residuals)
    assert residuals[:, 0].max() <= POSITION_TOL and residuals[:, 1].max() <= ROTATION_TOL
    limit = robot.planning_limits.q_max
    for request in requests:
        for seg in request.segments:
            assert bool((seg.goal_q.abs() <= limit + 1e-12).all())
    return residuals


def test_clutter_plan_is_kinematically_feasible(clutter_run, clutter, robot):
    plan, requests = clutter_run
    assert len(plan) == 24
    residuals = assert_waypoints_reached(robot, clutter, requests)
    transits = sum(seg.name == "transit" for request in requests for seg in request.segments)
    assert transits == TRANSITS_IN_CLUTTER_PLAN
    # 12 motions of 2 waypoints (6 approaches, 6 placements), 11 with a lift, and the transits
    assert len(residuals) == 35 + transits
    for previous, request in zip(requests, requests[1:]):
        assert request.start_time == pytest.approx(previous.end_time)
        assert torch.equal(request.segments[0].start_q, previous.segments[-1].goal_q)


def test_conveyor_plan_is_kinematically_feasible(conveyor_run, conveyor, robot):
    plan, requests = conveyor_run
    assert len(plan) == 32
    assert_waypoints_reached(robot, conveyor, requests)
    verbs = [request.action.verb for request in requests]
    assert verbs.count("throw") == 2 and verbs.count("push") == 1
    final = requests[-1].world
    targets = {"box_0": "bin_3", "box_1": "bin_1", "box_2": "bin_1", "box_3": "bin_0", "box_4": "bin_0",
               "box_5": "bin_2", "box_6": "bin_2", "box_7": "bin_3", "box_8": "bin_1"}
    assert {name: final.boxes[name].where for name in targets} == targets
    for request in requests:  # every belt box is grasped where the belt has carried it by then
        if request.action.kind == "approach":
            box = conveyor.box(request.action.box)
            expected = np.array(box.position) + np.array(conveyor.belt.velocity) * request.end_time
            np.testing.assert_allclose(segment(request, "grasp").target[:2, 3], expected[:2], atol=1e-12)
    for name, bin_name in targets.items():  # and every box lies inside its bin
        bin_ = [b for b in conveyor.bins if b.name == bin_name][0]
        local = np.abs(np.array(final.boxes[name].pose[:2, 3]) - bin_.centre)
        assert local[0] < bin_.size[1] / 2 and local[1] < bin_.size[0] / 2


# ------------------------------------------------------------------------------------------------
# timing after IK: motions stretched to the velocity limits
# ------------------------------------------------------------------------------------------------
def stretchable(request):
    """The free and hold motions of a request that the query times from the velocity limits (a throw's swing
    and follow-through keep their timing)."""
    names = [s.name for s in request.segments]
    timed = names.index("swing") if "swing" in names else len(names)
    return [s for i, s in enumerate(request.segments) if i < timed and not s.stationary and s.interaction in ("free", "hold")]


def slowest_joint_time(robot, seg) -> float:
    """max_j |Δq_j| / qd_max_j: the least time the segment could take at the velocity limits."""
    return float(((seg.goal_q - seg.start_q).abs() / robot.planning_limits.qd_max).max())


def assert_consistent_times(requests):
    """Segments follow each other without gaps, requests too; the state after a request is at its end."""
    t = requests[0].start_time
    for request in requests:
        assert request.start_time == pytest.approx(t, abs=1e-9)
        for seg in request.segments:
            assert seg.t_start == pytest.approx(t, abs=1e-9)
            t = seg.t_start + seg.duration
        assert request.end_time == pytest.approx(t, abs=1e-9) and request.robot.time == pytest.approx(t, abs=1e-9)
        held = request.world.held
        if held is not None:  # the carried box's placement is dated at the end of the request
            assert request.world.boxes[held.name].time == pytest.approx(t, abs=1e-9)


@pytest.mark.parametrize("run", ["clutter_run", "conveyor_run"])
def test_paper_plans_meet_the_velocity_bound_with_the_margin(run, request, robot):
    _, requests = request.getfixturevalue(run)
    query = request.getfixturevalue(run.replace("_run", "_query"))
    margin = query.config.timing.velocity_margin
    assert margin == 1.5
    for req in requests:  # (that stretching happens is tested with larger margins below)
        for seg in stretchable(req):
            needed = margin * slowest_joint_time(robot, seg)
            assert seg.duration >= needed * (1 - 1e-9), (req.action.name, seg.name, seg.duration, needed)
    assert_consistent_times(requests)


def test_throw_keeps_its_swing_and_follow_through_timing(conveyor_run, conveyor_query):
    _, requests = conveyor_run
    throws = [r for r in requests if r.action.verb == "throw"]
    assert len(throws) == 2
    for throw in throws:
        swing, follow = segment(throw, "swing"), segment(throw, "follow-through")
        assert (swing.duration, follow.duration) == pytest.approx(conveyor_query.config.throw.durations[1:])
        assert throw.throw.time == pytest.approx(swing.t_start + swing.duration)


def slow_config(name, margin):
    data = yaml.safe_load((QUERY_DIR / f"{name}.yaml").read_text())
    data["timing"]["velocity_margin"] = margin
    return QueryConfig.from_dict(data)


def test_a_larger_margin_stretches_motions_to_exactly_the_knots_it_needs(clutter, clutter_query, robot):
    query = GeometricQuery(clutter, robot, slow_config("clutter", 6.0))
    action = "(move-to-object-top iiwa box_3 table_0)"
    (nominal,) = clutter_query.expand(*clutter_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    dt = query.config.timing.dt
    for fast_seg, slow_seg in zip(nominal.segments, slow.segments):
        needed = 6.0 * slowest_joint_time(robot, slow_seg)
        assert slow_seg.N == max(round(fast_seg.duration / dt), math.ceil(needed / dt - 1e-9))
    assert slow.end_time > nominal.end_time + 1.0
    assert_consistent_times([slow])


def test_stretched_belt_approach_is_aimed_at_the_new_end_time(conveyor, conveyor_query, robot):
    """A longer approach ends later, when the belt has carried the box farther: the grasp is aimed at the box
    there and solved again."""
    query = GeometricQuery(conveyor, robot, slow_config("conveyor", 4.0))
    action = "(move-to-object-top iiwa box_0 belt)"
    (nominal,) = conveyor_query.expand(*conveyor_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    assert slow.feasible and slow.end_time > nominal.end_time + 0.5
    box = conveyor.box("box_0")
    expected = np.array(box.position) + np.array(conveyor.belt.velocity) * slow.end_time
    grasp = segment(slow, "grasp")
    np.testing.assert_allclose(grasp.target[:2, 3], expected[:2], atol=1e-12)
    position, rotation = pose_residual(world_tcp(robot, conveyor, grasp.goal_q), grasp.target)
    assert position <= POSITION_TOL and rotation <= ROTATION_TOL
    for seg in stretchable(slow):
        assert seg.duration >= 4.0 * slowest_joint_time(robot, seg) * (1 - 1e-9)
    (grasped,) = query.expand(slow.world, slow.robot, ["(grasp-top iiwa box_0)"])
    assert grasped.feasible  # the gripper is at the box when the motion ends


def test_stretched_push_approach_waits_less(conveyor, conveyor_query, robot):
    query = GeometricQuery(conveyor, robot, slow_config("conveyor", 4.0))
    action = "(move-to-push iiwa box_4 bin_0 belt)"
    (nominal,) = conveyor_query.expand(*conveyor_query.initial_state(), [action])
    (slow,) = query.expand(*query.initial_state(), [action])
    arrival = lambda r: segment(r, "push-start").t_start + segment(r, "push-start").duration  # noqa: E731
    assert arrival(slow) > arrival(nominal) + 1.0
    assert slow.wait == pytest.approx(nominal.wait - (arrival(slow) - arrival(nominal)))
    assert slow.end_time == pytest.approx(nominal.end_time, abs=query.config.timing.dt)  # the box arrives then


# ------------------------------------------------------------------------------------------------
# clearance: transfer moves keep the gripper and the carried box above tables, belt, bins and boxes
# ------------------------------------------------------------------------------------------------
TRANSFERS = ("transit", "pre-grasp", "pre-place", "pre-release", "pre-push", "windup", "swing", "follow-through")
GRIPPER_FRAMES = ("wsg_fingertip_left", "wsg_fingertip_right", "wsg_tcp")


def over(centre, half, yaw, points):
    c, s = math.cos(yaw), math.sin(yaw)
    local = (points[:, :2] - np.asarray(centre)) @ np.array([[c, s], [-s, c]]).T
    return np.all(np.abs(local) <= half, axis=1)


def lowest_clearance_along(robot, scene, world, seg, exclude, samples=41):
    """Independent FK along the straight joint-space path of a segment: the least height of the fingertips
    (and the held box's corners in a hold move) above the table tops, the belt, the bin rims and the other
    boxes' tops they pass over (inf: over nothing)."""
    s = torch.linspace(0, 1, samples, dtype=torch.float64)[:, None]
    path = seg.start_q + s * (seg.goal_q - seg.start_q)
    c, sn = math.cos(scene.robot.yaw), math.sin(scene.robot.yaw)
    base = np.eye(4)
    base[:3, :3] = [[c, -sn, 0], [sn, c, 0], [0, 0, 1]]
    base[:3, 3] = scene.robot.position
    points = [(base @ frame_pose(robot, path, frame).numpy())[:, :3, 3] for frame in GRIPPER_FRAMES]
    if seg.interaction in ("hold", "throw") and world.held is not None:  # the box leaves at the swing's end
        tcp = base @ frame_pose(robot, path, "wsg_tcp").numpy()
        size = np.array(scene.box(world.held.name).size)
        for corner in np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size / 2:
            points.append((tcp @ world.held.grasp @ np.r_[corner, 1.0])[:, :3])
    points = np.concatenate(points)
    obstacles = [(t.centre, np.array(t.size) / 2, t.yaw, t.top_z) for t in scene.surfaces()]
    obstacles += [(b.centre, np.array(b.size[:2]) / 2, b.yaw, b.bottom_z + b.size[2]) for b in scene.bins]
    for name, placement in world.boxes.items():
        if name in exclude or placement.where == "gripper":
            continue
        pose, size = placement.pose_at(seg.t_start), scene.box(name).size
        obstacles.append((pose[:2, 3], np.array(size[:2]) / 2, math.atan2(pose[1, 0], pose[0, 0]), pose[2, 3] + size[2] / 2))
    lowest = math.inf
    for centre, half, yaw, top in obstacles:
        inside = over(centre, half, yaw, points)
        if inside.any():
            lowest = min(lowest, float((points[inside, 2] - top).min()))
    return lowest


@pytest.mark.parametrize("run", ["clutter_run", "conveyor_run"])
def test_transfer_moves_clear_tables_belt_bins_and_boxes(run, request, robot):
    """Every move to a transit or a pre-pose keeps the fingertips (and a carried box) at least the configured
    margin above whatever it passes over, on its straight joint-space path (FK here, not the query's)."""
    scene = request.getfixturevalue(run.replace("_run", ""))
    query = request.getfixturevalue(run.replace("_run", "_query"))
    margin = query.config.clearance.margin
    _, requests = request.getfixturevalue(run)
    world = query.initial_state()[0]
    checked = 0
    for req in requests:
        exclude = {req.action.box}
        for seg in req.segments:
            assert seg.checked == (seg.name in TRANSFERS), (req.action.name, seg.name)  # what the planner re-checks
            if seg.name in TRANSFERS:
                lowest = lowest_clearance_along(robot, scene, world, seg, exclude)
                assert lowest >= margin - 1e-9, (req.action.name, seg.name, lowest)
                checked += 1
        world = req.world
    assert checked >= 12


def test_a_top_to_side_move_turns_at_a_transit(clutter_query, clutter):
    """The issue-7 case: after setting a top-grasped box down on the free table, the move to a side
    pre-grasp turns the gripper from pointing down to level. It turns at a transit first: the pre-grasp
    raised is beyond the elbow's reach so close to the base, so the transit is where the move starts (the
    lift's pose) with the pre-grasp's orientation; then the gripper travels level and lowers onto the pre-grasp."""
    (child,) = run_plan(clutter_query, ["(move-to-object-top iiwa box_3 table_0)", "(grasp-top iiwa box_3)",
                                       "(move-to-free-table iiwa box_3 table_2)", "(release iiwa box_3 table_2)",
                                       "(move-to-object-side iiwa box_1 table_0)"])[-1:]
    assert [s.name for s in child.segments] == ["lift", "transit", "pre-grasp", "grasp"]
    lift, transit, pre = child.segments[:3]
    np.testing.assert_allclose(transit.target[:3, :3], pre.target[:3, :3], atol=1e-12)
    np.testing.assert_allclose(transit.target[:3, 3], lift.target[:3, 3], atol=1e-12)
    assert transit.target[2, 3] > pre.target[2, 3] + 0.2


def test_a_move_that_passes_too_low_is_pruned_naming_the_obstacle(clutter, robot):
    config = load_query_config("clutter")
    strict = dataclasses.replace(config, transit=None, clearance=dataclasses.replace(config.clearance, margin=0.1))
    query = GeometricQuery(clutter, robot, strict)
    world, robot_state = query.initial_state()
    requests = run_plan(query, ["(move-to-object-top iiwa box_3 table_0)", "(grasp-top iiwa box_3)",
                                "(move-to-free-table iiwa box_3 table_2)", "(release iiwa box_3 table_2)"])
    (child,) = query.expand(requests[-1].world, requests[-1].robot, ["(move-to-object-side iiwa box_1 table_0)"])
    assert not child.feasible and child.failure.waypoint == "pre-grasp"
    assert "table_0" in child.failure.reason and "clearance margin 100 mm" in child.failure.reason


def test_ik_keeps_off_the_joint_limits(clutter_run, clutter_query, robot):
    _, requests = clutter_run
    bound = robot.planning_limits.q_max - clutter_query.config.ik.joint_margin
    for req in requests:
        for seg in req.motion_segments:
            assert bool((seg.goal_q.abs() <= bound + 1e-9).all()), (req.action.name, seg.name)
