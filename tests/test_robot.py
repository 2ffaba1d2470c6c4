"""The robot model: the checked-in URDF, its parsing, limits and bad input."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from sydebo.robot import ROBOTS_DIR, RobotModelError, load_robot

pinocchio = pytest.importorskip("pinocchio")


def test_checked_in_urdf_is_the_generator_output():
    spec = importlib.util.spec_from_file_location("build_iiwa7_urdf", ROBOTS_DIR / "build_iiwa7_urdf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (ROBOTS_DIR / "iiwa7.urdf").read_text() == module.build_urdf()


def test_model_matches_pinocchio_body_for_body(robot, pin_model):
    assert robot.nq == pin_model.nq == 7
    assert list(robot.joint_names) == list(pin_model.names)[1:]
    for i in range(robot.nq):
        inertia = pin_model.inertias[i + 1]
        placement = pin_model.jointPlacements[i + 1]
        assert robot.mass[i].item() == pytest.approx(inertia.mass, abs=1e-12)
        np.testing.assert_allclose(robot.first_moment[i].numpy(), inertia.mass * inertia.lever, atol=1e-12)
        np.testing.assert_allclose(robot.joint_translation[i].numpy(), placement.translation, atol=1e-12)
        np.testing.assert_allclose(robot.joint_rotation[i].numpy(), placement.rotation, atol=1e-12)
    for frame in ("iiwa_link_ee", "wsg_tcp", "wsg_fingertip_left", "wsg_fingertip_right"):
        assert pin_model.existFrame(frame)
        assert frame in robot.frames


def test_physical_facts():
    robot = load_robot()
    # IIWA7 arm 17.5 kg plus the WSG-50, fingers and connector (about 1.07 kg); the base is fixed.
    assert robot.mass.sum().item() == pytest.approx(17.5 + 0.988882 + 0.031852 + 0.1, abs=1e-9)
    np.testing.assert_allclose(robot.q_upper.numpy(), [2.96706, 2.0944, 2.96706, 2.0944, 3.05433, 2.0944, 3.05433])
    limits = robot.planning_limits
    np.testing.assert_allclose(limits.q_max.numpy(), [2.8, 2.0944, 2.8, 2.0944, 2.8, 2.0944, 2.8])
    np.testing.assert_allclose(limits.qd_max.numpy(), [1.0, 1.0, 1.4, 2.0, 2.2, 2.5, 2.5])
    np.testing.assert_allclose(limits.tau_max.numpy(), [150, 150, 80, 80, 80, 30, 30])
    np.testing.assert_allclose(robot.contact_limits.tau_max.numpy(), [100, 100, 50, 50, 50, 30, 30])


def test_to_changes_dtype_everywhere(robot):
    single = robot.to(dtype=torch.float32)
    assert single.dtype == torch.float32
    assert single.frames["wsg_tcp"].translation.dtype == torch.float32
    assert single.planning_limits.q_max.dtype == torch.float32
    assert robot.dtype == torch.float64  # the original is untouched


def test_unknown_robot_names_the_known_ones():
    with pytest.raises(RobotModelError, match="unknown robot 'iiwa99'.*iiwa7"):
        load_robot("iiwa99")


def test_missing_urdf(tmp_path):
    with pytest.raises(RobotModelError, match="URDF not found"):
        load_robot(str(tmp_path / "nothing.urdf"))


def _copy_with(tmp_path: Path, old: str, new: str) -> Path:
    text = (ROBOTS_DIR / "iiwa7.urdf").read_text()
    assert old in text
    path = tmp_path / "broken.urdf"
    path.write_text(text.replace(old, new, 1))
    (tmp_path / "broken_limits.yaml").write_text((ROBOTS_DIR / "iiwa7_limits.yaml").read_text())
    return path


def test_malformed_xml_names_file_and_line(tmp_path):
    path = _copy_with(tmp_path, '<link name="iiwa_link_3">', '<link name="iiwa_link_3"')
    with pytest.raises(RobotModelError, match=r"malformed URDF .*broken\.urdf.*line \d+"):
        load_robot(str(path))


def test_unknown_link_in_joint(tmp_path):
    path = _copy_with(tmp_path, '<child link="iiwa_link_4"/>', '<child link="iiwa_link_44"/>')
    with pytest.raises(RobotModelError, match="iiwa_joint_4.*unknown child link 'iiwa_link_44'"):
        load_robot(str(path))


def test_unsupported_joint_type(tmp_path):
    path = _copy_with(tmp_path, 'name="iiwa_joint_2" type="revolute"', 'name="iiwa_joint_2" type="prismatic"')
    with pytest.raises(RobotModelError, match="iiwa_joint_2.*'prismatic'"):
        load_robot(str(path))


def test_bad_number(tmp_path):
    path = _copy_with(tmp_path, '<mass value="4"/>', '<mass value="four"/>')
    with pytest.raises(RobotModelError, match="mass"):
        load_robot(str(path))


def test_limits_yaml_errors(tmp_path):
    limits = tmp_path / "limits.yaml"
    limits.write_text("free_motion:\n  q_max: 2.8\n  qd_max: [1, 2]\n  tau_max: 10\n")
    with pytest.raises(RobotModelError, match="qd_max must be"):
        load_robot("iiwa7", limits=limits)
    limits.write_text("contact: {}\n")
    with pytest.raises(RobotModelError, match="missing section 'free_motion'"):
        load_robot("iiwa7", limits=limits)


def test_unknown_frame_names_known_frames(robot):
    with pytest.raises(KeyError, match="no frame 'gripper'.*wsg_tcp"):
        robot.frame("gripper")


def test_payload_matches_pinocchio_with_the_same_body_appended(robot, pin_model):
    """`with_payload` (a box merged into the TCP's link) against Pinocchio's inertia of the link plus the
    payload placed at the same pose: RNEA at random states to 1e-9."""
    import pinocchio

    from sydebo.dynamics import rnea
    from sydebo.robot import with_payload

    rotation = pinocchio.rpy.rpyToMatrix(0.1, -0.2, 0.3)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, [0.01, -0.02, 0.04]
    loaded = with_payload(robot, "wsg_tcp", pose, 0.1, (3.6e-4, 6.15e-5, 3.6e-4))
    model = pin_model.copy()
    frame = model.frames[model.getFrameId("wsg_tcp")]
    payload = pinocchio.Inertia(0.1, np.zeros(3), np.diag([3.6e-4, 6.15e-5, 3.6e-4]))
    model.inertias[frame.parentJoint] += (frame.placement * pinocchio.SE3(rotation, pose[:3, 3])).act(payload)
    data = model.createData()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, v, a = rng.normal(size=(3, 7))
        ours = rnea(loaded, torch.tensor(q), torch.tensor(v), torch.tensor(a)).numpy()
        np.testing.assert_allclose(ours, pinocchio.rnea(model, data, q, v, a), atol=1e-9, rtol=1e-9)
    assert float(loaded.mass.sum() - robot.mass.sum()) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="3 principal inertias"):
        with_payload(robot, "wsg_tcp", pose, 0.1, (1.0, 1.0))
