import pytest

from sydebo.trajectory import RunData

from .helpers import Q_GOAL, Q_HOME, planned_segment


@pytest.fixture(scope="package")
def smooth_run(robot):
    """A 2 s move from Q_HOME to Q_GOAL, dynamically consistent on the planning model."""
    return RunData([planned_segment(robot, Q_HOME, Q_GOAL, 2.0)])
