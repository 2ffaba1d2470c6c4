import pytest

from sydebo.trajectory import RunData

from .helpers import Q_GOAL, Q_HOME, planned_segment


@pytest.fixture(scope="package")
def smooth_run(robot):
    """A 2 s move from Q_HOME to Q_GOAL, dynamically consistent on the planning model."""
    return RunData([planned_segment(robot, Q_HOME, Q_GOAL, 2.0)])


@pytest.fixture(scope="package")
def upstream_scene():
    """One box 0.9 m upstream on the belt: the plan waits about 14 s for it, so a belt 20 % fast brings it
    about 9 cm early, far outside the gripper."""
    from sydebo.scenes import generate_conveyor_scene

    return generate_conveyor_scene(1, seed=0, first_y=-0.9)


@pytest.fixture(scope="package")
def upstream_plan(upstream_scene, robot):
    from planned import quick_plan

    return quick_plan(upstream_scene, robot)
