"""Parameter sweeps of the planner: YAML-configured grids of points, run in parallel processes (or on a
Ray cluster), one run folder per point, resumable, collected into one pandas table.

    SweepConfig.load("experiments/configs/scalability_smoke.yaml")
      -> points(): the union over the config's grids of the Cartesian product of their axes
         (objects, group_size, decompose, seed, scene_seed); each `Point` has a stable id (a hash of
         its parameters, the resolved planner settings and, for a scene file, the file's content)
      -> run_sweep(config, workers=2): every point not complete yet is planned by `run_point` in a
         worker process (spawn; the planner on one torch thread: `sydebo.threads`) into
         ``OUT/runs/<name>/`` (``point.json``, the plan's run folder streamed by a
         `sydebo.records.RunWriter` with its ``plan.json``, ``error.txt`` on an exception) and marked
         complete by ``result.json`` (its table row), written atomically and last
      -> collect(config): ``OUT/table.parquet`` and ``OUT/table.csv``, one row per point, in point order

A point that raises, or whose plan is not solved, is complete with its status and error recorded; it
never stops the sweep. A point interrupted mid-run has no ``result.json``: the next run of the sweep
clears its folder and plans it again, and skips every complete one. An interrupt of the sweep itself
(`sydebo.records.Interrupted`, from SIGINT or SIGTERM under `sydebo.records.stop_on_signals`) stops the
local workers at once: each closes its point's run file as interrupted. See docs/sweeps.md.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import hashlib
import itertools
import json
import multiprocessing
import os
import secrets
import shutil
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import pandas as pd

from sydebo.config import CHECKS, build, read_yaml, setting
from sydebo.datafiles import is_file
from sydebo.errors import ConfigError, SydeboError
from sydebo.planner import PlannerConfig
from sydebo.scenes import SCENES_DIR, Scene, generate_clutter_scene, generate_conveyor_scene, load_scene

GENERATORS = {"generated_clutter": generate_clutter_scene, "generated_conveyor": generate_conveyor_scene}
BUILT_IN_SCENES = ("clutter", "conveyor")
AXES = ("objects", "group_size", "decompose", "seed", "scene_seed")
AXIS_CHECKS = {"objects": "at_least_one", "group_size": "at_least_one", "seed": "seed", "scene_seed": "seed"}
BACKENDS = ("local", "ray")
RESULT_FILE = "result.json"  # the completion marker: the point's table row, written atomically, last
POINT_FILE = "point.json"
ERROR_FILE = "error.txt"
STOP_GRACE = 1.0  # s an interrupted worker has to close its run file after SIGTERM, before SIGKILL
TABLE_FILE, TABLE_CSV = "table.parquet", "table.csv"
# The table's statistics and timing columns (sydebo.planner `Plan.stats`, `Plan.timings`).
STAT_KEYS = ("nodes_expanded", "nodes_generated", "edges_pruned", "to_calls", "stage1_ddp_calls", "stage1_problems",
             "stage2_admm_calls", "refinement_calls", "searches")
TIMING_PHASES = ("query", "stage1_ddp", "stage2_admm", "lookahead", "search", "total")


class SweepError(SydeboError):
    """A sweep that cannot be run (an unknown or missing backend, a bad worker count)."""


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Grid:
    """One grid of a sweep: the values of each axis (the points are their Cartesian product).
    ``objects``, ``group_size`` and ``scene_seed`` are None for a fixed scene (built-in or file)."""

    objects: tuple[int | None, ...]
    group_size: tuple[int | None, ...]
    decompose: tuple[bool, ...]
    seed: tuple[int, ...]
    scene_seed: tuple[int | None, ...]


@dataclasses.dataclass(frozen=True)
class Point:
    """One planner run of a sweep. ``scene_file`` / ``scene_digest``: the scene YAML and a hash of its
    content (fixed scenes); ``planner``: the resolved `PlannerConfig` as a mapping."""

    scenario: str
    objects: int | None
    group_size: int | None
    decompose: bool
    seed: int
    scene_seed: int | None
    planner: Mapping[str, Any]
    scene_file: str | None = None
    scene_digest: str | None = None

    @property
    def id(self) -> str:
        """12 hex digits of the SHA-256 of every parameter (the scene file by content, not by path)."""
        fields = {k: v for k, v in dataclasses.asdict(self).items() if k != "scene_file"}
        return hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode()).hexdigest()[:12]

    @property
    def name(self) -> str:
        """The run folder's name: the readable parameters and the id."""
        parts = [self.scenario if self.scene_file is None else Path(self.scene_file).stem]
        if self.objects is not None:
            parts += [f"n{self.objects}", f"g{self.group_size}", f"ss{self.scene_seed}"]
        parts += ["dec" if self.decompose else "mono", f"s{self.seed}", self.id]
        return "-".join(parts)

    def params(self) -> dict[str, Any]:
        """The point's table columns: id, name and the axis values."""
        return {"id": self.id, "name": self.name, "scenario": self.scenario,
                **{axis: getattr(self, axis) for axis in AXES}}

    def scene(self) -> Scene:
        if self.scene_file is not None:
            return load_scene(self.scene_file)
        return GENERATORS[self.scenario](self.objects, seed=self.scene_seed, group_size=self.group_size)


