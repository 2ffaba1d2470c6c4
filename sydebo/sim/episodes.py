"""Seeded episodes: one plan executed in many disturbed worlds, open loop and reactive.

An episode is (magnitude, mode, seed): its world is `Disturbance.sample` at the magnitude from the
seed (within `SampleRanges`), the same world for both modes, and the executor's sensor noise is seeded
by it too, so an episode is reproduced by its three numbers. `run_episodes` runs a grid of them, in
worker processes when asked (each on the library's torch thread count, `sydebo.threads`: one by
default), and returns one row per episode (`episode_row`) and one per replan.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
from typing import Callable, Iterable

import numpy as np
import pandas as pd

from .disturbance import Disturbance, SampleRanges
from .executor import ExecutionConfig, ExecutionReport, episode_disturbance, episode_row, execute

MODES = {"open loop": False, "reactive": True}


@dataclasses.dataclass(frozen=True)
class Episode:
    """One episode: ``index`` (its number in the grid), ``seed``, ``magnitude`` (None: no disturbance)
    and ``mode`` ("open loop" or "reactive")."""

    index: int
    seed: int
    magnitude: float | None
    mode: str

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {self.mode!r}")


def episode_grid(magnitudes: Iterable[float | None], modes: Iterable[str], episodes: int, seed: int = 0) -> list[Episode]:
    """Every (magnitude, mode) with ``episodes`` seeds each (``seed``, ``seed + 1``, ...: the same worlds
    for every mode)."""
    grid = [(m, mode, seed + k) for m in magnitudes for mode in modes for k in range(episodes)]
    return [Episode(i, s, m, mode) for i, (m, mode, s) in enumerate(grid)]


def run_episode(plan, scene, episode: Episode, ranges: SampleRanges = SampleRanges(),
                config: ExecutionConfig = ExecutionConfig(), disturbance: Disturbance | None = None) -> ExecutionReport:
    """Execute ``plan`` in ``episode``'s world (``disturbance`` as given, else the sampled one)."""
    world = episode_disturbance(scene, episode.seed, episode.magnitude, disturbance, ranges)
    return execute(plan, scene, world, replan=MODES[episode.mode],
                   config=dataclasses.replace(config, observation_seed=episode.seed))


def run_episodes(plan, scene, episodes: list[Episode], ranges: SampleRanges = SampleRanges(),
                 config: ExecutionConfig = ExecutionConfig(), workers: int = 1,
                 progress: Callable[[dict], None] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run ``episodes`` (in ``workers`` processes); ``progress(row)`` is called as each finishes.
    Returns (one row per episode: `episode_row` and its ``failures``; one row per replan with its episode)."""
    rows, replans = [], []
    jobs = [(plan, scene, e, ranges, config) for e in episodes]
    if workers <= 1:
        results = (_episode_job(job) for job in jobs)
        for row, table in results:
            _collect(row, table, rows, replans, progress)
    else:
        context = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked torch threads
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
            for future in concurrent.futures.as_completed([pool.submit(_episode_job, job) for job in jobs]):
                _collect(*future.result(), rows, replans, progress)
    table = pd.DataFrame(rows).sort_values("episode", kind="stable").reset_index(drop=True) if rows else pd.DataFrame()
    return table, pd.concat(replans, ignore_index=True) if replans else pd.DataFrame()


def _collect(row, table, rows, replans, progress) -> None:
    rows.append(row)
    if len(table):
        replans.append(table)
    if progress is not None:
        progress(row)


def _episode_job(job) -> tuple[dict, pd.DataFrame]:
    """One episode in a worker: its row and its replans (the report's time series stay in the worker)."""
    plan, scene, episode, ranges, config = job
    report = run_episode(plan, scene, episode, ranges, config)
    row = episode_row(episode.index, episode.seed, episode.magnitude, MODES[episode.mode], report)
    row["failures"] = "; ".join(report.outcome.failures())
    table = report.replans.assign(episode=episode.index, seed=episode.seed, mode=episode.mode,
                                  magnitude=np.nan if episode.magnitude is None else episode.magnitude)
    return row, table
