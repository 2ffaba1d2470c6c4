"""Run records: one folder per run, an MCAP file with every stream plus summary tables for pandas.

A run folder holds

* ``run.mcap`` -- JSON messages with JSON-schema schemas (so Foxglove opens it as it is) on the
  channels in `TOPICS`, and MCAP metadata records: ``sydebo.run`` (record schema version, start time,
  scene, seed), ``config`` and ``scene`` (JSON), ``versions`` (Python and package versions), ``git``
  (revision of the source tree), ``metadata`` (the run's free-form metadata) and, written last,
  ``sydebo.run_end`` (``complete``: ``"true"`` or ``"false"`` with the error). Chunks are flushed after
  every segment and at least every ``flush_interval`` seconds, so a process killed midway leaves a
  readable file: `load_run` reads what it holds and reports the run as incomplete.
* ``summary.parquet`` and ``summary.csv`` -- one row per segment (action, times, cost, status, peak
  torque, residuals at the last ADMM iteration), written when the run completes;
* ``replay.html`` -- the standalone meshcat replay (`sydebo.viz.write_replay_html`), written when the
  run completes if the scene is known;
* ``tracking.parquet``/``tracking.csv`` and ``tracking.json`` -- added by `write_tracking`
  (``python -m sydebo track``);
* ``execution.json`` -- an execution's folder (`write_execution`, ``python -m sydebo execute``): its
  summary, disturbance and goal, box, contact and replan tables, beside the ``/sim`` channels (the
  simulated joints and box poses at 50 Hz, the unintended contacts and the replans, at simulated
  time) and a ``replay.html`` of what MuJoCo did with the plan as a ghost.

The ``/tf`` channel is Foxglove's own ``foxglove.FrameTransforms`` (JSON schema with its fields): the
world pose of every robot link and box at the replay's frame rate, the frames `sydebo.playback` gives
(boxes carried, thrown, on the belt), written when the run completes and its scene is known.

Message times: trajectory channels (``/plan/...``, ``/tf``, ``/sim/...``) use the plan time as log time; solver
and search channels (``/solver/...``, ``/search/...``, ``/timings``) the wall time since the run
started. Floats are written with Python's shortest round-trip repr, so reading back is exact; NaN is
written as ``null``.

`load_run(dir)` returns a `RunRecord`: a dict of pandas DataFrames (``actions``, ``joints``,
``gripper``, ``object_poses``, ``contact_forces``, ``residuals``, ``search_events``, ``timings``,
``summary`` and, when present, ``tracking`` and ``tracking_summary``; an execution's folder
(`write_execution`) has ``execution``, a dict described in `_execution`) with ``.metadata``,
``.complete``, ``.reason`` and ``.problems``.
`load_rundata(dir)` rebuilds the `sydebo.trajectory.RunData`.

A run is written as it happens: `RunWriter` opens the folder and the MCAP file before the work starts
(an unusable folder fails at once), the planner's events and solved subtasks are streamed into it
(`RunWriter.add_planner_event`), and `RunWriter.finish_plan` completes it. A folder that already holds
a run is refused, or, with ``overwrite``, replaced as a whole when the new run closes. Under
`stop_on_signals`, SIGINT and SIGTERM raise `Interrupted`, and the file is closed as an interrupted run.
`index(dir)` lists every run folder below a folder, one pandas row each.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import datetime as _dt
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import secrets
import shutil
import signal
import struct
import subprocess
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Iterable, Literal

import numpy as np
import pandas as pd
import torch

from . import playback
from .config import setting, validate
from .datafiles import is_file, is_folder
from .errors import SydeboError
from .spatial import matrix_to_quaternion
from .trajectory import N_JOINTS, RunData, Segment, as_rundata

SCHEMA_VERSION = 1
FORMAT_NAME = "sydebo-run"
MCAP_FILE = "run.mcap"
SUMMARY_FILE = "summary.parquet"
SUMMARY_CSV = "summary.csv"
REPLAY_FILE = "replay.html"
TRACKING_FILE = "tracking.parquet"
TRACKING_CSV = "tracking.csv"
TRACKING_JSON = "tracking.json"
EXECUTION_JSON = "execution.json"
PLAN_FILE = "plan.json"
MCAP_MAGIC = b"\x89MCAP0\r\n"
REQUIRED_FILES = (MCAP_FILE, SUMMARY_FILE, REPLAY_FILE)  # of a complete run (replay.html: when it has segments)
# What makes a folder hold a run (a `RunWriter` refuses it, or replaces it whole with overwrite=True).
RUN_FILES = (MCAP_FILE, SUMMARY_FILE, SUMMARY_CSV, REPLAY_FILE, TRACKING_FILE, TRACKING_CSV, TRACKING_JSON, PLAN_FILE,
             EXECUTION_JSON)
PACKAGES = ("numpy", "torch", "scipy", "pyperplan", "mcap", "pandas", "pyarrow", "meshcat", "mujoco", "sydebo")

JOINT_COLUMNS = tuple(f"q{i + 1}" for i in range(N_JOINTS))
VELOCITY_COLUMNS = tuple(f"qd{i + 1}" for i in range(N_JOINTS))
TORQUE_COLUMNS = tuple(f"tau{i + 1}" for i in range(N_JOINTS))
SIM_CONTACT_COLUMNS = ("t", "t_end", "action", "geom_a", "geom_b", "depth", "force")
SIM_REPLAN_COLUMNS = ("t", "reason", "latency", "actions_replaced", "status")


class RunRecordError(SydeboError):
    """A run folder that is missing files, is not a sydebo run, or was written by another version."""


class IncompleteRunWarning(UserWarning):
    """The run folder holds a run that did not finish (crashed or killed): only part of it is there."""


class Interrupted(BaseException):
    """A run stopped by a signal (SIGINT: Ctrl-C, or SIGTERM), raised where the program was by
    `stop_on_signals`, so that every `RunWriter` it passes on the way out closes its file as an
    interrupted run. Like `KeyboardInterrupt` it is not an `Exception`; ``exit_status`` is the shell's
    128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"interrupted by {signal.Signals(self.signum).name}")

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


# The signals that came while a run file's header was being written (`_HeldSignals`), or None.
_held_signals: list[tuple[int, tuple[int, ...]]] | None = None


@contextlib.contextmanager
def stop_on_signals(signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)):
    """Within the block, the first of ``signals`` raises `Interrupted` in the main thread; later ones are
    ignored while the program unwinds (its run files are being closed). The previous handlers are back
    after the block. Off the main thread (where Python cannot handle signals) it changes nothing."""
    signals = tuple(signals)
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        if _held_signals is not None:  # raised once the run file's header is whole (`_HeldSignals.release`)
            _held_signals.append((signum, signals))
            return
        _ignore(signals)
        raise Interrupted(signum)

    previous = {number: signal.signal(number, interrupt) for number in signals}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _ignore(signals: Iterable[int]) -> None:
    for number in signals:
        signal.signal(number, signal.SIG_IGN)


class _HeldSignals:
    """Holds the signals `stop_on_signals` handles from its creation (unless they are held already) until
    `release`, which raises the first that came meanwhile as `Interrupted`, or `drop` (an error ends the
    work anyway: what came is forgotten)."""

    def __init__(self):
        global _held_signals
        self.active = _held_signals is None
        if self.active:
            _held_signals = []

    def _end(self) -> list[tuple[int, tuple[int, ...]]]:
        global _held_signals
        came = _held_signals if self.active and _held_signals else []
        if self.active:
            _held_signals, self.active = None, False
        return came

    def release(self) -> None:
        came = self._end()
        if came:
            signum, signals = came[0]
            _ignore(signals)
            raise Interrupted(signum)

    def drop(self) -> None:
        self._end()


# ------------------------------------------------------------------------------------------------
# Channels and their JSON schemas
# ------------------------------------------------------------------------------------------------
def _vector(n: int | None = None, nullable: bool = False) -> dict:
    item = {"type": ["number", "null"] if nullable else "number"}
    schema: dict[str, Any] = {"type": "array", "items": item}
    if n is not None:
        schema.update(minItems=n, maxItems=n)
    return schema


