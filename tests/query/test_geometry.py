"""Placement geometry (sydebo.query.geometry)."""

from __future__ import annotations

import numpy as np

from sydebo.query.geometry import min_max_solution


def test_min_max_solution_against_random_solutions():
    """min ||y||_inf s.t. A y = b: no other solution (particular + null-space samples) has a smaller max."""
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



def test_bin_release_points_spread_over_the_open_area_by_brute_force():
    """The release point into a bin that already holds boxes: the open point nearest to the base among
    those at least the spacing from every box, against a brute-force scan of the conveyor's bin_1 (its
    open area written out here: the footprint, turned 90 degrees, shrunk by the wall margin and the box's
    half extent, less the belt grown by the surface clearance)."""
    from sydebo.query.geometry import bin_release_point
    from sydebo.scenes import load_scene

    scene = load_scene("conveyor")
    bin_ = next(b for b in scene.bins if b.name == "bin_1")
    half_extent, wall_margin, clearance, spacing = 0.0325, 0.08, 0.05, 0.15
    inset = wall_margin + half_extent
    x, y = np.meshgrid(np.arange(0.9 - 0.315 + inset, 0.9 + 0.315 - inset + 1e-9, 0.001),
                       np.arange(-0.245 + inset, 0.245 - inset + 1e-9, 0.001), indexing="ij")
    grid = np.stack((x.ravel(), y.ravel()), 1)
    grid = grid[grid[:, 0] > 0.6 + 0.2 + clearance]  # beyond the belt's far edge and the clearance
    base = np.asarray(scene.robot.position[:2])

    def expected(occupied):
        gap = np.linalg.norm(grid[:, None] - occupied[None], axis=2).min(1) if len(occupied) else np.full(len(grid), np.inf)
        free = grid[gap >= spacing]
        return free[np.argmin(np.linalg.norm(free - base, axis=1))]

    occupied = np.zeros((0, 2))
    for _ in range(3):
        point = bin_release_point(scene, bin_, half_extent, wall_margin, clearance, occupied=occupied, spacing=spacing)
        best = expected(occupied)
        assert np.linalg.norm(point - base) <= np.linalg.norm(best - base) + 0.005  # the 5 mm search grid
        if len(occupied):
            assert np.linalg.norm(occupied - point, axis=1).min() >= spacing - 1e-9
        occupied = np.vstack((occupied, point))
    crowded = bin_release_point(scene, bin_, half_extent, wall_margin, clearance, occupied=occupied, spacing=5.0)
    gaps = np.linalg.norm(grid[:, None] - occupied[None], axis=2).min(1)
    assert np.linalg.norm(occupied - crowded, axis=1).min() >= gaps.max() - 0.005  # no free point: the most open
