"""Configuration of the geometric query: offsets, horizons, gripper commands and IK tolerances.

Every number lives in a YAML file (``data/query/clutter.yaml``, ``data/query/conveyor.yaml``, with the
notes' sources in comments); the dataclasses below only name and check them. Lengths in metres, angles
in radians, times in seconds. Sections that a scenario never uses (push and throw in clutter, bins in
clutter) may be left out; an action that needs a missing section is pruned with a reason naming it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, Mapping

import yaml

from ..datafiles import DATA_DIR, resolve

QUERY_DIR = DATA_DIR / "query"


class QueryConfigError(ValueError):
    """A query configuration that is missing a key, has an unknown key or an out-of-range value."""


def _positive(value: float) -> bool:
    return value > 0


def _non_negative(value: float) -> bool:
    return value >= 0


def _at_least_one(value: float) -> bool:
    return value >= 1


def _fraction(value: float) -> bool:
    return 0 <= value <= 1


def _positive_list(value: tuple[float, ...]) -> bool:
    return len(value) > 0 and all(v > 0 for v in value)


def _interval(value: tuple[float, ...]) -> bool:
    return len(value) == 2 and 0 <= value[0] < value[1]


def _quarter_turn(value: float) -> bool:
    return -math.pi / 2 <= value <= math.pi / 2


# Field name -> predicate its value must satisfy (checked by `_build`); a field without a check is free.
_CHECKS: dict[str, tuple[typing.Callable[[Any], bool], str]] = {
    "positive": (_positive, "must be > 0"),
    "non_negative": (_non_negative, "must be >= 0"),
    "at_least_one": (_at_least_one, "must be >= 1"),
    "fraction": (_fraction, "must lie in [0, 1]"),
    "durations": (_positive_list, "must be a non-empty list of positive durations"),
    "angle": (_quarter_turn, "must lie in [-pi/2, pi/2]"),
    "interval": (_interval, "must be [low, high] with 0 <= low < high"),
}


def _field(check: str | None = None, **kwargs):
    return dataclasses.field(metadata={"check": check} if check else {}, **kwargs)


@dataclasses.dataclass(frozen=True)
class TimingConfig:
    """Discretisation of every segment. ``dt``: the trajectory optimiser's step; a segment of duration T
    gets N = round(T / dt) knots (at least 1) and lasts exactly N * dt. ``knots_per_segment``, when set,
    fixes N for every motion segment instead (dt = T / N per segment), so that all segments of one mode
    share N and form a single batched problem. ``velocity_margin``: after IK, a free or hold motion is
    stretched to at least this times its slowest joint's |Δq| / q̇_max (1: exactly at the velocity limit,
    which leaves no time to accelerate)."""

    dt: float = _field("positive")
    velocity_margin: float = _field("at_least_one")
    knots_per_segment: int | None = None


@dataclasses.dataclass(frozen=True)
class GripperConfig:
    """WSG-50 commands: finger opening (m) when open, closed on a box, and while pushing; force (N)."""

    open_width: float = _field("positive")
    closed_width: float = _field("non_negative")
    push_width: float = _field("non_negative")
    force: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Batched IK (``sydebo.kinematics.inverse_kinematics``) on ``frame``, within the planning limits less
    ``joint_margin``."""

    frame: str
    position_tolerance: float = _field("positive")
    rotation_tolerance: float = _field("positive")
    n_seeds: int = _field("positive")
    max_iterations: int = _field("positive")
    seed: int = 0
    joint_margin: float = _field("non_negative", default=0.0)  # rad inside the planning joint box


@dataclasses.dataclass(frozen=True)
class LiftConfig:
    """Straight up (world z) by ``height`` in ``duration``: prepended to a motion that starts at a contact
    (after a grasp, a placement or a push) so that the gripper leaves the object vertically."""

    height: float = _field("positive")
    duration: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class BeltConfig:
    """Picking from a running belt: a box is grasped no earlier than when it is within ``pick_reach`` of the
    robot base axis (horizontally); if the approach would end before that, the robot waits (after its
    lift) so that it ends then. Without this section the approach always starts at once."""

    pick_reach: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """One grasp mode (top or side). ``depth``: the TCP (centre between the fingertips) this far below the
    box's top face; ``approach``: the pre-grasp TCP this far back along the gripper's approach axis;
    ``durations``: [to the pre-grasp, pre-grasp to grasp]; ``close_duration``: the grasp action itself
    (arm still, fingers closing)."""

    depth: float = _field("non_negative")
    approach: float = _field("positive")
    durations: tuple[float, ...] = _field("durations")
    close_duration: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """Placing on a table slot (move-to-goal-table, move-to-free-table, then release). Slots form a grid of
    ``slot_pitch`` over the table top, ``slot_edge_margin`` inside its edges, filled nearest to the robot
    base axis first. A box takes the first free slot whose horizontal distance from the base axis lies in
    its grasp's band, [low, high]: ``slot_reach_top`` or ``slot_reach_side`` (a side-grasped box is set
    down by a level gripper pointing away from the base, which folds the arm onto itself when the slot is
    near). The box is let go with its bottom ``clearance`` above the top, after a pre-place ``approach``
    straight above."""

    approach: float = _field("positive")
    clearance: float = _field("non_negative")
    durations: tuple[float, ...] = _field("durations")
    release_duration: float = _field("positive")
    slot_pitch: float = _field("positive")
    slot_edge_margin: float = _field("non_negative")
    slot_reach_top: tuple[float, ...] = _field("interval")
    slot_reach_side: tuple[float, ...] = _field("interval")

    @property
    def slot_reach(self) -> tuple[float, float]:
        """The band that holds every slot of either grasp."""
        return min(self.slot_reach_top[0], self.slot_reach_side[0]), max(self.slot_reach_top[1], self.slot_reach_side[1])

    def reach(self, grasp_mode: str) -> tuple[float, ...]:
        return self.slot_reach_top if grasp_mode == "top" else self.slot_reach_side