_NUMBER_OR_NULL = {"type": ["number", "null"]}
_STRING_OR_NULL = {"type": ["string", "null"]}


def _object(title: str, properties: dict, required: Iterable[str] | None = None) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": properties, "required": list(required if required is not None else properties)}


TOPICS: dict[str, tuple[str, dict]] = {
    "/plan/actions": ("sydebo.Action", _object("sydebo.Action", {
        "segment": {"type": "integer"}, "action": {"type": "string"},
        "t_start": {"type": "number"}, "t_end": {"type": "number"}, "n_knots": {"type": "integer"},
        "cost": _NUMBER_OR_NULL, "status": {"type": "string"}, "held_object": _STRING_OR_NULL,
        "objects": {"type": "array", "items": {"type": "string"}}, "contact_dim": {"type": "integer"},
        "info": {"type": "object"}})),
    "/plan/joints": ("sydebo.JointState", _object("sydebo.JointState", {
        "segment": {"type": "integer"}, "knot": {"type": "integer"}, "t": {"type": "number"},
        "q": _vector(N_JOINTS), "qd": _vector(N_JOINTS),
        "tau": {"type": ["array", "null"], "items": {"type": "number"}}})),
    "/plan/gripper": ("sydebo.Gripper", _object("sydebo.Gripper", {
        "segment": {"type": "integer"}, "knot": {"type": "integer"}, "t": {"type": "number"},
        "width": {"type": "number"}})),
    "/plan/object_poses": ("sydebo.ObjectPose", _object("sydebo.ObjectPose", {
        "segment": {"type": "integer"}, "knot": {"type": "integer"}, "t": {"type": "number"},
        "object": {"type": "string"},
        "position": _object("position", {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}),
        "orientation": _object("orientation", {"w": {"type": "number"}, "x": {"type": "number"},
                                               "y": {"type": "number"}, "z": {"type": "number"}})})),
    "/plan/contact_forces": ("sydebo.ContactForce", _object("sydebo.ContactForce", {
        "segment": {"type": "integer"}, "knot": {"type": "integer"}, "t": {"type": "number"},
        "lam": _vector()})),
    "/solver/residuals": ("sydebo.Residual", _object("sydebo.Residual", {
        "segment": {"type": "integer"}, "action": {"type": "string"}, "iteration": {"type": "integer"},
        "residuals": {"type": "object", "additionalProperties": _NUMBER_OR_NULL}})),
    "/search/events": ("sydebo.SearchEvent", _object("sydebo.SearchEvent", {
        "wall_time": {"type": "number"}, "kind": {"type": "string"}, "data": {"type": "object"}})),
    "/timings": ("sydebo.Timing", _object("sydebo.Timing", {
        "phase": {"type": "string"}, "seconds": {"type": "number"}, "wall_time": {"type": "number"}})),
    "/sim/joints": ("sydebo.SimJoints", _object("sydebo.SimJoints", {
        "t": {"type": "number"}, "q": _vector(N_JOINTS)})),
    "/sim/boxes": ("sydebo.SimBoxPose", _object("sydebo.SimBoxPose", {
        "t": {"type": "number"}, "object": {"type": "string"},
        "position": _object("position", {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}),
        "orientation": _object("orientation", {"w": {"type": "number"}, "x": {"type": "number"},
                                               "y": {"type": "number"}, "z": {"type": "number"}})})),
    "/sim/contacts": ("sydebo.SimContact", _object("sydebo.SimContact", {
        "t": {"type": "number"}, "t_end": {"type": "number"}, "action": _STRING_OR_NULL,
        "geom_a": {"type": "string"}, "geom_b": {"type": "string"}, "depth": {"type": "number"},
        "force": {"type": "number"}})),
    "/sim/replans": ("sydebo.SimReplan", _object("sydebo.SimReplan", {
        "t": {"type": "number"}, "reason": {"type": "string"}, "latency": {"type": "number"},
        "actions_replaced": {"type": "integer"}, "status": {"type": "string"}})),
    # Foxglove's own message type (its JSON schema's fields), so Foxglove's 3-D panel shows the frames
    "/tf": ("foxglove.FrameTransforms", _object("foxglove.FrameTransforms", {
        "transforms": {"type": "array", "items": _object("foxglove.FrameTransform", {
            "timestamp": _object("time", {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}),
            "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
            "translation": _object("foxglove.Vector3", {"x": {"type": "number"}, "y": {"type": "number"},
                                                        "z": {"type": "number"}}),
            "rotation": _object("foxglove.Quaternion", {"x": {"type": "number"}, "y": {"type": "number"},
                                                        "z": {"type": "number"}, "w": {"type": "number"}})})}})),
}
WORLD_FRAME = "world"


# ------------------------------------------------------------------------------------------------
# JSON helpers: exact floats, NaN as null
# ------------------------------------------------------------------------------------------------
def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return None if math.isnan(value) or math.isinf(value) else value
    if isinstance(value, (np.floating,)):
        return _jsonable(float(value))
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "detach"):
        return _jsonable(value.detach().cpu().numpy())
    return value


def _dumps(value: Any) -> bytes:
    return json.dumps(_jsonable(value), allow_nan=False, separators=(",", ":")).encode()


def _nan(value) -> float:
    return math.nan if value is None else float(value)


def _is_nan(value) -> bool:
    return isinstance(value, float) and math.isnan(value)


def _ns(seconds: float) -> int:
    return max(0, int(round(seconds * 1e9)))


# ------------------------------------------------------------------------------------------------
# Provenance
# ------------------------------------------------------------------------------------------------
def package_versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def git_revision(path: str | Path | None = None) -> dict[str, str]:
    """The source tree's git revision and whether it has uncommitted changes (read-only git calls: the
    status takes no lock on the index, so a run interrupted meanwhile cannot leave one behind)."""
    root = Path(path) if path is not None else Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if rev.returncode != 0:
            return {"revision": "unknown", "dirty": "unknown"}
        status = subprocess.run(["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=no"],
                                cwd=root, capture_output=True, text=True, timeout=10)
        dirty = "unknown" if status.returncode != 0 else str(bool(status.stdout.strip())).lower()
        return {"revision": rev.stdout.strip(), "dirty": dirty}
    except (OSError, subprocess.SubprocessError):
        return {"revision": "unknown", "dirty": "unknown"}


# ------------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RecordConfig:
    """How runs are written. ``chunk_size`` is MCAP's chunk target in bytes; ``flush_interval`` the
    longest time (s) buffered messages wait before being flushed to disk; ``fsync`` also forces them
    to the disk (not just the OS); ``compression``: ``"zstd"``, ``"lz4"`` or ``"none"``."""

    chunk_size: int = setting("positive", default=1 << 20)
    flush_interval: float = setting("non_negative", default=1.0)
    fsync: bool = True
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    replay_html: bool = True

    def __post_init__(self):
        validate(self)


