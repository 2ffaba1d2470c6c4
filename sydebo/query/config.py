"""Configuration of the geometric query: offsets, horizons, gripper commands and IK tolerances.

Every number lives in a YAML file (``data/query/clutter.yaml``, ``data/query/conveyor.yaml``, with the
notes' sources in comments); the dataclasses below only name and check them. Lengths in metres, angles
in radians, times in seconds. Sections that a scenario never uses (push and throw in clutter, bins in
clutter) may be left out; an action that needs a missing section is pruned with a reason naming it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal, Mapping

from ..config import build, load, setting
from ..datafiles import DATA_DIR, resolve
from ..errors import ConfigError

QUERY_DIR = DATA_DIR / "query"


class QueryConfigError(ConfigError):
    """A query configuration that is missing a key, has an unknown key or an out-of-range value."""


@dataclasses.dataclass(frozen=True)
class TimingConfig:
    """Discretisation of every segment. ``dt``: the trajectory optimiser's step; a segment of duration T
    gets N = round(T / dt) knots (at least 1) and lasts exactly N * dt. ``knots_per_segment``, when set,
    fixes N for every motion segment instead (dt = T / N per segment), so that all segments of one mode
    share N and form a single batched problem. ``velocity_margin``: after IK, a free or hold motion is
    stretched to at least this times its slowest joint's |Δq| / q̇_max (1: exactly at the velocity limit,
    which leaves no time to accelerate)."""

    dt: float = setting("positive")
    velocity_margin: float = setting("at_least_one")
    knots_per_segment: int | None = None


@dataclasses.dataclass(frozen=True)
class GripperConfig:
    """WSG-50 commands: finger opening (m) when open, closed on a box, and while pushing; force (N)."""

    open_width: float = setting("positive")
    closed_width: float = setting("non_negative")
    push_width: float = setting("non_negative")
    force: float = setting("positive")


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Batched IK (``sydebo.kinematics.inverse_kinematics``) of the robot's TCP frame (``robot.tcp_frame``),
    within the planning limits less ``joint_margin``."""

    position_tolerance: float = setting("positive")
    rotation_tolerance: float = setting("positive")
    n_seeds: int = setting("positive")
    max_iterations: int = setting("positive")
    seed: int = setting("seed", default=0)
    joint_margin: float = setting("non_negative", default=0.0)  # rad inside the planning joint box
    step_rule: Literal["descent", "projected"] = "descent"  # inverse_kinematics' step rule (docs/dynamics.md)


@dataclasses.dataclass(frozen=True)
class LiftConfig:
    """Straight up (world z) by ``height`` in ``duration``: prepended to a motion that starts at a contact
    (after a grasp, a placement or a push) so that the gripper leaves the object vertically."""

    height: float = setting("positive")
    duration: float = setting("positive")


@dataclasses.dataclass(frozen=True)
class BeltConfig:
    """Picking from a running belt: a box is grasped no earlier than when it is within ``pick_reach`` of the
    robot base axis (horizontally); if the approach would end before that, the robot waits (after its
    lift) so that it ends then. Without this section the approach always starts at once."""

    pick_reach: float = setting("positive")


@dataclasses.dataclass(frozen=True)
class GraspConfig:
    """One grasp mode (top or side). ``depth``: the TCP (centre between the fingertips) this far below the
    box's top face; ``approach``: the pre-grasp TCP this far back along the gripper's approach axis;
    ``durations``: [to the pre-grasp, pre-grasp to grasp]; ``close_duration``: the grasp action itself
    (arm still, fingers closing)."""

    depth: float = setting("non_negative")
    approach: float = setting("positive")
    durations: tuple[float, ...] = setting("durations")
    close_duration: float = setting("positive")