@dataclasses.dataclass(frozen=True)
class BinConfig:
    """Dropping into a reachable bin (move-to-bin, then release). The release point is the point of the
    bin's open area nearest to the robot base: the footprint shrunk by ``wall_margin`` plus the box's
    half-extent, minus whatever lies within ``surface_clearance`` of a table or belt above the bin. The TCP
    releases ``release_height`` above the rim with the gripper pointing away from the base, pitched down by
    ``tilt``, after a pre-release ``approach`` straight above with the gripper level."""

    approach: float = _field("positive")
    release_height: float = _field("non_negative")
    tilt: float = _field("angle")
    wall_margin: float = _field("non_negative")
    surface_clearance: float = _field("non_negative")
    durations: tuple[float, ...] = _field("durations")
    release_duration: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """Pushing a large box off the belt into a bin, along the robot's forward axis. The push lane runs
    through the bin's release point (as for a drop, ``BinConfig``); the stroke starts with the TCP
    ``standoff`` behind the box's near face, at ``contact_height`` (fraction of the box height above its
    bottom), and ends with the box's centre on the release point. move-to-push goes to a pre-push pose
    ``approach`` above the stroke start, lowers to it (``durations``) and waits there for the box; push is
    one stroke of ``stroke_duration``."""

    approach: float = _field("positive")
    standoff: float = _field("non_negative")
    contact_height: float = _field("fraction")
    durations: tuple[float, ...] = _field("durations")
    stroke_duration: float = _field("positive")


@dataclasses.dataclass(frozen=True)
class ThrowPoseConfig:
    """A TCP pose in the vertical throw plane (through the base axis and the target bin): ``radius`` from
    the base axis, ``height`` above the base, gripper approach axis ``elevation`` above the horizontal
    (pointing toward the bin; negative points down)."""

    radius: float = _field("non_negative")
    height: float
    elevation: float = _field("angle")


@dataclasses.dataclass(frozen=True)
class ThrowConfig:
    """Throwing into a far bin: wind up, swing to the nominal ``release`` pose (the box leaves the gripper
    at the end of the swing, with the ballistic velocity of ``launch_angle`` that lands it on the bin's
    opening centre), then follow through to rest. ``durations``: [wind-up, swing, follow-through]. The
    release joint velocity is the one of least largest limit-scaled speed; a throw that needs more than
    ``max_speed_ratio`` of the velocity limits is pruned. ``release_seed``: the joint vector the release's
    IK starts from (the ratio depends on the arm's branch there; None: the previous waypoint's). Wind-up and follow-through are placed in joint
    space from the release state (uniform acceleration over the swing, uniform deceleration after it;
    `GeometricQuery._throw_releases`), so the swing's duration sets how far back the wind-up lies; the
    lift -> wind-up, swing and follow-through paths are clearance-checked (``ClearanceConfig``; a throw that
    fails is pruned). The contact-modes optimiser refines the release state; this is its starting point."""

    release: ThrowPoseConfig
    launch_angle: float = _field("angle")
    durations: tuple[float, ...] = _field("durations")
    max_speed_ratio: float = _field("fraction", default=0.95)
    release_seed: tuple[float, ...] | None = None  # IK seed of the release: the arm's branch sets the speed ratio


@dataclasses.dataclass(frozen=True)
class TransitConfig:
    """A raised waypoint before a long move's pre-pose (pre-grasp, pre-place, pre-release, pre-push): the
    pre-pose lifted by ``rise``, with its orientation. The move then turns and travels at that height and
    lowers straight onto the pre-pose in ``descent_duration`` (the transit takes the move's configured
    duration). Added when the gripper's approach axis turns by more than ``min_turn`` between the start and
    the pre-pose (a top grasp to a level one swings the fingers down), when the TCP travels more than
    ``min_distance`` horizontally (null: never for distance alone), and whenever the direct move fails the
    clearance check (``ClearanceConfig``). A transit IK cannot reach is dropped (the direct move stays,
    subject to the clearance check)."""

    rise: float = _field("positive")
    min_turn: float = _field("non_negative")
    descent_duration: float = _field("positive")
    min_distance: float | None = None