class RunWriter:
    """Streams one run into a run folder; use as a context manager.

    >>> with RunWriter("runs/demo", scene="clutter", config=cfg, seed=0) as writer:  # doctest: +SKIP
    ...     writer.add_event("expand", node=3, cost=1.2)
    ...     writer.add_segment(segment)
    ...     writer.finish()

    The folder and the MCAP file are opened at once: a folder that cannot be written, a file in its
    place and a folder that already holds a run (`RUN_FILES`) raise `RunRecordError` before any work
    is done. With ``overwrite`` an existing run is replaced as a whole: the new run is written into a
    hidden folder beside it (``write_dir``) that takes its place when the writer closes, so the folder
    never mixes two runs and a killed process leaves the old run as it was. Files added to the run
    while the writer is open go into ``write_dir``; ``directory`` is where the run stands once closed.

    Leaving the ``with`` block without `finish` closes the MCAP file properly but marks the run
    incomplete, with the reason (``interrupted`` for `Interrupted` and `KeyboardInterrupt`, ``error``
    for an exception). A process that dies leaves a file without its summary section, which
    `load_run` still reads.
    """

    def __init__(self, directory: str | Path, *, scene: str = "", scene_data: dict | None = None,
                 config: dict | None = None, seed: int | None = None, metadata: dict | None = None,
                 overwrite: bool = False, record_config: RecordConfig = RecordConfig()):
        self.directory = Path(directory)
        self.record_config = record_config
        self._start = time.time()
        self._start_monotonic = time.monotonic()
        self._last_flush = self._start_monotonic
        self._sequence = 0
        self._events = 0
        self._in_context = False
        self._closed = False
        self.complete = False
        self.segments: list[Segment] = []
        self.scene, self.scene_data, self.seed = scene, scene_data, seed
        self.config = dict(config or {})
        self.metadata = dict(metadata or {})  # written when the run closes: it may grow while the run goes on
        self.write_dir = _open_run_folder(self.directory, overwrite)
        # a signal between creating the file and writing its header would leave an empty file, which no
        # reader takes for a run: it is held until the header is written, then closes the run as interrupted
        held = _HeldSignals()
        try:
            self._file = open(self.write_dir / MCAP_FILE, "wb")
        except OSError as error:
            self._discard_write_dir()
            held.release()
            raise RunRecordError(f"cannot write {self.directory / MCAP_FILE}: {error.strerror or error}") from None
        try:
            self._start_file()
        except BaseException:
            held.drop()
            raise
        try:  # from here on the file is a run: an interrupt or an error closes it as one
            self._channels = {}
            for topic, (schema_name, schema) in TOPICS.items():
                schema_id = self._writer.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
                self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
            self._writer.add_metadata("config", {"json": _dumps(self.config).decode()})
            if scene_data is not None:
                self._writer.add_metadata("scene", {"json": _dumps(scene_data).decode()})
            self._writer.add_metadata("versions", package_versions())
            self._writer.add_metadata("git", git_revision())
            self.flush()
            held.release()
        except BaseException as error:
            held.drop()
            self.__exit__(type(error), error, None)
            raise

    def _start_file(self) -> None:
        """The MCAP writer on the open file, its header and the run's identity."""
        from mcap.writer import CompressionType, Writer

        compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        self._writer = Writer(self._file, chunk_size=self.record_config.chunk_size,
                              compression=compression[self.record_config.compression])
        self._writer.start(profile="", library=f"sydebo {_version('sydebo')} / mcap {_version('mcap')}")
        started = _dt.datetime.fromtimestamp(self._start, _dt.timezone.utc).isoformat()
        self._writer.add_metadata("sydebo.run", {"format": FORMAT_NAME, "schema_version": str(SCHEMA_VERSION),
                                                 "started": started, "scene": str(self.scene),
                                                 "seed": "" if self.seed is None else str(int(self.seed))})

    # -- context manager --------------------------------------------------------------------
    def __enter__(self) -> "RunWriter":
        self._in_context = True
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._closed:
            if exc is None:
                self._close(complete=False, reason="not finished", error="finish() was not called")
            elif isinstance(exc, (Interrupted, KeyboardInterrupt)):
                self._close(complete=False, reason="interrupted", error=str(exc) or exc_type.__name__)
            else:
                self._close(complete=False, reason="error", error=f"{exc_type.__name__}: {exc}")
        self._put_in_place()

    # -- streaming ------------------------------------------------------------------------
    def _wall(self) -> float:
        return time.monotonic() - self._start_monotonic

    def _add(self, topic: str, message: dict, log_time: float) -> None:
        if self._closed:
            raise RunRecordError("RunWriter is closed")
        now = time.time_ns()
        self._writer.add_message(self._channels[topic], log_time=_ns(log_time), data=_dumps(message),
                                 publish_time=now, sequence=self._sequence)
        self._sequence += 1

    def _maybe_flush(self) -> None:
        if time.monotonic() - self._last_flush >= self.record_config.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and push everything written so far to disk."""
        self._writer.flush()
        if self.record_config.fsync:
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def add_segment(self, segment: Segment) -> None:
        """Record one segment on every ``/plan`` channel (and its residual history), then flush."""
        if not isinstance(segment, Segment):
            raise TypeError(f"add_segment expects a Segment, got {type(segment).__name__}")
        i = len(self.segments)
        self._add("/plan/actions", {
            "segment": i, "action": segment.action, "t_start": segment.t_start, "t_end": segment.t_end,
            "n_knots": int(segment.t.size), "cost": segment.cost, "status": segment.status,
            "held_object": segment.held_object, "objects": sorted(segment.object_poses),
            "contact_dim": 0 if segment.lam is None else int(segment.lam.shape[1]), "info": segment.info,
        }, segment.t_start)
        for k, t in enumerate(segment.t.tolist()):
            self._add("/plan/joints", {"segment": i, "knot": k, "t": t, "q": segment.q[k], "qd": segment.qd[k],
                                       "tau": segment.tau[k] if k < segment.n_intervals else None}, t)
            if segment.gripper is not None:
                self._add("/plan/gripper", {"segment": i, "knot": k, "t": t, "width": float(segment.gripper[k])}, t)
            for name in sorted(segment.object_poses):
                p = segment.object_poses[name][k].tolist()
                self._add("/plan/object_poses", {"segment": i, "knot": k, "t": t, "object": name,
                                                 "position": {"x": p[0], "y": p[1], "z": p[2]},
                                                 "orientation": {"w": p[3], "x": p[4], "y": p[5], "z": p[6]}}, t)
            if segment.lam is not None and k < segment.n_intervals:
                self._add("/plan/contact_forces", {"segment": i, "knot": k, "t": t, "lam": segment.lam[k]}, t)
        self.add_residuals(i, segment.action, segment.residuals, flush=False)
        self.segments.append(segment)
        self.flush()

    def add_residuals(self, segment: int, action: str, residuals: dict[str, Iterable[float]],
                      flush: bool = False) -> None:
        """Residual histories of one segment's ADMM refinement, one message per iteration."""
        histories = {name: np.asarray(values, dtype=np.float64).reshape(-1) for name, values in residuals.items()}
        if not histories:
            return
        n = max(h.size for h in histories.values())
        wall = self._wall()
        for it in range(n):
            values = {name: (float(h[it]) if it < h.size else None) for name, h in histories.items()}
            self._add("/solver/residuals", {"segment": int(segment), "action": action, "iteration": it,
                                            "residuals": values}, wall)
        self.flush() if flush else self._maybe_flush()

    def add_event(self, kind: str, *, wall_time: float | None = None, **data: Any) -> None:
        """A search event (``expand``, ``goal``, ``prune``, ...) with JSON-serialisable fields, stamped
        with the time since the run started: now, or ``wall_time`` for an event that happened earlier."""
        wall = self._wall() if wall_time is None else float(wall_time)
        self._add("/search/events", {"wall_time": wall, "kind": str(kind), "data": data}, wall)
        self._events += 1
        self._maybe_flush()

    def add_events(self, events: Iterable[dict[str, Any]]) -> None:
        """Events recorded earlier (`RunData.search_events`: ``kind`` and fields), each stamped with its own
        ``time`` (s since the run started, as the planner records it) when it has one."""
        for event in events:
            event = dict(event)
            self.add_event(event.pop("kind", "event"), wall_time=event.get("time"), **event)

    def add_planner_event(self, kind: str, data: dict[str, Any]) -> None:
        """The planner's ``progress(kind, data)`` callback (`sydebo.planner.plan`): every event goes on
        ``/search/events`` as it happens; the ``segments`` of a solved subtask (``subtask_solved``) on the
        ``/plan`` channels, so an interrupted run keeps the subtasks solved before it stopped."""
        data = dict(data)
        for segment in data.pop("segments", ()):
            self.add_segment(segment)
        self.add_event(kind, **data)

    def add_frame_transforms(self, t: float, poses: dict[str, np.ndarray]) -> None:
        """One ``/tf`` message (`foxglove.FrameTransforms`) at plan time ``t``: every frame's world pose
        (4x4) as a child of ``world``."""
        ns = _ns(t)
        stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
        transforms = []
        rotations = np.stack([pose[:3, :3] for pose in poses.values()]) if poses else np.zeros((0, 3, 3))
        quaternions = matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(rotations))).tolist()
        for (name, pose), (w, x, y, z) in zip(poses.items(), quaternions):
            p = pose[:3, 3].tolist()
            transforms.append({"timestamp": stamp, "parent_frame_id": WORLD_FRAME, "child_frame_id": name,
                               "translation": {"x": p[0], "y": p[1], "z": p[2]},
                               "rotation": {"x": x, "y": y, "z": z, "w": w}})
        self._add("/tf", {"transforms": transforms}, t)
        self._maybe_flush()

    def add_execution(self, report: Any) -> None:
        """The ``/sim`` channels of an execution (`sydebo.sim.ExecutionReport`), at simulated time: the
        arm's joints and every box's pose at its frame rate, the unintended contacts and the replans."""
        for f, t in enumerate(report.frame_t.tolist()):
            self._add("/sim/joints", {"t": t, "q": report.frame_q[f]}, t)
            for name in sorted(report.frame_boxes):
                p = report.frame_boxes[name][f].tolist()
                self._add("/sim/boxes", {"t": t, "object": name, "position": {"x": p[0], "y": p[1], "z": p[2]},
                                         "orientation": {"w": p[3], "x": p[4], "y": p[5], "z": p[6]}}, t)
            self._maybe_flush()
        for row in report.contacts.to_dict("records"):
            self._add("/sim/contacts", {key: row[key] for key in SIM_CONTACT_COLUMNS}, float(row["t"]))
        for row in report.replans.to_dict("records"):
            self._add("/sim/replans", {key: row[key] for key in SIM_REPLAN_COLUMNS}, float(row["t"]))
        self.flush()

    def add_timing(self, phase: str, seconds: float) -> None:
        wall = self._wall()
        self._add("/timings", {"phase": str(phase), "seconds": float(seconds), "wall_time": wall}, wall)
        self._maybe_flush()

    # -- closing --------------------------------------------------------------------------
    def finish(self, replay_html: bool | None = None) -> Path:
        """Write the ``/tf`` frames when the scene is known, the summary tables and (when the run has
        segments) the replay page, then mark the run complete and close the MCAP file. Returns the run
        folder; outside a ``with`` block it is put in place here, else when the block ends."""
        if self._closed:
            raise RunRecordError("RunWriter already closed")
        scene = self._scene_object()
        run = RunData(segments=self.segments, scene=self.scene, config=self.config, metadata=self.metadata,
                      scene_data=self.scene_data, seed=self.seed)
        if scene is not None and self.segments:
            times, links, boxes = playback.frames(run, scene)
            for f, t in enumerate(times.tolist()):
                self.add_frame_transforms(t, {name: poses[f] for name, poses in (*links.items(), *boxes.items())})
        _write_table(summary_table(self.segments), self.write_dir / SUMMARY_FILE, self.write_dir / SUMMARY_CSV)
        if self.segments and (replay_html if replay_html is not None else self.record_config.replay_html):
            if scene is None:
                raise RunRecordError("cannot write replay.html: the run names no scene (pass scene= or scene_data=)")
            from . import viz  # the replay page is optional: writing the record alone needs no viewer

            viz.write_replay_html(run, scene, self.write_dir / REPLAY_FILE)
        self._close(complete=True, reason="finished")
        if not self._in_context:
            self._put_in_place()
        return self.directory

    def finish_plan(self, plan: Any) -> Path:
        """Complete the run of a planner ``Plan`` (`sydebo.planner.plan`, streamed into this writer or
        not): its segments not recorded yet, its timings, its status, costs, subtasks, statistics and
        report (metadata ``"plan"``, which `load_plan` reads back) and ``plan.json`` (``Plan.summary()``),
        then `finish`. The segments streamed while planning must be the plan's first ones (the planner
        hands the same `Segment` objects to both); an unsolved plan keeps those of the subtasks solved
        before the search failed."""
        streamed = len(self.segments)
        if plan.segments:
            if streamed > len(plan.segments) or any(a is not b for a, b in zip(self.segments, plan.segments)):
                raise RunRecordError(f"the {streamed} segment(s) streamed while planning are not the plan's first ones")
            for segment in plan.segments[streamed:]:
                self.add_segment(segment)
        for phase, seconds in plan.timings.items():
            self.add_timing(phase, seconds)
        self.metadata.update({**plan.metadata, "plan": {name: getattr(plan, name) for name in _plan_fields()}})
        (self.write_dir / PLAN_FILE).write_text(json.dumps(_jsonable(plan.summary()), indent=2, default=str) + "\n")
        return self.finish()

    def _scene_object(self):
        """The run's `Scene` (from its data, else its name), or None when it names none."""
        from .scenes import load_scene, scene_from_dict

        if self.scene_data is not None:
            return scene_from_dict(self.scene_data)
        return load_scene(self.scene) if self.scene else None

    def _close(self, complete: bool, reason: str, error: str = "") -> None:
        self._closed = True
        self.complete = complete
        finished = _dt.datetime.now(_dt.timezone.utc).isoformat()
        self._writer.add_metadata("metadata", {"json": _dumps(self.metadata).decode()})
        self._writer.add_metadata("sydebo.run_end", {"complete": str(complete).lower(), "reason": reason,
                                                     "error": error, "finished": finished,
                                                     "segments": str(len(self.segments)),
                                                     "search_events": str(self._events)})
        self._writer.finish()
        self._file.flush()
        if self.record_config.fsync:
            os.fsync(self._file.fileno())
        self._file.close()

    def _put_in_place(self) -> None:
        """A replaced run: the old folder moved aside, the new one moved in, the old one removed."""
        if self.write_dir == self.directory:
            return
        old = _beside(self.directory, "old")
        if self.directory.exists():
            os.rename(self.directory, old)
        os.rename(self.write_dir, self.directory)
        self.write_dir = self.directory
        shutil.rmtree(old, ignore_errors=True)

    def _discard_write_dir(self) -> None:
        if self.write_dir != self.directory:
            shutil.rmtree(self.write_dir, ignore_errors=True)


