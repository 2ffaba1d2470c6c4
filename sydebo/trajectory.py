"""Trajectory types shared by the planner, the run records, the viewer and the simulator.

A plan is a sequence of *segments*, one per symbolic action. Each `Segment` holds the action's
optimised joint trajectory on its own time grid and what the world does meanwhile:

========================  ==============  ===================================================
field                     shape           meaning
========================  ==============  ===================================================
``action``                str             the action in pyperplan form, e.g. ``(grasp iiwa box_3)``
``t``                     [N+1]           absolute plan time of every knot (s), strictly increasing
``q``, ``qd``             [N+1, 7]        joint positions (rad) and velocities (rad/s) at the knots
``tau``                   [N, 7]          joint torques (N m), held over each interval [t_k, t_k+1)
``lam``                   [N, m] or None  contact force (the contact TO's lambda), per interval
``gripper``               [N+1] or None   commanded gripper opening width (m) at the knots
``held_object``           str or None     the box rigidly attached to the gripper in this segment
``object_poses``          {name: [N+1,7]} world poses of the boxes that move in this segment:
                                          xyz (m) then the unit quaternion (w, x, y, z)
``cost``                  float           the segment's trajectory cost J (NaN when unknown)
``status``                str             the optimiser's status (``converged``, ...)
``residuals``             {name: [K]}     ADMM residual history per block over K iterations
``info``                  dict            anything else JSON-serialisable (solver counters, ...)
========================  ==============  ===================================================

Arrays are numpy float64 (converted on construction; torch tensors are accepted). Joint order is the
robot's (``iiwa_joint_1`` ... ``iiwa_joint_7``). `RunData` is the whole run: the segments in order,
the scene, the config and free-form metadata, plus search events and timings; the planner's ``Plan``
is built on it (or converts to it with ``to_rundata()``), and `as_rundata` accepts either.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .errors import SydeboError

N_JOINTS = 7
POSE_SIZE = 7  # xyz + quaternion (w, x, y, z)
# The interactions (a piece's ``mode`` in ``Segment.info["pieces"]``, `sydebo.query.INTERACTIONS`) in which
# the action's box moves with the gripper.
CARRYING = frozenset({"hold", "throw"})


class TrajectoryError(SydeboError):
    """A segment or run whose arrays have the wrong shape, are not finite, or go back in time."""


def _array(value, name: str, action: str) -> np.ndarray:
    if hasattr(value, "detach"):  # torch tensor
        value = value.detach().cpu().numpy()
    try:
        array = np.array(value, dtype=np.float64)  # a copy: segments own their data
    except (TypeError, ValueError) as error:
        raise TrajectoryError(f"segment {action!r}: {name} is not numeric: {error}") from None
    return array


def _check_shape(array: np.ndarray, shape: tuple[int, ...], name: str, action: str) -> None:
    if array.shape != shape:
        raise TrajectoryError(f"segment {action!r}: {name} has shape {array.shape}, expected {shape}")
    if not np.all(np.isfinite(array)):
        raise TrajectoryError(f"segment {action!r}: {name} has non-finite entries")


@dataclasses.dataclass
class Segment:
    """One action's trajectory (see the module docstring for every field's shape and unit)."""

    action: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    lam: np.ndarray | None = None
    gripper: np.ndarray | None = None
    held_object: str | None = None
    object_poses: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    cost: float = math.nan
    status: str = ""
    residuals: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.action, str) or not self.action.strip():
            raise TrajectoryError(f"segment action must be a non-empty string, got {self.action!r}")
        a = self.action
        self.t = _array(self.t, "t", a)
        if self.t.ndim != 1 or self.t.size < 2:
            raise TrajectoryError(f"segment {a!r}: t must be 1-D with at least 2 knots, got shape {self.t.shape}")
        n = self.t.size - 1
        _check_shape(self.t, (n + 1,), "t", a)
        if np.any(np.diff(self.t) <= 0):
            raise TrajectoryError(f"segment {a!r}: t must be strictly increasing")
        self.q = _array(self.q, "q", a)
        _check_shape(self.q, (n + 1, N_JOINTS), "q", a)
        self.qd = _array(self.qd, "qd", a)
        _check_shape(self.qd, (n + 1, N_JOINTS), "qd", a)
        self.tau = _array(self.tau, "tau", a)
        _check_shape(self.tau, (n, N_JOINTS), "tau", a)
        if self.lam is not None:
            self.lam = _array(self.lam, "lam", a)
            if self.lam.ndim == 1:
                self.lam = self.lam[:, None]
            if self.lam.ndim != 2:
                raise TrajectoryError(f"segment {a!r}: lam must be [N, m], got shape {self.lam.shape}")
            _check_shape(self.lam, (n, self.lam.shape[1]), "lam", a)
        if self.gripper is not None:
            self.gripper = _array(self.gripper, "gripper", a)
            _check_shape(self.gripper, (n + 1,), "gripper", a)
            if np.any(self.gripper < 0):
                raise TrajectoryError(f"segment {a!r}: gripper widths must be >= 0 m")
        if self.held_object is not None and not isinstance(self.held_object, str):
            raise TrajectoryError(f"segment {a!r}: held_object must be a box name or None")
        poses = {}
        for name, pose in dict(self.object_poses).items():
            pose = _array(pose, f"object_poses[{name!r}]", a)
            _check_shape(pose, (n + 1, POSE_SIZE), f"object_poses[{name!r}]", a)
            norms = np.linalg.norm(pose[:, 3:], axis=1)
            if np.any(np.abs(norms - 1.0) > 1e-6):
                raise TrajectoryError(f"segment {a!r}: object_poses[{name!r}] quaternions are not unit (w, x, y, z)")
            poses[str(name)] = pose
        self.object_poses = poses
        self.cost = float(self.cost) if self.cost is not None else math.nan
        self.status = str(self.status)
        residuals = {}
        for name, history in dict(self.residuals).items():
            history = _array(history, f"residuals[{name!r}]", a)
            if history.ndim != 1:
                raise TrajectoryError(f"segment {a!r}: residuals[{name!r}] must be 1-D (one value per iteration)")
            residuals[str(name)] = history
        self.residuals = residuals
        self.info = dict(self.info)

    # -- derived ---------------------------------------------------------------------------
    @property
    def n_intervals(self) -> int:
        return self.t.size - 1

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    @property
    def dt(self) -> np.ndarray:
        """Interval lengths [N]."""
        return np.diff(self.t)

    def equals(self, other: "Segment", atol: float = 0.0) -> bool:
        """Field-by-field equality, arrays within ``atol`` (0: exact)."""
        def close(a, b):
            if a is None or b is None:
                return a is None and b is None
            return a.shape == b.shape and bool(np.all(np.abs(a - b) <= atol))

        same_cost = (math.isnan(self.cost) and math.isnan(other.cost)) or abs(self.cost - other.cost) <= atol
        return (
            self.action == other.action and self.held_object == other.held_object and self.status == other.status
            and same_cost and all(close(getattr(self, f), getattr(other, f)) for f in ("t", "q", "qd", "tau", "lam", "gripper"))
            and self.object_poses.keys() == other.object_poses.keys()
            and all(close(self.object_poses[k], other.object_poses[k]) for k in self.object_poses)
            and self.residuals.keys() == other.residuals.keys()
            and all(close(self.residuals[k], other.residuals[k]) for k in self.residuals)
            and self.info == other.info
        )


@dataclasses.dataclass(frozen=True)
class Discontinuity:
    """A jump between segment ``index - 1``'s last knot and segment ``index``'s first knot."""

    index: int
    quantity: str  # "t", "q", "qd", "gripper" or "object:<name>"
    jump: float  # largest absolute difference

    def __str__(self) -> str:
        return f"segment {self.index}: {self.quantity} jumps by {self.jump:.3g}"


@dataclasses.dataclass
class RunData:
    """A planner run: segments in execution order plus what produced them.

    ``scene`` names the scene (a built-in name or a path); ``scene_data`` optionally holds the full
    scene as `sydebo.scenes.scene_to_dict` gives it, so a record can be replayed without the file.
    ``search_events`` are JSON-serialisable dicts with at least a ``kind``; ``timings`` maps phase
    names to seconds.
    """

    segments: list[Segment]
    scene: str = ""
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    metadata: dict[str, Any] = dataclasses.field(default_factory=dict)
    search_events: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    scene_data: dict[str, Any] | None = None
    seed: int | None = None

    def __post_init__(self) -> None:
        self.segments = list(self.segments)
        for i, segment in enumerate(self.segments):
            if not isinstance(segment, Segment):
                raise TrajectoryError(f"RunData.segments[{i}] is a {type(segment).__name__}, not a Segment")

    @property
    def actions(self) -> list[str]:
        return [s.action for s in self.segments]

    @property
    def total_cost(self) -> float:
        return float(sum(s.cost for s in self.segments))

    @property
    def duration(self) -> float:
        return self.segments[-1].t_end - self.segments[0].t_start if self.segments else 0.0

    def continuity(self, atol: float = 1e-9, time_gaps: bool = True) -> list[Discontinuity]:
        """Jumps larger than ``atol`` between consecutive segments (empty list: continuous).

        Each segment must start where the previous one ended: same time (unless ``time_gaps`` is
        False, which allows waiting between segments), joint positions and velocities, gripper width,
        and pose of every object both segments record.
        """
        found = []
        for i in range(1, len(self.segments)):
            a, b = self.segments[i - 1], self.segments[i]
            checks = [("q", a.q[-1], b.q[0]), ("qd", a.qd[-1], b.qd[0])]
            if time_gaps:
                checks.insert(0, ("t", a.t[-1:], b.t[:1]))
            elif b.t[0] < a.t[-1] - atol:
                found.append(Discontinuity(i, "t", float(a.t[-1] - b.t[0])))
            if a.gripper is not None and b.gripper is not None:
                checks.append(("gripper", a.gripper[-1:], b.gripper[:1]))
            for name in sorted(a.object_poses.keys() & b.object_poses.keys()):
                pa, pb = a.object_poses[name][-1], b.object_poses[name][0]
                # q and -q are the same rotation
                rot = min(np.max(np.abs(pa[3:] - pb[3:])), np.max(np.abs(pa[3:] + pb[3:])))
                jump = max(float(np.max(np.abs(pa[:3] - pb[:3]))), float(rot))
                if jump > atol:
                    found.append(Discontinuity(i, f"object:{name}", jump))
            for quantity, end, start in checks:
                jump = float(np.max(np.abs(end - start)))
                if jump > atol:
                    found.append(Discontinuity(i, quantity, jump))
        return found

    def check_continuity(self, atol: float = 1e-9, time_gaps: bool = True) -> None:
        """Raise `TrajectoryError` listing every jump that `continuity` finds."""
        found = self.continuity(atol, time_gaps)
        if found:
            raise TrajectoryError("discontinuous run: " + "; ".join(map(str, found)))

    def concatenated(self) -> dict[str, np.ndarray]:
        """The whole run as one time series (numpy arrays, one row per knot).

        The first knot of every segment after the first is dropped where it coincides in time with
        the previous segment's last knot (a continuous boundary), so ``t`` is strictly increasing.
        Keys: ``t`` [M], ``segment`` [M] (index of the segment the knot belongs to), ``q``/``qd`` [M, 7],
        ``tau`` [M, 7] (the torque applied from that knot on; the run's last knot and a segment's last
        knot before a time gap repeat the interval's torque), ``gripper`` [M] (NaN where unknown).
        """
        if not self.segments:
            raise TrajectoryError("RunData has no segments")
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "segment", "q", "qd", "tau", "gripper")}
        for i, s in enumerate(self.segments):
            start = 1 if i > 0 and abs(s.t[0] - self.segments[i - 1].t[-1]) <= 1e-12 else 0
            tau = np.vstack([s.tau, s.tau[-1:]])
            parts["t"].append(s.t[start:])
            parts["segment"].append(np.full(s.t.size - start, i, dtype=np.int64))
            parts["q"].append(s.q[start:])
            parts["qd"].append(s.qd[start:])
            parts["tau"].append(tau[start:])
            gripper = s.gripper if s.gripper is not None else np.full(s.t.size, np.nan)
            parts["gripper"].append(gripper[start:])
        out = {k: np.concatenate(v) for k, v in parts.items()}
        # a boundary knot dropped from segment i is segment i-1's last knot: it starts segment i's
        # first interval, so it takes segment i's first torque
        for i in range(1, len(self.segments)):
            if abs(self.segments[i].t[0] - self.segments[i - 1].t[-1]) <= 1e-12:
                last = np.flatnonzero(out["segment"] == i - 1)[-1]
                out["tau"][last] = self.segments[i].tau[0]
        if np.any(np.diff(out["t"]) <= 0):
            raise TrajectoryError("segments overlap in time: concatenated t is not increasing")
        return out


def as_rundata(plan_or_rundata: Any) -> RunData:
    """A `RunData` from a `RunData`, an object with ``to_rundata()`` (the planner's ``Plan``), or any
    object with ``.segments`` whose items carry at least ``action, t, q, qd, tau``."""
    if isinstance(plan_or_rundata, RunData):
        return plan_or_rundata
    if hasattr(plan_or_rundata, "to_rundata"):
        run = plan_or_rundata.to_rundata()
        if not isinstance(run, RunData):
            raise TypeError(f"{type(plan_or_rundata).__name__}.to_rundata() returned {type(run).__name__}")
        return run
    if not hasattr(plan_or_rundata, "segments"):
        raise TypeError(f"expected a RunData or a plan with .segments, got {type(plan_or_rundata).__name__}")
    segments = [_as_segment(s) for s in plan_or_rundata.segments]
    scene = getattr(plan_or_rundata, "scene", "")
    scene_name = scene if isinstance(scene, str) else getattr(scene, "name", "")
    return RunData(segments=segments, scene=scene_name,
                   config=dict(getattr(plan_or_rundata, "config", {}) or {}),
                   timings=dict(getattr(plan_or_rundata, "timings", {}) or {}))


def _as_segment(segment: Any) -> Segment:
    if isinstance(segment, Segment):
        return segment
    fields = {f.name for f in dataclasses.fields(Segment)}
    values = {name: getattr(segment, name) for name in fields if hasattr(segment, name)}
    missing = {"action", "t", "q", "qd", "tau"} - values.keys()
    if missing:
        raise TypeError(f"segment {type(segment).__name__} lacks {sorted(missing)}")
    return Segment(**values)

