"""Forward kinematics and frame Jacobians against pytorch-kinematics, a second independent oracle.

Convention mapping: pytorch-kinematics' ``SerialChain.jacobian(q)`` for the chain ending at a link is
[linear; angular] = (velocity of the link frame's origin, angular velocity), both in the chain
root's (the robot base's) axes, i.e. exactly ``frame_jacobian(..., reference="world")`` (Pinocchio's
LOCAL_WORLD_ALIGNED); ``reference="local"`` is the same twist in the frame's axes,
diag(Rᵀ, Rᵀ) J with R the frame's rotation. A chain ending mid-arm has only its own joints' columns;
ours has zeros for the joints beyond it. The IK test checks sydebo's IK results with the oracle's FK
and its success count against pytorch-kinematics' IK (benchmarks/bench_ik.py compares the two in full).
"""

import dataclasses

import pytest
import torch

from sydebo import kinematics

pk = pytest.importorskip("pytorch_kinematics")
from pk_oracle import float64_chain, ik_starts, pk_inverse_kinematics, serial_chain  # noqa: E402

FRAMES = ("wsg_tcp", "iiwa_link_ee", "wsg_fingertip_left", "wsg_fingertip_right", "iiwa_link_4")
TOLERANCE = 1e-10


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Small batches: on a shared 2-core machine intra-op threads only contend (the IK test took 36 s
    with 2 threads under load, 2 s with 1)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tree(robot):
    return float64_chain(robot.urdf_path)


@pytest.fixture(scope="module")
def q(robot):
    """256 joint vectors uniform within the URDF limits."""
    generator = torch.Generator().manual_seed(7)
    u = torch.rand(256, robot.nq, generator=generator, dtype=torch.float64)
    return robot.q_lower + u * (robot.q_upper - robot.q_lower)


def test_the_pinned_version():
    from importlib.metadata import version

    assert version("pytorch-kinematics") == "0.10.0"


def test_joints_limits_and_frames_are_read_alike(robot, tree):
    assert tuple(tree.get_joint_parameter_names()) == robot.joint_names
    assert torch.equal(tree.low, robot.q_lower) and torch.equal(tree.high, robot.q_upper)
    assert set(tree.get_frame_names(exclude_fixed=False)) == set(robot.frames)


def test_every_frame_pose_matches(robot, tree, q):
    poses = tree.forward_kinematics(q)
    worst = {name: (poses[name].get_matrix() - kinematics.frame_pose(robot, q, name)).abs().max().item()
             for name in robot.frames}
    assert max(worst.values()) <= TOLERANCE, worst


@pytest.mark.parametrize("frame", FRAMES)
def test_frame_pose_and_jacobians_match(robot, tree, q, frame):
    chain = serial_chain(tree, frame)
    n = len(chain.get_joint_parameter_names())
    expected_jac, expected_pose = chain.jacobian(q[:, :n], ret_eef_pose=True)
    pose = kinematics.frame_pose(robot, q, frame)
    world = kinematics.frame_jacobian(robot, q, frame)
    local = kinematics.frame_jacobian(robot, q, frame, reference="local")
    assert (pose - expected_pose).abs().max().item() <= TOLERANCE
    assert (world[..., :n] - expected_jac).abs().max().item() <= TOLERANCE
    rt = expected_pose[:, :3, :3].transpose(-1, -2)
    expected_local = torch.cat((rt @ expected_jac[:, :3], rt @ expected_jac[:, 3:]), -2)
    assert (local[..., :n] - expected_local).abs().max().item() <= TOLERANCE
    assert bool((world[..., n:] == 0).all()) and bool((local[..., n:] == 0).all())


# the query's IK options (data/query/*.yaml `ik:`)
IK_OPTIONS = dict(frame="wsg_tcp", n_seeds=8, position_tolerance=5e-3, rotation_tolerance=0.05, max_iterations=100,
                  seed=0)
JOINT_MARGIN = 0.05  # the query's IK box is the planning box less this (data/query/*.yaml)


def oracle_errors(chain, q, target):
    """(position [B], rotation angle [B]) of the chain's end at q from the targets, by pytorch-kinematics."""
    reached = chain.forward_kinematics(q).get_matrix()
    turn = pk.quaternion_multiply(pk.matrix_to_quaternion(target[:, :3, :3]),
                                  pk.quaternion_invert(pk.matrix_to_quaternion(reached[:, :3, :3])))
    return (reached[:, :3, 3] - target[:, :3, 3]).norm(dim=-1), pk.quaternion_to_axis_angle(turn).norm(dim=-1)


def test_ik_solutions_hold_under_the_oracle_and_keep_up_with_its_ik(robot, tree):
    """32 reachable TCP targets, random seeds, the query's IK options and box: sydebo's IK reports the
    oracle's residuals and success flags, stays in the box, and solves nearly as many targets as
    pytorch-kinematics' PseudoInverseIK from the same starts (at most 2 fewer)."""
    q_max = robot.planning_limits.q_max - JOINT_MARGIN
    ik_robot = dataclasses.replace(robot, planning_limits=dataclasses.replace(robot.planning_limits, q_max=q_max))
    generator = torch.Generator().manual_seed(11)
    q_true, q_seed = (2 * torch.rand(2, 32, robot.nq, generator=generator, dtype=torch.float64) - 1) * q_max
    chain = serial_chain(tree, IK_OPTIONS["frame"])
    target = chain.forward_kinematics(q_true).get_matrix()
    result = kinematics.inverse_kinematics(ik_robot, target, q_seed=q_seed, **IK_OPTIONS)
    position, rotation = oracle_errors(chain, result.q, target)
    assert (result.position_error - position).abs().max().item() <= TOLERANCE
    assert (result.rotation_error - rotation).abs().max().item() <= TOLERANCE
    solved = (position <= IK_OPTIONS["position_tolerance"]) & (rotation <= IK_OPTIONS["rotation_tolerance"])
    assert torch.equal(result.success, solved)
    assert bool((result.q.abs() <= q_max + 1e-12).all())

    starts = ik_starts(q_seed, q_max, IK_OPTIONS["n_seeds"], IK_OPTIONS["seed"])
    q_pk, _ = pk_inverse_kinematics(chain, target, q_seed, starts, q_max, IK_OPTIONS["position_tolerance"],
                                    IK_OPTIONS["rotation_tolerance"], IK_OPTIONS["max_iterations"])
    position, rotation = oracle_errors(chain, q_pk, target)
    pk_solved = (position <= IK_OPTIONS["position_tolerance"]) & (rotation <= IK_OPTIONS["rotation_tolerance"])
    assert int(solved.sum()) >= int(pk_solved.sum()) - 2