def _run_files(directory: Path) -> list[str]:
    """The `RUN_FILES` a folder holds (none when it does not exist)."""
    return [name for name in RUN_FILES if (directory / name).exists()] if directory.is_dir() else []


def _open_run_folder(directory: Path, overwrite: bool) -> Path:
    """The folder a new run is written into: ``directory`` itself (created if need be), or, when it holds
    a run and ``overwrite`` is given, a new hidden folder beside it (`RunWriter`). `RunRecordError` for
    a file in its place, a run without ``overwrite`` and a folder that cannot be created."""
    if directory.exists() and not directory.is_dir():
        raise RunRecordError(f"run folder {directory} is a file, not a folder")
    held = _run_files(directory)
    if held and not overwrite:
        raise RunRecordError(f"run folder {directory} already holds a run ({', '.join(held)}); replace it with "
                             "overwrite (the commands' --overwrite) or choose another folder")
    target = _beside(directory, "new") if held else directory
    try:
        target.mkdir(parents=True, exist_ok=not held)
    except OSError as error:
        raise RunRecordError(f"cannot create run folder {directory}: {error.strerror or error}") from None
    return target


def _beside(directory: Path, role: str) -> Path:
    """A new hidden name next to ``directory`` (same file system, so a rename moves it at once)."""
    directory = directory.resolve()
    return directory.with_name(f".{directory.name}.{role}-{secrets.token_hex(4)}")


