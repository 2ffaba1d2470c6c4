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