@dataclasses.dataclass(frozen=True)
class GridSpec:
    """One entry of a sweep's ``grids`` as written: each axis one value or a list of values; an axis left
    out takes the sweep's top-level value, else its default (group_size 1, decompose true, seed 0,
    scene_seed 0; objects has none)."""

    objects: int | tuple[int, ...] | None = None
    group_size: int | tuple[int, ...] | None = None
    decompose: bool | tuple[bool, ...] | None = None
    seed: int | tuple[int, ...] | None = None
    scene_seed: int | tuple[int, ...] | None = None


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepSpec(GridSpec):
    """A sweep's YAML as written (docs/sweeps.md), resolved into a `SweepConfig` by ``from_dict``: its
    ``name``, ``scenario``, output folder ``out``, ``planner`` (a planner config file relative to the
    sweep's, or a mapping; default the planner's defaults) with ``planner_overrides``, the ``grids`` and
    top-level axis values shared by them."""

    name: str = setting("not_empty")
    scenario: str = setting("not_empty")
    out: str = setting("not_empty")
    planner: str | Mapping[str, Any] | None = None
    planner_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    grids: tuple[GridSpec, ...] = setting("not_empty", default=(GridSpec(),))


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A sweep (YAML, docs/sweeps.md): ``scenario`` (``generated_clutter``, ``generated_conveyor``,
    ``clutter``, ``conveyor`` or a scene YAML path), its ``grids``, the resolved ``planner`` settings,
    the output folder ``out`` and the YAML file it came from (``source``, None when built in code)."""

    name: str
    scenario: str
    grids: tuple[Grid, ...]
    planner: PlannerConfig
    out: Path
    scene_file: Path | None = None
    source: Path | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | Path = ".", source: Path | None = None) -> "SweepConfig":
        """A sweep from its YAML mapping (`SweepSpec`); relative ``planner`` and scene paths are read from
        ``base_dir`` (the config file's folder), ``out`` from the working directory."""
        spec = build(SweepSpec, data, None if source is None else str(source))
        base_dir = Path(base_dir)
        scene_file = None
        if spec.scenario in BUILT_IN_SCENES:
            scene_file = SCENES_DIR / f"{spec.scenario}.yaml"
        elif spec.scenario not in GENERATORS:
            scene_file = base_dir / spec.scenario
            if not is_file(scene_file):
                raise _spec_error(source, data, "scenario", f"one of {sorted(GENERATORS) + list(BUILT_IN_SCENES)} "
                                  f"or a scene file ({scene_file} does not exist)", spec.scenario)
        planner = _planner_config(spec, base_dir, source, data)
        grids = tuple(_grid(spec, grid, scene_file is None, f"grids[{i}]", source, data) for i, grid in enumerate(spec.grids))
        return cls(name=spec.name, scenario=spec.scenario, grids=grids, planner=planner, out=Path(spec.out),
                   scene_file=scene_file, source=source)

    @classmethod
    def load(cls, path: str | Path) -> "SweepConfig":
        path = Path(path)
        return cls.from_dict(read_yaml(path), base_dir=path.parent, source=path)

    def points(self) -> list[Point]:
        """Every point of every grid, in grid and axis order, each once."""
        planner = self.planner.to_dict()
        digest = hashlib.sha256(self.scene_file.read_bytes()).hexdigest()[:16] if self.scene_file else None
        points: dict[str, Point] = {}
        for grid in self.grids:
            for values in itertools.product(*(getattr(grid, axis) for axis in AXES)):
                point = Point(scenario=self.scenario, planner=planner, scene_digest=digest,
                              scene_file=None if self.scene_file is None else str(self.scene_file),
                              **dict(zip(AXES, values)))
                points.setdefault(point.id, point)
        return list(points.values())


def _spec_error(source, data, key: str, expected: str, got) -> ConfigError:
    line = getattr(data, "lines", {}).get(key.split(".")[0].split("[")[0])
    return ConfigError(source=None if source is None else str(source), line=line, key=key, expected=expected, got=got)


def _merge(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` over ``base``, nested mappings merged key by key."""
    merged = dict(base)
    for key, value in overrides.items():
        merged[key] = _merge(merged[key], value) if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping) else value
    return merged


def _planner_config(spec: "SweepSpec", base_dir: Path, source, data) -> PlannerConfig:
    """The sweep's planner settings: its ``planner`` (a config file relative to the sweep's, or a mapping)
    with ``planner_overrides`` merged in."""
    settings: Mapping[str, Any] = {}
    if isinstance(spec.planner, str):
        path = base_dir / spec.planner
        if not is_file(path):
            raise _spec_error(source, data, "planner", "a planner config file", f"{path} (does not exist)")
        settings = read_yaml(path) or {}
        if not isinstance(settings, Mapping):
            raise ConfigError(source=str(path), expected="a mapping of planner settings", got=settings)
    elif spec.planner is not None:
        settings = spec.planner
    try:
        return build(PlannerConfig, _merge(settings, spec.planner_overrides))
    except ConfigError as error:  # named as the sweep's planner settings, with the overrides merged in
        raise error.located(None if source is None else str(source), key_prefix="planner") from None


def _axis(values, default, name: str, key: str, source, data) -> tuple:
    """An axis as a tuple: the grid's values, else the sweep's, else ``default`` (one value or a list each)."""
    values = default if values is None else values
    values = values if isinstance(values, tuple) else (values,)
    if not values:
        raise _spec_error(source, data, key, f"at least one value of '{name}'", [])
    check = AXIS_CHECKS.get(name)
    if check is not None and not all(CHECKS[check][0](v) for v in values):
        raise _spec_error(source, data, key, f"values of '{name}' {CHECKS[check][1]}", list(values))
    return values


def _grid(spec: "SweepSpec", grid: "GridSpec", generated: bool, where: str, source, data) -> Grid:
    scene_axes = ("objects", "group_size", "scene_seed")
    value = {axis: getattr(grid, axis) if getattr(grid, axis) is not None else getattr(spec, axis) for axis in AXES}
    if generated:
        if value["objects"] is None:
            raise _spec_error(source, data, f"{where}.objects", "the object counts of a generated scenario", None)
        scene_values = {axis: _axis(value[axis], default, axis, f"{where}.{axis}", source, data)
                        for axis, default in (("objects", None), ("group_size", 1), ("scene_seed", 0))}
    else:
        given = sorted(axis for axis in scene_axes if value[axis] is not None)
        if given:
            raise _spec_error(source, data, f"{where}.{given[0]}", "no scene axes: they apply to generated scenarios only",
                              value[given[0]])
        scene_values = {axis: (None,) for axis in scene_axes}
    return Grid(decompose=_axis(value["decompose"], True, "decompose", f"{where}.decompose", source, data),
                seed=_axis(value["seed"], 0, "seed", f"{where}.seed", source, data), **scene_values)


# ------------------------------------------------------------------------------------------------
# one point
# ------------------------------------------------------------------------------------------------
def _write_json_atomic(path: Path, value: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as stream:
        json.dump(value, stream, indent=2, default=str)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)


def _empty_row(point: Point, run_dir: Path) -> dict[str, Any]:
    row: dict[str, Any] = {**point.params(), "status": "pending", "solved": False, "error": "", "n_actions": 0,
                           "n_subtasks": 0, "total_cost": float("nan"), "search_cost": float("nan")}
    row.update({key: None for key in STAT_KEYS})
    row.update({f"time_{phase}": float("nan") for phase in TIMING_PHASES})
    row.update(wall_time=float("nan"), run_dir=str(run_dir))
    return row


def run_point(point: Point, run_dir: str | Path) -> dict[str, Any]:
    """Plan one point into ``run_dir`` (cleared first) and return its table row, also written, last and
    atomically, as ``run_dir/result.json``. The run file is opened before planning and the search
    streamed into it (`sydebo.records.RunWriter`). Exceptions are recorded (``status`` "error", the
    message in ``error``, the traceback in ``error.txt``), not raised; `sydebo.records.Interrupted`
    passes through, the point left without ``result.json``. The planner runs on the library's thread
    count (`sydebo.threads`: one by default)."""
    from sydebo.planner import plan
    from sydebo.records import RunWriter
    from sydebo.scenes import scene_to_dict

    run_dir = Path(run_dir)
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    _write_json_atomic(run_dir / POINT_FILE, {**point.params(), **dataclasses.asdict(point)})
    row = _empty_row(point, run_dir)
    started = time.perf_counter()
    try:
        scene, config = point.scene(), PlannerConfig.from_dict(point.planner)
        with RunWriter(run_dir, scene=scene.name, scene_data=scene_to_dict(scene), config=config.to_dict(),
                       seed=point.seed) as writer:
            result = plan(scene, decompose=point.decompose, seed=point.seed, config=config,
                          progress=writer.add_planner_event)
            writer.finish_plan(result)
        row.update(status=result.status, solved=result.solved, error="" if result.solved else result.explain(),
                   n_actions=len(result.actions), n_subtasks=len(result.subtasks), total_cost=result.total_cost,
                   search_cost=result.search_cost)
        row.update({key: result.stats.get(key) for key in STAT_KEYS})
        row.update({f"time_{phase}": result.timings.get(phase, float("nan")) for phase in TIMING_PHASES})
    except Exception as error:  # a failing point is recorded, never raised: the sweep goes on
        row.update(status="error", error=f"{type(error).__name__}: {error}")
        (run_dir / ERROR_FILE).write_text(traceback.format_exc())
    row["wall_time"] = time.perf_counter() - started
    _write_json_atomic(run_dir / RESULT_FILE, row)
    return row


def _run_point_in_worker(point: Point, run_dir: str) -> dict[str, Any]:
    """`run_point` in a local worker process: SIGTERM (the sweep stopping it) closes the point's run file
    as interrupted and ends the process."""
    from sydebo.records import Interrupted, stop_on_signals

    try:
        with stop_on_signals((signal.SIGTERM,)):
            return run_point(point, run_dir)
    except Interrupted as stop:
        os._exit(stop.exit_status)  # leave the pool's loop: it would take the next point


# ------------------------------------------------------------------------------------------------
# the sweep
# ------------------------------------------------------------------------------------------------
def run_dir(config: SweepConfig, point: Point, out: str | Path | None = None) -> Path:
    return Path(out if out is not None else config.out) / "runs" / point.name


def read_result(directory: str | Path) -> dict[str, Any] | None:
    """A point folder's row, or None when the point is not complete (no ``result.json``)."""
    path = Path(directory) / RESULT_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def pending_points(config: SweepConfig, out: str | Path | None = None, retry_failed: bool = False) -> list[Point]:
    """The points still to run: those without a completion marker (and, with ``retry_failed``, those
    recorded with status "error")."""
    pending = []
    for point in config.points():
        row = read_result(run_dir(config, point, out))
        if row is None or (retry_failed and row["status"] == "error"):
            pending.append(point)
    return pending


RAY_AUTH_SETTINGS = ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")


def _import_ray(local: bool):
    """The ray module; ``local``: for a cluster on this machine, which then listens on the loopback interface
    only (Ray's single-machine mode, read when ray is first imported)."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise SweepError("backend 'ray' needs ray, which is not installed (pip install -r requirements-cluster.txt), "
                         "or use the default local backend") from None
    return ray


@contextlib.contextmanager
def local_ray_cluster(num_cpus: int) -> Iterator[str]:
    """A Ray cluster of ``num_cpus`` CPUs on this machine, started with this process connected to it, for the
    duration of the block (``--backend ray`` without ``--address``); yields its address, for drivers in
    other processes (``--address``). It listens on the loopback interface only. Unless Ray's authentication
    is configured (``RAY_AUTH_MODE``, ``RAY_AUTH_TOKEN`` or ``RAY_AUTH_TOKEN_PATH``), its token is a fresh one
    in this process's environment while the block runs, inherited by the cluster and by the processes
    started from here, and no file is written to ~/.ray."""
    ray = _import_ray(local=True)
    token = None if any(name in os.environ for name in RAY_AUTH_SETTINGS) else secrets.token_hex(32)
    if token is not None:
        os.environ["RAY_AUTH_TOKEN"] = token
    try:
        context = ray.init(num_cpus=num_cpus)
        try:
            yield context.address_info["address"]
        finally:
            ray.shutdown()
    finally:
        if token is not None:
            os.environ.pop("RAY_AUTH_TOKEN", None)


@contextlib.contextmanager
def _submitter(backend: str, workers: int, address: str | None) -> Iterator[Callable[[Point, Path], concurrent.futures.Future]]:
    """``submit(point, run_dir) -> Future`` of `run_point` on the backend."""
    if backend == "local":
        with _local_pool(workers) as submit:
            yield submit
    elif backend == "ray":
        ray = _import_ray(local=address is None)
        with contextlib.ExitStack() as stack:
            if not ray.is_initialized():  # else the connection the caller opened, as it is
                if address:
                    ray.init(address=address)
                    stack.callback(ray.shutdown)
                else:
                    stack.enter_context(local_ray_cluster(workers))
            # one CPU per point; a point whose worker dies is recorded, not retried (as with local processes)
            remote = ray.remote(num_cpus=1, max_retries=0)(run_point)
            yield lambda point, directory: remote.remote(point, str(directory)).future()
    else:
        raise SweepError(f"unknown backend {backend!r}; known: {list(BACKENDS)}")


@contextlib.contextmanager
def _local_pool(workers: int) -> Iterator[Callable[[Point, Path], concurrent.futures.Future]]:
    """``submit(point, run_dir)`` on ``workers`` spawned processes. The workers ignore SIGINT (a Ctrl-C
    reaches the whole process group): the sweep stops them. Leaving the block by an exception (an
    interrupt) cancels the points not started and stops the workers at once: SIGTERM, which closes each
    point's run file as interrupted, then SIGKILL for any still alive after `STOP_GRACE` s."""
    context = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context)

    def submit(point: Point, directory: Path) -> concurrent.futures.Future:
        with _sigint_ignored():  # a worker started by this submission inherits the ignored SIGINT
            return pool.submit(_run_point_in_worker, point, str(directory))

    try:
        yield submit
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        _stop_processes(set(multiprocessing.active_children()) - before)
        raise
    pool.shutdown()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored within the block (in the main thread; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop_processes(processes) -> None:
    """SIGTERM to each process, then SIGKILL to those still alive `STOP_GRACE` s later."""
    for process in processes:
        process.terminate()
    deadline = time.monotonic() + STOP_GRACE
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join()


def run_sweep(config: SweepConfig, workers: int = 2, out: str | Path | None = None, backend: str = "local",
              address: str | None = None, retry_failed: bool = False,
              progress: Callable[[dict[str, Any]], None] | None = None) -> pd.DataFrame:
    """Run every pending point (`pending_points`) on ``workers`` processes of ``backend`` (``local``:
    spawned processes; ``ray``: the Ray cluster this process is connected to, else the one at ``address``,
    else a local one of ``workers`` CPUs; the output folder must then be shared with the cluster's
    workers), call ``progress(row)`` as each finishes, then write and return the table (`collect`).
    ``out`` overrides the config's folder."""
    if not isinstance(workers, int) or workers < 1:
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend {backend!r}; known: {list(BACKENDS)}")
    pending = pending_points(config, out, retry_failed)
    if pending:
        with _submitter(backend, workers, address) as submit:
            futures = {submit(point, run_dir(config, point, out)): point for point in pending}
            for future in concurrent.futures.as_completed(futures):
                point = futures[future]
                try:
                    row = future.result()
                except Exception as error:  # the worker itself died (killed, out of memory)
                    row = _empty_row(point, run_dir(config, point, out))
                    row.update(status="error", error=f"worker failed: {type(error).__name__}: {error}")
                    directory = run_dir(config, point, out)
                    directory.mkdir(parents=True, exist_ok=True)
                    _write_json_atomic(directory / RESULT_FILE, row)
                if progress is not None:
                    progress(row)
    return collect(config, out)


def collect(config: SweepConfig, out: str | Path | None = None) -> pd.DataFrame:
    """One row per point in point order (points not run yet: status "pending"), written to
    ``OUT/table.parquet`` and ``OUT/table.csv``."""
    rows = []
    for point in config.points():
        directory = run_dir(config, point, out)
        rows.append(read_result(directory) or _empty_row(point, directory))
    table = pd.DataFrame(rows)
    for column in ("objects", "group_size", "scene_seed", *STAT_KEYS):
        table[column] = table[column].astype("Int64")
    folder = Path(out if out is not None else config.out)
    folder.mkdir(parents=True, exist_ok=True)
    for name, write in ((TABLE_FILE, table.to_parquet), (TABLE_CSV, table.to_csv)):
        tmp = folder / f".{name}.tmp"
        write(tmp, index=False)
        os.replace(tmp, folder / name)
    return table


__all__ = ["AXES", "BACKENDS", "Grid", "GridSpec", "Point", "SweepConfig", "SweepError", "SweepSpec", "collect", "pending_points",
           "local_ray_cluster", "read_result", "run_dir", "run_point", "run_sweep"]