def _version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def write_run(plan_or_rundata: Any, directory: str | Path, *, overwrite: bool = False,
              record_config: RecordConfig = RecordConfig(), replay_html: bool | None = None) -> Path:
    """Write a finished run (a `RunData` or the planner's ``Plan``) as a complete run folder."""
    run = as_rundata(plan_or_rundata)
    with RunWriter(directory, scene=run.scene, scene_data=run.scene_data, config=run.config, seed=run.seed,
                   metadata=run.metadata, overwrite=overwrite, record_config=record_config) as writer:
        writer.add_events(run.search_events)
        for phase, seconds in run.timings.items():
            writer.add_timing(phase, seconds)
        for segment in run.segments:
            writer.add_segment(segment)
        writer.finish(replay_html=replay_html)
    return writer.directory


def summary_table(segments: list[Segment]) -> pd.DataFrame:
    """One row per segment: index, action, times, knots, cost, status, held object, peak |tau| and
    |qd|, and each residual's last value (``res_<name>``)."""
    rows = []
    for i, s in enumerate(segments):
        row = {"segment": i, "action": s.action, "t_start": s.t_start, "t_end": s.t_end, "duration": s.duration,
               "n_knots": int(s.t.size), "cost": s.cost, "status": s.status, "held_object": s.held_object or "",
               "max_abs_tau": float(np.max(np.abs(s.tau))), "max_abs_qd": float(np.max(np.abs(s.qd))),
               "admm_iterations": max((h.size for h in s.residuals.values()), default=0)}
        for name, history in sorted(s.residuals.items()):
            row[f"res_{name}"] = float(history[-1]) if history.size else math.nan
        rows.append(row)
    columns = ["segment", "action", "t_start", "t_end", "duration", "n_knots", "cost", "status", "held_object",
               "max_abs_tau", "max_abs_qd", "admm_iterations"]
    return pd.DataFrame(rows, columns=columns if not rows else None)


def _write_table(frame: pd.DataFrame, parquet: Path, csv: Path) -> None:
    frame = frame.copy()
    frame.attrs = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION}
    frame.to_parquet(parquet, index=False)
    frame.to_csv(csv, index=False, float_format="%.17g")


def write_tracking(directory: str | Path, reports: Iterable[Any]) -> Path:
    """Write tracking reports (`sydebo.sim.TrackingReport`, e.g. with and without feed-forward) into
    a run folder, replacing earlier ones: ``tracking.parquet``/``tracking.csv`` (the per-segment
    tables, a ``feedforward`` column telling them apart) and ``tracking.json`` (per report its
    run-level errors, its segments not followed with the reasons, and the simulator config)."""
    directory = Path(directory)
    if not (directory / MCAP_FILE).is_file():
        raise RunRecordError(f"{directory} is not a run folder (no {MCAP_FILE})")
    reports = list(reports)
    if not reports:
        raise ValueError("write_tracking needs at least one tracking report")
    tables, entries = [], []
    for report in reports:
        table = report.segments.copy()
        table.insert(0, "feedforward", report.feedforward)
        tables.append(table)
        failed = report.segments[~report.segments["followed"]]
        entries.append({**report.summary(), "config": dataclasses.asdict(report.config),
                        "not_followed": failed[["segment", "action", "reason"]].to_dict("records")})
    _write_table(pd.concat(tables, ignore_index=True), directory / TRACKING_FILE, directory / TRACKING_CSV)
    document = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION, "reports": entries}
    (directory / TRACKING_JSON).write_text(json.dumps(_jsonable(document), indent=2) + "\n")
    return directory / TRACKING_FILE


def write_execution(report: Any, directory: str | Path, scene: Any = None, *, overwrite: bool = False,
                    record_config: RecordConfig = RecordConfig()) -> Path:
    """Write an execution (`sydebo.sim.ExecutionReport`) as a run folder: the plan as it was executed
    (``/plan`` channels, with every retiming, bend and replan in it), the ``/sim`` channels,
    ``execution.json`` (the summary, the disturbance, the goal, box, contact and replan tables) and
    ``replay.html`` showing what MuJoCo did with the plan as a ghost (`sydebo.viz.write_execution_html`).
    ``scene``: the scene the plan was made for (None: the run's own)."""
    run = report.run
    document = {"format": FORMAT_NAME, "schema_version": SCHEMA_VERSION, "summary": report.summary(),
                "disturbance": dataclasses.asdict(report.disturbance),
                **{name: getattr(report, name).to_dict("records") for name in EXECUTION_TABLES}}
    with RunWriter(directory, scene=run.scene, scene_data=run.scene_data, config=run.config, seed=run.seed,
                   metadata={**run.metadata, "execution": True}, overwrite=overwrite,
                   record_config=record_config) as writer:
        for segment in run.segments:
            writer.add_segment(segment)
        writer.add_execution(report)
        scene = scene if scene is not None else writer._scene_object()
        if record_config.replay_html and scene is None:
            raise RunRecordError("cannot write replay.html: the execution names no scene")
        writer.finish(replay_html=False)
        # Written before the block ends, so that they are put in place with the run, not beside it.
        (writer.write_dir / EXECUTION_JSON).write_text(json.dumps(_jsonable(document), indent=2) + "\n")
        if record_config.replay_html:
            from . import viz

            viz.write_execution_html(report, scene, writer.write_dir / REPLAY_FILE)
    return writer.directory


EXECUTION_TABLES = ("goals", "boxes", "contacts", "replans")
SIM_TABLES = ("sim_joints", "sim_boxes", "sim_contacts", "sim_replans")  # the /sim channels as read


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------
class RunRecord(dict):
    """`load_run`'s result: a dict of DataFrames with the run's metadata.

    ``metadata``: name -> dict of the MCAP metadata records (JSON values decoded: ``config``,
    ``scene`` and ``metadata`` are dicts); ``complete``: whether the run finished; ``reason``: how it
    ended (``finished``, ``interrupted`` by a signal, ``error`` (an exception), ``not finished`` (closed
    without `RunWriter.finish`), or ``cut off``: the file ends before it was closed, a process that
    died); ``problems``: what is wrong with an incomplete file (no summary section, truncated record,
    the error, ...); ``path``. `describe` says it in one line.
    """

    metadata: dict[str, Any]
    complete: bool
    reason: str
    problems: list[str]
    path: Path

    @property
    def config(self) -> dict:
        return self.metadata.get("config", {})

    def describe(self) -> str:
        """What the record holds, e.g. ``incomplete run (interrupted): 4 segment(s), 93 search event(s);
        the run stopped early: interrupted by SIGINT``."""
        held = f"{len(self['actions'])} segment(s), {len(self['search_events'])} search event(s)"
        if self.complete:
            return f"complete run: {held}"
        return f"incomplete run ({self.reason}): {held}; {'; '.join(self.problems)}"


@dataclasses.dataclass
class _McapContents:
    """What `_read_mcap` found: the messages (topic, decoded JSON) of the topics asked for, in file order,
    the number of messages per topic, the metadata records, the problems and whether the file has its
    footer."""

    messages: list[tuple[str, dict]]
    counts: collections.Counter
    metadata: dict[str, dict]
    problems: list[str]
    has_footer: bool


def _read_mcap(path: Path, topics: Iterable[str] | None = None) -> _McapContents:
    """A run file's records, decoding the messages of ``topics`` only (None: every topic). Tolerates a
    truncated file: reads up to the last whole record. `RunRecordError` for a file that is not MCAP,
    not a sydebo run or of another schema version."""
    try:
        contents = _scan_mcap(path, topics)
    except RunRecordError:
        raise
    except Exception as error:
        raise RunRecordError(f"{path} is not a readable MCAP file: {type(error).__name__}: {error}") from None
    _check_format(path, contents.metadata)
    return contents


