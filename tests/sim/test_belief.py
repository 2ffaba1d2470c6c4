"""The executor's belief: the belt velocity fitted to its own observations, and when it may act on it."""

import numpy as np
import pytest

from sydebo.sim.belief import Belief

from .helpers import BELT_TOP, BELT_VELOCITY, belt_scene

RATE = 20.0  # Hz, the executor's default observation rate
START = np.array([0.6, -0.5, BELT_TOP + 0.085])


def observe(belief, times, speed_of):
    """Feed ``belief`` the riding box's poses at ``times``, its y advancing at ``speed_of(t)``."""
    y = START[1]
    for k, t in enumerate(times):
        if k:
            y += speed_of(t) * (t - times[k - 1])
        belief.update(t, {"box_0": np.array([START[0], y, START[2], 1.0, 0.0, 0.0, 0.0])})


@pytest.fixture
def belief():
    return Belief(belt_scene(), window=1.0)


def test_a_steady_belt_is_settled_with_its_velocity(belief):
    observe(belief, np.arange(0.0, 2.0, 1 / RATE), lambda t: 1.2 * BELT_VELOCITY[1])
    assert belief.belt_settled()
    np.testing.assert_allclose(belief.belt_velocity(), [0.0, 1.2 * BELT_VELOCITY[1], 0.0], atol=1e-12)


def test_a_belt_starting_within_the_window_is_not_settled(belief):
    """Half the window still, half running: the one slope is half the true speed, above the 'running'
    threshold, and would predict the box far too late; the two halves' slopes disagree."""
    observe(belief, np.arange(0.0, 1.3, 1 / RATE), lambda t: 0.0 if t < 0.6 else 1.4 * BELT_VELOCITY[1])
    assert np.linalg.norm(belief.belt_velocity()) >= 0.5 * BELT_VELOCITY[1]  # the single fit alone would pass
    assert not belief.belt_settled()
    observe(belief, np.arange(1.3, 2.7, 1 / RATE), lambda t: 1.4 * BELT_VELOCITY[1])
    assert belief.belt_settled()


def test_a_belt_that_has_not_started_is_not_settled_and_predicts_with_the_plan(belief):
    observe(belief, np.arange(0.0, 0.2, 1 / RATE), lambda t: 0.0)
    assert not belief.belt_settled()
    np.testing.assert_allclose(belief.belt_velocity(), BELT_VELOCITY)  # too short a span: the planned velocity
    np.testing.assert_allclose(belief.position("box_0", 1.15), START + np.array(BELT_VELOCITY) * 1.0, atol=1e-12)


def test_a_box_held_back_on_the_belt_does_not_drag_the_estimate():
    """Three boxes on the belt, one of them held still (pressed against something): the median of the
    boxes' slopes is the belt's; a pooled fit would say two thirds of it."""
    from .helpers import robot_and_tables

    boxes = [{"name": f"box_{k}", "colour": "red", "size": [0.06, 0.06, 0.17],
              "position": [0.6, -0.5 + 0.2 * k, BELT_TOP + 0.085]} for k in range(3)]
    scene = robot_and_tables(boxes=boxes, sorting={"red": [], "black": []}, name="three_boxes_on_a_belt",
                             belt={"name": "belt", "centre": [0.6, 0.0], "size": [0.4, 10.0], "top_z": BELT_TOP,
                                   "velocity": list(BELT_VELOCITY)})
    belief = Belief(scene, window=1.0)
    for t in np.arange(0.0, 2.0, 1 / RATE):
        belief.update(t, {f"box_{k}": np.array([0.6, -0.5 + 0.2 * k + (0.0 if k == 1 else BELT_VELOCITY[1] * t),
                                                 START[2], 1.0, 0.0, 0.0, 0.0]) for k in range(3)})
    assert belief.belt_settled()
    np.testing.assert_allclose(belief.belt_velocity(), BELT_VELOCITY, atol=1e-12)
