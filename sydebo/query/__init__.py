"""The geometric query (paper Sec. III-C): symbolic actions -> gripper waypoints -> batched IK ->
trajectory segments for the optimiser. See docs/query.md.

Typical use by the search::

    from sydebo.query import GeometricQuery, batch_segments
    query = GeometricQuery(scene, robot)                 # config: data/query/<scenario>.yaml
    world, robot_state = query.initial_state()
    children = query.expand(world, robot_state, ["(move-to-object-top iiwa box_3 table_0)", ...])
    for batch in batch_segments([c for c in children if c.feasible]):
        problem = OCProblem(robot, batch.x0, batch.x_goal, batch.N, batch.dt, mode=batch.mode)
"""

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
from .query import (
    ACTIONS,
    MODES,
    GeometricQuery,
    Infeasibility,
    MotionRequest,
    ParsedAction,
    QueryError,
    Segment,
    SegmentBatch,
    ThrowRelease,
    batch_segments,
    push_wait,
    request_totals,
)
from .state import BoxPlacement, HeldBox, RobotState, WorldState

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
    "Infeasibility",
    "LiftConfig",
    "MODES",
    "MotionRequest",
    "ParsedAction",
    "PushConfig",
    "QueryConfig",
    "QueryConfigError",
    "QueryError",
    "RobotState",
    "Segment",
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
]