def _scan_mcap(path: Path, topics: Iterable[str] | None) -> _McapContents:
    """`_read_mcap`'s pass over the file, record by record (the mcap package's stream reader)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    wanted = None if topics is None else set(topics)
    contents = _McapContents([], collections.Counter(), {}, [], False)
    channels: dict[int, Channel] = {}
    with open(path, "rb") as stream:
        magic = stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC:
            raise RunRecordError(f"{path} is not a readable MCAP file (it starts with {magic[:8]!r}, "
                                 f"not the MCAP magic {MCAP_MAGIC!r})")
        stream.seek(0)
        records = StreamReader(stream, skip_magic=False, emit_chunks=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, struct.error, EOFError) as error:
                contents.problems.append(f"file ends inside a record ({type(error).__name__}: {error}); "
                                         "read every whole record before it")
                break
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise RunRecordError(f"{path}: message on unknown channel {record.channel_id}")
                contents.counts[channel.topic] += 1
                if wanted is None or channel.topic in wanted:
                    contents.messages.append((channel.topic, json.loads(record.data)))
            elif isinstance(record, Metadata):
                contents.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                contents.has_footer = True
    if not contents.has_footer:
        contents.problems.append("no MCAP footer (the writing process stopped before closing the file)")
    return contents


def _check_format(path: Path, metadata: dict[str, dict]) -> None:
    run = metadata.get("sydebo.run")
    if run is None or run.get("format") != FORMAT_NAME:
        raise RunRecordError(f"{path} is not a sydebo run record (no 'sydebo.run' metadata)")
    version = run.get("schema_version")
    if version != str(SCHEMA_VERSION):
        raise RunRecordError(f"{path} was written with run-record schema version {version}; this sydebo "
                             f"reads version {SCHEMA_VERSION} (re-run the plan or use a matching sydebo)")


def _run_end(contents: _McapContents) -> tuple[bool, str, list[str]]:
    """Whether the run completed, how it ended (`RunRecord.reason`) and the problems of the file."""
    end = contents.metadata.get("sydebo.run_end")
    problems = list(contents.problems)
    if end is None:
        problems.append("no 'sydebo.run_end' metadata: the run did not finish")
    elif end.get("complete") != "true":
        problems.append(f"the run stopped early: {end.get('error') or 'unknown reason'}")
    if not contents.has_footer or end is None:
        return False, "cut off", problems
    if end.get("complete") == "true":
        return True, "finished", problems
    return False, end.get("reason") or "error", problems


def _decoded_metadata(raw: dict[str, dict]) -> dict[str, Any]:
    """The metadata records, the JSON ones (``{"json": ...}``) decoded."""
    return {name: json.loads(values["json"]) if set(values) == {"json"} else values for name, values in raw.items()}


def load_run(directory: str | Path, *, strict: bool = True) -> RunRecord:
    """Read a run folder into a `RunRecord` (a dict of DataFrames; see the module docstring).

    Raises `RunRecordError` for a folder that does not exist, has no ``run.mcap``, is from another
    record schema version, or -- for a complete run and ``strict`` -- lacks ``summary.parquet`` or
    (when it has segments) ``replay.html``. An incomplete run (interrupted, crashed, killed) is read as
    far as it goes, with ``complete=False``, its ``reason`` and ``problems`` and an `IncompleteRunWarning`
    that says what it holds (`RunRecord.describe`).
    """
    directory = Path(directory)
    if not is_folder(directory):
        raise RunRecordError(f"run folder {directory} does not exist")
    mcap_path = directory / MCAP_FILE
    if not is_file(mcap_path):
        raise RunRecordError(f"run folder {directory} has no {MCAP_FILE}: not a run folder, or the run never started")
    contents = _read_mcap(mcap_path)
    complete, reason, problems = _run_end(contents)
    record = RunRecord(_frames(contents.messages))
    record.metadata, record.path = _decoded_metadata(contents.metadata), directory
    record.complete, record.reason, record.problems = complete, reason, problems

    summary_path = directory / SUMMARY_FILE
    if complete and strict:
        required = [name for name in REQUIRED_FILES if name != REPLAY_FILE or len(record["actions"])]
        missing = [name for name in required if not (directory / name).is_file()]
        if missing:
            raise RunRecordError(f"run folder {directory} is missing {', '.join(missing)} "
                                 "(load_run(..., strict=False) reads the MCAP alone)")
    if summary_path.is_file():
        record["summary"] = _read_table(summary_path)
    else:
        record["summary"] = summary_table(_segments(record))
    if (directory / TRACKING_FILE).is_file():
        record["tracking"] = _read_table(directory / TRACKING_FILE)
        record["tracking_summary"] = _read_tracking_summary(directory / TRACKING_JSON)
    sim = {name: record.pop(name) for name in SIM_TABLES}
    if (directory / EXECUTION_JSON).is_file() or len(sim["sim_joints"]):
        record["execution"] = _execution(directory / EXECUTION_JSON, sim)
    if not complete:
        warnings.warn(f"run {directory}: {record.describe()}", IncompleteRunWarning, stacklevel=2)
    return record


def _read_table(path: Path) -> pd.DataFrame:
    table = pd.read_parquet(path)
    version = table.attrs.get("schema_version")
    if version is not None and int(version) != SCHEMA_VERSION:
        raise RunRecordError(f"{path} has run-record schema version {version}; this sydebo reads version {SCHEMA_VERSION}")
    return table


def _execution(path: Path, sim: dict[str, pd.DataFrame]) -> dict[str, Any]:
    """An execution's record: ``summary`` and ``disturbance`` (dicts), ``goals``, ``boxes``, ``contacts``
    and ``replans`` (DataFrames) from ``execution.json`` (the MCAP's ``/sim`` channels for the contacts
    and replans of a run stopped before it was written), and the simulated ``joints`` and ``box_poses``."""
    execution: dict[str, Any] = {"joints": sim["sim_joints"], "box_poses": sim["sim_boxes"]}
    contacts, replans = sim["sim_contacts"], sim["sim_replans"]
    if path.is_file():
        document = _read_document(path, "execution record")
        execution.update(summary=document["summary"], disturbance=document["disturbance"],
                         **{name: pd.DataFrame(document[name]) for name in EXECUTION_TABLES})
    else:
        execution.update(summary={}, disturbance={}, goals=pd.DataFrame(columns=["goal", "satisfied", "detail"]),
                         boxes=pd.DataFrame(columns=["box"]), contacts=contacts, replans=replans)
    return execution


def _read_document(path: Path, what: str) -> dict[str, Any]:
    """A JSON document of a run folder (``tracking.json``, ``execution.json``), checked: JSON, a sydebo
    document (``format``) of this schema version; else `RunRecordError` saying which."""
    try:
        document = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise RunRecordError(f"{path} is not JSON: {error}") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT_NAME:
        raise RunRecordError(f"{path} is not a sydebo {what}")
    if document.get("schema_version") != SCHEMA_VERSION:
        raise RunRecordError(f"{path} has run-record schema version {document.get('schema_version')}; this sydebo "
                             f"reads version {SCHEMA_VERSION}")
    return document


def _read_tracking_summary(path: Path) -> pd.DataFrame:
    """``tracking.json`` as one row per report: ``feedforward``, the run-level errors, the number of
    segments not followed, and the simulator config (``config.<field>`` columns)."""
    if not path.is_file():
        raise RunRecordError(f"run folder {path.parent} has {TRACKING_FILE} but not {path.name} (re-run the tracking)")
    document = _read_document(path, "tracking summary")
    rows = [{k: v for k, v in entry.items() if k not in ("config", "not_followed")} for entry in document["reports"]]
    for row, entry in zip(rows, document["reports"]):
        row.update({f"config.{k}": v for k, v in entry["config"].items()})
    return pd.DataFrame(rows)


def _frames(messages: list[tuple[str, dict]]) -> dict[str, pd.DataFrame]:
    by_topic: dict[str, list[dict]] = {topic: [] for topic in TOPICS}
    for topic, message in messages:
        by_topic.setdefault(topic, []).append(message)

    actions = pd.DataFrame([{**{k: v for k, v in m.items() if k not in ("objects", "info")},
                             "cost": _nan(m["cost"]), "objects": list(m["objects"]),
                             "info": m["info"]} for m in by_topic["/plan/actions"]],
                           columns=["segment", "action", "t_start", "t_end", "n_knots", "cost", "status",
                                    "held_object", "contact_dim", "objects", "info"])

    joint_rows = by_topic["/plan/joints"]
    nan7 = [math.nan] * N_JOINTS
    joints = pd.DataFrame({
        "segment": np.array([m["segment"] for m in joint_rows], dtype=np.int64),
        "knot": np.array([m["knot"] for m in joint_rows], dtype=np.int64),
        "t": np.array([m["t"] for m in joint_rows], dtype=np.float64),
    })
    for name, columns in (("q", JOINT_COLUMNS), ("qd", VELOCITY_COLUMNS), ("tau", TORQUE_COLUMNS)):
        values = np.array([m[name] if m[name] is not None else nan7 for m in joint_rows],
                          dtype=np.float64).reshape(-1, N_JOINTS)
        for j, column in enumerate(columns):
            joints[column] = values[:, j]

    gripper = pd.DataFrame(by_topic["/plan/gripper"], columns=["segment", "knot", "t", "width"])
    poses = pd.DataFrame([{"segment": m["segment"], "knot": m["knot"], "t": m["t"], "object": m["object"],
                           "x": m["position"]["x"], "y": m["position"]["y"], "z": m["position"]["z"],
                           "qw": m["orientation"]["w"], "qx": m["orientation"]["x"], "qy": m["orientation"]["y"],
                           "qz": m["orientation"]["z"]} for m in by_topic["/plan/object_poses"]],
                         columns=["segment", "knot", "t", "object", "x", "y", "z", "qw", "qx", "qy", "qz"])
    contact_rows = by_topic["/plan/contact_forces"]
    width = max((len(m["lam"]) for m in contact_rows), default=0)
    contact = pd.DataFrame([{"segment": m["segment"], "knot": m["knot"], "t": m["t"],
                             **{f"lam{j}": v for j, v in enumerate(m["lam"])}} for m in contact_rows],
                           columns=["segment", "knot", "t", *[f"lam{j}" for j in range(width)]])
    residuals = pd.DataFrame([{"segment": m["segment"], "action": m["action"], "iteration": m["iteration"],
                               "name": name, "value": _nan(value)}
                              for m in by_topic["/solver/residuals"] for name, value in m["residuals"].items()],
                             columns=["segment", "action", "iteration", "name", "value"])
    events = pd.DataFrame([{"wall_time": m["wall_time"], "kind": m["kind"], **m["data"]}
                           for m in by_topic["/search/events"]])
    if events.empty:
        events = pd.DataFrame(columns=["wall_time", "kind"])
    timings = pd.DataFrame(by_topic["/timings"], columns=["phase", "seconds", "wall_time"])
    sim_joints = pd.DataFrame(np.array([[m["t"], *m["q"]] for m in by_topic["/sim/joints"]]).reshape(-1, 1 + N_JOINTS),
                              columns=["t", *JOINT_COLUMNS])
    sim_boxes = pd.DataFrame([{"t": m["t"], "object": m["object"], **m["position"],
                               **{f"q{k}": v for k, v in m["orientation"].items()}} for m in by_topic["/sim/boxes"]],
                             columns=["t", "object", "x", "y", "z", "qw", "qx", "qy", "qz"])
    sim_contacts = pd.DataFrame(by_topic["/sim/contacts"], columns=list(SIM_CONTACT_COLUMNS))
    sim_replans = pd.DataFrame(by_topic["/sim/replans"], columns=list(SIM_REPLAN_COLUMNS))
    return {"sim_joints": sim_joints, "sim_boxes": sim_boxes, "sim_contacts": sim_contacts, "sim_replans": sim_replans,
            "actions": actions, "joints": joints, "gripper": gripper, "object_poses": poses,
            "contact_forces": contact, "residuals": residuals, "search_events": events, "timings": timings}


def _segments(record: dict[str, pd.DataFrame]) -> list[Segment]:
    """Rebuild the segments whose every knot is in the record (a segment cut by a crash is dropped)."""
    joints, gripper, poses, contact, residuals = (record[k] for k in
                                                  ("joints", "gripper", "object_poses", "contact_forces", "residuals"))
    segments = []
    for row in record["actions"].itertuples(index=False):
        i = row.segment
        rows = joints[joints["segment"] == i]
        if len(rows) != row.n_knots:
            break
        t = rows["t"].to_numpy()
        tau = rows[list(TORQUE_COLUMNS)].to_numpy()[:-1]
        g = gripper[gripper["segment"] == i]["width"].to_numpy()
        object_poses = {}
        for name in row.objects:
            p = poses[(poses["segment"] == i) & (poses["object"] == name)]
            object_poses[name] = p[["x", "y", "z", "qw", "qx", "qy", "qz"]].to_numpy()
        lam = None
        if row.contact_dim:
            c = contact[contact["segment"] == i]
            lam = c[[f"lam{j}" for j in range(row.contact_dim)]].to_numpy()
        res = residuals[residuals["segment"] == i]
        histories = {name: group.sort_values("iteration")["value"].to_numpy() for name, group in res.groupby("name", sort=False)}
        segments.append(Segment(
            action=row.action, t=t, q=rows[list(JOINT_COLUMNS)].to_numpy(), qd=rows[list(VELOCITY_COLUMNS)].to_numpy(),
            tau=tau, lam=lam, gripper=g if len(g) else None,
            held_object=row.held_object if isinstance(row.held_object, str) else None,
            object_poses=object_poses, cost=row.cost, status=row.status, residuals=histories, info=row.info))
    return segments


def load_rundata(directory: str | Path, strict: bool = True, require_complete: bool = False) -> RunData:
    """Rebuild the `RunData` of a run folder (for replay and tracking); incomplete runs give the
    segments they hold completely, or, with ``require_complete``, a `RunRecordError` saying why."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IncompleteRunWarning)
        record = load_run(directory, strict=strict)
    if require_complete and not record.complete:
        raise RunRecordError(f"run {directory} is incomplete ({'; '.join(record.problems)}): it holds "
                             f"{len(record['actions'])} segment(s) of a run that did not finish")
    events = [{"kind": row.pop("kind"), **{k: v for k, v in row.items() if not _is_nan(v)}}
              for row in record["search_events"].drop(columns=["wall_time"]).to_dict("records")]
    run = record.metadata.get("sydebo.run", {})
    seed = run.get("seed", "")
    return RunData(segments=_segments(record), scene=run.get("scene", ""), config=record.config,
                   metadata=record.metadata.get("metadata", {}), search_events=events,
                   timings={r.phase: r.seconds for r in record["timings"].itertuples(index=False)},
                   scene_data=record.metadata.get("scene"), seed=int(seed) if seed else None)


