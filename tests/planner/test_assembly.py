"""Assembly: the boxes a plan moves are recorded where the refined trajectory leaves them, and the
gripper's wrench on a carried box is in the dynamics and recorded."""

import numpy as np

from .helpers import check_boxes_on_tables


def test_held_boxes_are_recorded_and_end_on_their_tables(scene, refined):
    check_boxes_on_tables(scene, refined, {"box_1": "table_2", "box_0": "table_1"})
    grasp, move, release = refined.segments[1], refined.segments[2], refined.segments[3]
    assert set(move.object_poses) == {"box_1"} and set(release.object_poses) == {"box_1"}
    # the grasp starts where the box stood; the box stays put while the gripper opens
    start = {b.name: np.array(b.position) for b in scene.boxes}["box_1"]
    assert np.abs(grasp.object_poses["box_1"][0, :3] - start).max() <= 0.01
    assert np.abs(release.object_poses["box_1"] - release.object_poses["box_1"][0]).max() <= 1e-9
    assert refined.continuity(atol=1e-9) == []  # object poses continue across segments too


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
