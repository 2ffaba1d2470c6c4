"""The geometric query (paper Sec. III-C): symbolic actions -> gripper waypoints -> batched IK ->
trajectory segments for the optimiser. See docs/query.md.

`GeometricQuery.evaluate` (``query``) runs the children of one or more search nodes through one
pipeline; each step works on all of them at once and edits their drafts (``draft``) in place:

=================  ==========================================================================  ==========
step               what it does                                                                 module
=================  ==========================================================================  ==========
parse              ``(verb robot box [place])`` -> `ParsedAction` by the verb table ``ACTIONS``  actions
sketch             TCP waypoints and timing by the sketcher registered for the action's kind;   sketch
                   a transit before each transfer move that turns the gripper                   transits
solve              one batched IK call per waypoint level                                       ik
throw releases     a throw's release joint velocity; its wind-up and follow-through             throw
clear paths        transits for the moves whose straight paths pass too low, solved again       clearance
retime             motions stretched to the velocity limits; waits and belt-box targets follow  timing
check clearance    prune the children whose moves still pass too low                            clearance
assemble           a `MotionRequest` per child: its `MotionSegment`s and the state after it      assemble
=================  ==========================================================================  ==========

Underneath: the outputs and their batching for the optimiser (``segments``: `batch_segments`,
`request_totals`), frames and placement geometry (``geometry``), search-node state (``state``),
configuration (``config``; data/query/<scenario>.yaml).

Typical use by the search::

    from sydebo.query import GeometricQuery, batch_segments
    query = GeometricQuery(scene, robot)                 # config: data/query/<scenario>.yaml
    world, robot_state = query.initial_state()
    children = query.expand(world, robot_state, ["(move-to-object-top iiwa box_3 table_0)", ...])
    to_modes = resolve_to_modes(robot)                   # sydebo.planner: interaction -> optimiser mode
    for batch in batch_segments([c for c in children if c.feasible]):
        problem = OCProblem(robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=to_modes[batch.interaction])
"""

from .actions import ACTIONS, ParsedAction, QueryError, sketcher
from .config import (
    BinConfig,
    ClearanceConfig,
    GraspConfig,
    GripperConfig,
    IKConfig,
    LiftConfig,
    PushConfig,
    QueryConfig,
    QueryConfigError,
    TableConfig,
    ThrowConfig,
    ThrowPoseConfig,
    TimingConfig,
    TransitConfig,
    default_query_config,
    load_query_config,
)
from .query import GeometricQuery
from .segments import (
    INTERACTIONS,
    Infeasibility,
    MotionRequest,
    MotionSegment,
    SegmentBatch,
    ThrowRelease,
    batch_segments,
    request_totals,
)
from .state import BoxPlacement, HeldBox, RobotState, WorldState
from .timing import push_wait

__all__ = [
    "ACTIONS",
    "BinConfig",
    "BoxPlacement",
    "ClearanceConfig",
    "GeometricQuery",
    "GraspConfig",
    "GripperConfig",
    "HeldBox",
    "IKConfig",
    "INTERACTIONS",
    "Infeasibility",
    "LiftConfig",
    "MotionRequest",
    "MotionSegment",
    "ParsedAction",
    "PushConfig",
    "QueryConfig",
    "QueryConfigError",
    "QueryError",
    "RobotState",
    "SegmentBatch",
    "TableConfig",
    "ThrowConfig",
    "ThrowPoseConfig",
    "ThrowRelease",
    "TimingConfig",
    "TransitConfig",
    "WorldState",
    "batch_segments",
    "default_query_config",
    "load_query_config",
    "push_wait",
    "request_totals",
    "sketcher",
]