# ------------------------------------------------------------------------------------------------
# Plans
# ------------------------------------------------------------------------------------------------
def _plan_fields() -> tuple[str, ...]:
    """What a `sydebo.planner.Plan` holds beyond its `RunData` (status, costs, subtasks, stats, report)."""
    from .planner import Plan

    base = {f.name for f in dataclasses.fields(RunData)}
    return tuple(f.name for f in dataclasses.fields(Plan) if f.name not in base)


def save_plan(plan: Any, directory: str | Path, *, overwrite: bool = False,
              record_config: RecordConfig = RecordConfig()) -> Path:
    """Write a planner `Plan` as a run folder: its trajectories, its search events, and its status,
    costs, subtasks, statistics and report in the metadata (``"plan"``), which `load_plan` reads back,
    and ``plan.json`` (`RunWriter.finish_plan`). An unsolved plan is recorded without trajectories."""
    with RunWriter(directory, scene=plan.scene, scene_data=plan.scene_data, config=plan.config, seed=plan.seed,
                   overwrite=overwrite, record_config=record_config) as writer:
        writer.add_events(plan.search_events)
        writer.finish_plan(plan)
    return writer.directory


def load_plan(directory: str | Path) -> Any:
    """The `sydebo.planner.Plan` of a run folder written by `save_plan` or `RunWriter.finish_plan`
    (an incomplete run has no plan: `RunRecordError`; `load_rundata` reads its segments)."""
    from .planner import Plan

    run = load_rundata(directory, require_complete=True)
    metadata = dict(run.metadata)
    fields = metadata.pop("plan", None)
    if fields is None:
        raise RunRecordError(f"{directory} is a run folder but not a plan (no 'plan' metadata)")
    for segment in run.segments:
        # the record pads a segment's residual histories to its longest one with NaN; a plan's are finite
        segment.residuals = {k: v[: int(np.flatnonzero(np.isfinite(v))[-1]) + 1] if np.isfinite(v).any() else v[:0]
                             for k, v in segment.residuals.items()}
    base = {f.name: getattr(run, f.name) for f in dataclasses.fields(RunData)}
    return Plan(**{**base, "metadata": metadata}, **fields)



