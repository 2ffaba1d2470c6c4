"""The planner tests' shared plans and settings: the two-box clutter plan refined once per session
(tests/conftest.py)."""

import pytest


@pytest.fixture(scope="package")
def scene(two_box_scene):
    return two_box_scene


@pytest.fixture(scope="package")
def refined(two_box_plan):
    return two_box_plan