@dataclasses.dataclass(frozen=True)
class ClearanceConfig:
    """The clearance check of every transfer motion (to a transit, to a pre-pose, the throw's wind-up, swing
    and follow-through; the held box until the throw's release): at ``samples`` points of its straight
    joint-space path (the geometric path of the query's rest-to-rest cubic; for the swing, of its
    uniform-acceleration cubic from rest), every corner of the gripper's hull (``gripper_min`` ..
    ``gripper_max``, an axis-aligned box in the TCP frame) and of the held box must lie ``margin`` above any table, the belt, a
    bin's rim and any other box's top that it is over. A move that fails is given a transit, and pruned
    (naming the obstacle and the clearance) if it still fails (a throw's pieces get no transit: pruned)."""

    margin: float = _field("non_negative")
    samples: int = _field("positive")
    gripper_min: tuple[float, ...]
    gripper_max: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.gripper_min) != 3 or len(self.gripper_max) != 3 or any(
                low >= high for low, high in zip(self.gripper_min, self.gripper_max)):
            raise QueryConfigError("clearance.gripper_min/gripper_max must be 3 values each, min < max per axis, "
                                   f"got {list(self.gripper_min)}, {list(self.gripper_max)}")


@dataclasses.dataclass(frozen=True)
class QueryConfig:
    """Everything the geometric query needs (see the section classes)."""

    timing: TimingConfig
    gripper: GripperConfig
    ik: IKConfig
    lift: LiftConfig
    top_grasp: GraspConfig
    side_grasp: GraspConfig
    table: TableConfig | None = None
    bin: BinConfig | None = None
    push: PushConfig | None = None
    throw: ThrowConfig | None = None
    belt: BeltConfig | None = None
    transit: TransitConfig | None = None
    clearance: ClearanceConfig | None = None
    gravity: float = _field("positive", default=9.81)

    def __post_init__(self) -> None:
        for name, count in _DURATION_COUNTS.items():
            section = getattr(self, name)
            if section is not None and len(section.durations) != count:
                raise QueryConfigError(f"{name}.durations must list {count} durations, got {list(section.durations)}")

    @staticmethod
    def from_dict(data: Mapping[str, Any], source: str = "query config") -> "QueryConfig":
        return _build(QueryConfig, data, source)


# How many durations each section lists: the motions to a pre-pose and to the pose; the throw's three phases.
_DURATION_COUNTS = {"top_grasp": 2, "side_grasp": 2, "table": 2, "bin": 2, "push": 2, "throw": 3}


def _build(cls, data: Any, where: str):
    """Construct dataclass ``cls`` from a mapping, recursively, checking keys, types and ranges."""
    if not isinstance(data, Mapping):
        raise QueryConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise QueryConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(fields)}")
    values = {}
    for name, field in fields.items():
        path = f"{where}.{name}"
        if name not in data:
            required = field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
            if required and not _is_optional(hints[name]):
                raise QueryConfigError(f"{path}: missing")
            continue
        values[name] = _convert(hints[name], data[name], path)
        check = field.metadata.get("check")
        if check and values[name] is not None:
            predicate, message = _CHECKS[check]
            if not predicate(values[name]):
                raise QueryConfigError(f"{path} {message}, got {data[name]!r}")
    try:
        return cls(**values)
    except QueryConfigError as error:
        raise QueryConfigError(f"{where}: {error}") from None


def _is_optional(hint) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in typing.get_args(hint)


def _convert(hint, value: Any, path: str):
    if _is_optional(hint):
        if value is None:
            return None
        (hint,) = [arg for arg in typing.get_args(hint) if arg is not type(None)]
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, path)
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)):
            raise QueryConfigError(f"{path}: expected a list of numbers, got {value!r}")
        return tuple(_convert(float, item, f"{path}[{i}]") for i, item in enumerate(value))
    if hint is str:
        if not isinstance(value, str):
            raise QueryConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise QueryConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise QueryConfigError(f"{path}: expected a finite number, got {value!r}")
    return float(value)


def load_query_config(name_or_path: str | Path) -> QueryConfig:
    """Load ``data/query/<name>.yaml`` (``"clutter"``, ``"conveyor"``) or a YAML file by path."""
    path = resolve(name_or_path, QUERY_DIR, "query config", QueryConfigError)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise QueryConfigError(f"query config not found: {path}") from None
    except yaml.YAMLError as error:
        raise QueryConfigError(f"malformed YAML in {path}: {error}") from None
    return QueryConfig.from_dict(data, source=str(path))


def default_query_config(scenario: str) -> QueryConfig:
    """The built-in configuration for a scene's scenario (``Scene.scenario``: "sorting" or "conveyor")."""
    names = {"sorting": "clutter", "conveyor": "conveyor"}
    if scenario not in names:
        raise QueryConfigError(f"no default query config for scenario {scenario!r}; known: {sorted(names)}")
    return load_query_config(names[scenario])