# ------------------------------------------------------------------------------------------------
# The index of run folders
# ------------------------------------------------------------------------------------------------
INDEX_COLUMNS = ("run", "started", "scene", "status", "complete", "reason", "actions", "cost", "search_events",
                 "seed", "decompose", "n_solutions", "config_hash", "git_revision", "git_dirty", "problems", "run_dir")


def index(directory: str | Path) -> pd.DataFrame:
    """One row per run folder below ``directory`` (itself included): every folder with a ``run.mcap``,
    in path order. A run folder's own subfolders (``solution_k`` of ``plan --solutions K``) belong to it
    and hidden folders (a replacement being written) are skipped. Columns (`INDEX_COLUMNS`, then):

    ``run`` (the path below ``directory``), ``started``, ``scene``, ``status`` (the plan's: ``solved``,
    the search's status; empty for a run that is not a plan), ``complete``, ``reason``
    (`RunRecord.reason`), ``actions`` (segments recorded), ``cost`` (the plan's total cost),
    ``search_events``, ``seed``, the `plan` call's ``decompose`` and ``n_solutions``, ``config_hash``
    (12 hex digits of the SHA-256 of the run's settings), ``git_revision`` and ``git_dirty``, ``problems``
    (of an incomplete or unreadable run), ``run_dir``; ``config.<key>`` for every setting that differs
    from the planner's defaults in some run (each row: its own value); ``time_<phase>`` from
    ``/timings`` (s); ``tracking.ff.<metric>`` and ``tracking.pd.<metric>`` from ``tracking.json``
    (with and without feed-forward); ``execution.<metric>`` from an execution's ``execution.json``
    (success, goals, contacts, replans, latencies, ...). Reads each run file once, decoding only its timings.
    """
    root = Path(directory)
    if not root.is_dir():
        raise RunRecordError(f"{root} is not a folder")
    rows, configs = [], []
    for folder in _run_folders(root):
        row, config = _index_row(folder, root)
        rows.append(row)
        configs.append((config, bool(row["status"])))
    table = pd.DataFrame(rows, columns=None if rows else list(INDEX_COLUMNS))
    for key, values in _changed_settings(configs).items():
        table[f"config.{key}"] = values
    if rows:
        table["started"] = pd.to_datetime(table["started"], utc=True, errors="coerce")
        for column in ("seed", "n_solutions"):
            table[column] = table[column].astype("Int64")
    return table


def _run_folders(root: Path) -> list[Path]:
    """The run folders at or below ``root`` (`index`), in path order."""
    found = []
    for folder, subfolders, files in os.walk(root):
        subfolders[:] = sorted(name for name in subfolders if not name.startswith("."))
        if MCAP_FILE in files:
            found.append(Path(folder))
            subfolders[:] = []
    return sorted(found)


def _index_row(folder: Path, root: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A run folder's `index` row and its settings (flattened, dotted keys)."""
    row: dict[str, Any] = {column: None for column in INDEX_COLUMNS}
    row.update(run=str(folder.relative_to(root)), run_dir=str(folder), complete=False, status="", problems="",
               actions=0, search_events=0, cost=math.nan)
    try:
        contents = _read_mcap(folder / MCAP_FILE, topics=("/timings",))
    except (RunRecordError, OSError) as error:
        row.update(reason="unreadable", problems=str(error))
        return row, {}
    complete, reason, problems = _run_end(contents)
    metadata = _decoded_metadata(contents.metadata)
    run, extra = metadata.get("sydebo.run", {}), metadata.get("metadata", {})
    plan, config, git = extra.get("plan", {}), metadata.get("config", {}), metadata.get("git", {})
    row.update(started=run.get("started"), scene=run.get("scene"), seed=int(run["seed"]) if run.get("seed") else None,
               status=plan.get("status", ""), complete=complete, reason=reason, actions=contents.counts["/plan/actions"],
               cost=_nan(plan.get("cost")), search_events=contents.counts["/search/events"],
               decompose=extra.get("decompose"), n_solutions=extra.get("n_solutions"),
               config_hash=hashlib.sha256(_dumps(config)).hexdigest()[:12] if config else "",
               git_revision=git.get("revision"), git_dirty=git.get("dirty"), problems="; ".join(problems))
    row.update({f"time_{m['phase']}": m["seconds"] for _, m in contents.messages})
    try:
        row.update(_tracking_columns(folder))
        row.update(_execution_columns(folder))
    except RunRecordError as error:
        row["problems"] = "; ".join(filter(None, (row["problems"], str(error))))
    return row, _flatten(config)


def _tracking_columns(folder: Path) -> dict[str, Any]:
    """``tracking.ff.<metric>`` / ``tracking.pd.<metric>``: every run-level value of ``tracking.json``."""
    if not (folder / TRACKING_JSON).is_file():
        return {}
    columns = {}
    for report in _read_tracking_summary(folder / TRACKING_JSON).to_dict("records"):
        prefix = "tracking.ff." if report.pop("feedforward") else "tracking.pd."
        columns.update({prefix + key: value for key, value in report.items() if not key.startswith("config.")})
    return columns


def _execution_columns(folder: Path) -> dict[str, Any]:
    """``execution.<metric>``: the summary of an execution's ``execution.json`` (`write_execution`)."""
    if not (folder / EXECUTION_JSON).is_file():
        return {}
    summary = _read_document(folder / EXECUTION_JSON, "execution record").get("summary")
    if not isinstance(summary, dict):
        raise RunRecordError(f"{folder / EXECUTION_JSON} has no summary")
    return {f"execution.{key}": value for key, value in summary.items()}


def _flatten(settings: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested settings as ``{"ddp.max_iterations": 30, ...}``."""
    flat = {}
    for key, value in settings.items():
        if isinstance(value, dict) and value:
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _changed_settings(configs: list[tuple[dict[str, Any], bool]]) -> dict[str, list[Any]]:
    """Every setting that differs from the planner's defaults in some run: key -> each run's value.
    ``configs``: per run its settings (flat) and whether it is a plan (its settings a `PlannerConfig`'s,
    so a setting it does not name has the default; another run's is None)."""
    from .planner import PlannerConfig

    defaults = _flatten(json.loads(_dumps(PlannerConfig().to_dict())))
    changed = sorted({key for config, _ in configs for key, value in config.items()
                      if key not in defaults or defaults[key] != value})
    return {key: [config.get(key, defaults.get(key) if is_plan else None) for config, is_plan in configs]
            for key in changed}


def latest_run(directory: str | Path, query: str | None = None) -> Path:
    """The folder of the most recently started complete run below ``directory`` that ``query`` (a
    `pandas.DataFrame.query` over `index`'s columns, e.g. ``"scene == 'clutter' and status == 'solved'"``)
    selects; `RunRecordError` when none does."""
    runs = index(directory)
    runs = runs[runs["complete"].astype(bool)]
    if query:
        runs = runs.query(query)
    if runs.empty:
        raise RunRecordError(f"no complete run below {directory} matches {query!r}")
    return Path(runs.sort_values("started", kind="stable")["run_dir"].iloc[-1])