@dataclasses.dataclass(frozen=True)
class TableConfig:
    """Placing on a table slot (move-to-goal-table, move-to-free-table, then release). Slots form a grid of
    ``slot_pitch`` over the table top, ``slot_edge_margin`` inside its edges, filled nearest to the robot
    base axis first. A box takes the first free slot whose horizontal distance from the base axis lies in
    its grasp's band, [low, high]: ``slot_reach_top`` or ``slot_reach_side`` (a side-grasped box is set
    down by a level gripper pointing away from the base, which folds the arm onto itself when the slot is
    near). The box is let go with its bottom ``clearance`` above the top, after a pre-place ``approach``
    straight above."""

    approach: float = setting("positive")
    clearance: float = setting("non_negative")
    durations: tuple[float, ...] = setting("durations")
    release_duration: float = setting("positive")
    slot_pitch: float = setting("positive")
    slot_edge_margin: float = setting("non_negative")
    slot_reach_top: tuple[float, ...] = setting("interval")
    slot_reach_side: tuple[float, ...] = setting("interval")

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
    ``tilt``, after a pre-release ``approach`` straight above with the gripper level. A box dropped into a
    bin that already holds boxes is released at the nearest point at least ``release_spacing`` from them
    (0: every box at the same point, as the authors' code does; a box dropped onto another may come to
    rest above the rim)."""

    approach: float = setting("positive")
    release_height: float = setting("non_negative")
    tilt: float = setting("angle")
    wall_margin: float = setting("non_negative")
    surface_clearance: float = setting("non_negative")
    durations: tuple[float, ...] = setting("durations")
    release_duration: float = setting("positive")
    release_spacing: float = setting("non_negative", default=0.0)


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """Pushing a large box off the belt into a bin, along the robot's forward axis. The push lane runs
    through the bin's release point (as for a drop, ``BinConfig``); the stroke starts with the TCP
    ``standoff`` behind the box's near face, at ``contact_height`` (fraction of the box height above its
    bottom), and ends with the box's centre on the release point. move-to-push goes to a pre-push pose
    ``approach`` above the stroke start, lowers to it (``durations``) and waits there for the box; push is
    one stroke of ``stroke_duration``."""

    approach: float = setting("positive")
    standoff: float = setting("non_negative")
    contact_height: float = setting("fraction")
    durations: tuple[float, ...] = setting("durations")
    stroke_duration: float = setting("positive")


@dataclasses.dataclass(frozen=True)
class ThrowPoseConfig:
    """A TCP pose in the vertical throw plane (through the base axis and the target bin): ``radius`` from
    the base axis, ``height`` above the base, gripper approach axis ``elevation`` above the horizontal
    (pointing toward the bin; negative points down)."""

    radius: float = setting("non_negative")
    height: float
    elevation: float = setting("angle")


@dataclasses.dataclass(frozen=True)
class ThrowConfig:
    """Throwing into a far bin: wind up, swing to the nominal ``release`` pose (the box leaves the gripper
    at the end of the swing, with the ballistic velocity of ``launch_angle`` that lands it on the bin's
    opening centre), then follow through to rest. ``durations``: [wind-up, swing, follow-through]. The
    release joint velocity is the one of least largest limit-scaled speed; a throw that needs more than
    ``max_speed_ratio`` of the velocity limits is pruned. ``release_seed``: the joint vector the release's
    IK starts from (the ratio depends on the arm's branch there; None: the previous waypoint's). Wind-up and follow-through are placed in joint
    space from the release state (uniform acceleration over the swing, uniform deceleration after it;
    `sydebo.query.throw.throw_releases`), so the swing's duration sets how far back the wind-up lies; the
    lift -> wind-up, swing and follow-through paths are clearance-checked (``ClearanceConfig``; a throw that
    fails is pruned). The contact-modes optimiser refines the release state; this is its starting point."""

    release: ThrowPoseConfig
    launch_angle: float = setting("angle")
    durations: tuple[float, ...] = setting("durations")
    max_speed_ratio: float = setting("fraction", default=0.95)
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

    rise: float = setting("positive")
    min_turn: float = setting("non_negative")
    descent_duration: float = setting("positive")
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

    margin: float = setting("non_negative")
    samples: int = setting("positive")
    gripper_min: tuple[float, ...]
    gripper_max: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.gripper_min) != 3 or len(self.gripper_max) != 3 or any(
                low >= high for low, high in zip(self.gripper_min, self.gripper_max)):
            raise QueryConfigError("must be 3 values each, min < max per axis", key="gripper_min/gripper_max",
                                   got=[list(self.gripper_min), list(self.gripper_max)])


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

    def __post_init__(self) -> None:
        for name, count in _DURATION_COUNTS.items():
            section = getattr(self, name)
            if section is not None and len(section.durations) != count:
                raise QueryConfigError(f"must list {count} durations", key=f"{name}.durations", got=list(section.durations))

    @staticmethod
    def from_dict(data: Mapping[str, Any], source: str = "query config") -> "QueryConfig":
        return build(QueryConfig, data, source, error=QueryConfigError)


# How many durations each section lists: the motions to a pre-pose and to the pose; the throw's three phases.
_DURATION_COUNTS = {"top_grasp": 2, "side_grasp": 2, "table": 2, "bin": 2, "push": 2, "throw": 3}


def load_query_config(name_or_path: str | Path) -> QueryConfig:
    """Load ``data/query/<name>.yaml`` (``"clutter"``, ``"conveyor"``) or a YAML file by path."""
    path = resolve(name_or_path, QUERY_DIR, "query config", QueryConfigError)
    return load(QueryConfig, path, error=QueryConfigError)


def default_query_config(scenario: str) -> QueryConfig:
    """The built-in configuration for a scene's scenario (``Scene.scenario``: "sorting" or "conveyor")."""
    names = {"sorting": "clutter", "conveyor": "conveyor"}
    if scenario not in names:
        raise QueryConfigError(f"no default query config for scenario {scenario!r}; known: {sorted(names)}")
    return load_query_config(names[scenario])
