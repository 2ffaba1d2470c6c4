"""Shared fixtures: the IIWA7 model and its independent Pinocchio counterpart (test oracle)."""

import pytest
import torch

from sydebo.robot import load_robot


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
