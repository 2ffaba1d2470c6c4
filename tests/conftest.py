"""Shared fixtures: the IIWA7 model and its independent Pinocchio counterpart (test oracle), and the
two-box clutter plan (planner_quick.yaml, refined), planned once per test session and saved once."""

from pathlib import Path

import pytest
import torch

from planned import quick_plan
from sydebo.robot import load_robot

REPO = Path(__file__).resolve().parent.parent


def pytest_collection_modifyitems(config, items):
    """GPU tests skip cleanly where no CUDA device exists."""
    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def robot():
    return load_robot("iiwa7")


@pytest.fixture(scope="session")
def pin_model(robot):
    pinocchio = pytest.importorskip("pinocchio")
    return pinocchio.buildModelFromUrdf(robot.urdf_path)


@pytest.fixture
def pin_data(pin_model):
    return pin_model.createData()


@pytest.fixture(scope="session")
def random_states(robot):
    """128 random states well inside the joint limits, with velocities, accelerations and torques."""
    generator = torch.Generator().manual_seed(1234)
    n = robot.nq
    q_max = robot.planning_limits.q_max
    q = (2 * torch.rand(128, n, generator=generator, dtype=torch.float64) - 1) * q_max
    qd = 2.0 * torch.randn(128, n, generator=generator, dtype=torch.float64)
    qdd = 5.0 * torch.randn(128, n, generator=generator, dtype=torch.float64)
    tau = 30.0 * torch.randn(128, n, generator=generator, dtype=torch.float64)
    return q, qd, qdd, tau


@pytest.fixture(scope="session")
def two_box_scene():
    """One red box behind one black box on the clutter table (`generate_clutter_scene(2, group_size=2)`)."""
    from sydebo.scenes import generate_clutter_scene

    return generate_clutter_scene(2, seed=0, group_size=2)


@pytest.fixture(scope="session")
def pillar_scene():
    """The clutter scene with one obstacle: a yawed pillar standing on the goal table."""
    import dataclasses

    from sydebo.scenes import Obstacle, load_scene

    pillar = Obstacle(name="pillar", centre=(0.0, 0.9, 0.836), size=(0.2, 0.12, 0.2), yaw=0.3)
    return dataclasses.replace(load_scene("clutter"), obstacles=(pillar,))


@pytest.fixture(scope="session")
def two_box_plan(two_box_scene, robot):
    """The two-box scene planned and refined with planner_quick.yaml (8 actions; about 20 s on 2 cores).
    Shared by every test that needs a refined plan: treat it as read-only."""
    return quick_plan(two_box_scene, robot)


@pytest.fixture(scope="session")
def two_box_run(two_box_plan, tmp_path_factory) -> Path:
    """`two_box_plan`'s run folder (`sydebo.records.save_plan`); read-only: copy it to add files."""
    from sydebo.records import save_plan

    return save_plan(two_box_plan, tmp_path_factory.mktemp("two_box") / "run")
