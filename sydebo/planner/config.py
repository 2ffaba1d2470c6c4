"""Planner settings and which optimiser mode each query interaction is solved in, per stage."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

from ..config import build, load, setting, to_mapping, validate
from ..query import INTERACTIONS
from ..robot import RobotModel
from ..search import SearchConfig
from ..to import MODES as TO_MODES
from ..to import ADMMOptions, DDPOptions
from ..to.blocks import RHO_POSITION
from ..to.collision_block import DEFAULT_MARGIN, DEFAULT_REACH
from ..trajectory import CARRYING

# The optimiser mode each query interaction is solved in where its own mode is not built: stage 1 batches
# arm-only DDP (the paper's plain DDP edge costs), so there every interaction is free arm motion.
STAND_IN_MODES = {"free": "free", "hold": "free", "push": "free", "throw": "free"}
# Interactions that stage 2 solves in their own contact mode of `sydebo.to.contact`. Hold and throw stay
# arm-only there, with the held box merged into the arm (`sydebo.planner.stage2`).
STAGE2_CONTACT_MODES = ("push",)
# Stage 2's ADMM cap: at the paper's discretisation (dt 0.01 in clutter: five times the quick config's
# knots) ADMMOptions' 200 ended a clutter transit unconverged and the plan failed.
STAGE2_ADMM_ITERATIONS = 1000


@dataclasses.dataclass(frozen=True)
class CollisionConfig:
    """Collision avoidance in stage 2. ``margin`` (m): the least distance every active pair keeps, at
    every knot. ``block``: the collision constraint in DDP-ADMM (off: refined pieces are only checked, so a
    piece whose warm start collides is rejected). ``reach`` (m): the block holds the pairs that come within
    this of their required distance in the warm start (the others are checked afterwards, and a piece that
    comes too close through one of them is solved once more with it). ``rho``: the block's penalty.
    ``stage1_weight`` (1/m^2): stage 1's soft collision cost, added to each edge's cost: the weight times
    sum_k sum_p max(0, r_p - d_p(q_k))^2 over every ``stage1_stride``-th knot of the stage-1 solution, r_p
    being ``stage1_distance`` or less where a piece's first or last knot has less (0, the default: the
    paper's stage-1 costs, the DDP cost J only)."""

    margin: float = setting("non_negative", default=DEFAULT_MARGIN)
    block: bool = True
    reach: float = setting("non_negative", default=DEFAULT_REACH)
    rho: float = setting("positive", default=RHO_POSITION)
    stage1_weight: float = setting("non_negative", default=0.0)
    stage1_distance: float = setting("non_negative", default=0.03)
    stage1_stride: int = setting("at_least_one", default=4)

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner settings (YAML: `load` a file, or ``PlannerConfig.from_dict(mapping)``).

    ``search``: the multi-stage search (budgets, look-ahead, α, action preferences; `SearchConfig`).
    ``ddp``: stage 1's batched DDP (`DDPOptions`). ``admm``: stage 2's DDP-ADMM (`ADMMOptions`; its
    ``ddp``/``stage1`` entries are nested mappings), capped at `STAGE2_ADMM_ITERATIONS`. ``refine``: run
    stage 2 (off: plans keep stage-1 trajectories, whose segments start at the query's nominal states, so
    they are not continuous to 1e-9). ``query``: a query config name or path (None: the scene scenario's built-in one).
    ``dt`` / ``knots_per_segment``: override the query's discretisation (quick runs: dt 0.05).
    ``push_admm_iterations``: stage 2's ADMM iteration cap for push strokes (the rest of ``admm``
    applies): the contact force converges more slowly than free motion (docs/planner.md).
    ``collision``: stage 2's collision avoidance (`CollisionConfig`; null: none, the refined pieces are
    neither constrained nor checked, only the query's height test of its straight paths applies: the
    baseline the collision constraint's cost is measured against).
    """

    search: SearchConfig = SearchConfig()
    ddp: DDPOptions = DDPOptions()
    admm: ADMMOptions = ADMMOptions(max_iterations=STAGE2_ADMM_ITERATIONS)
    push_admm_iterations: int = setting("at_least_one", default=1000)
    collision: CollisionConfig | None = CollisionConfig()
    refine: bool = True
    query: str | None = None
    dt: float | None = setting("positive", default=None)
    knots_per_segment: int | None = setting("at_least_one", default=None)

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str | None = None) -> "PlannerConfig":
        return build(cls, data, source)

    @classmethod
    def load(cls, path: str | Path) -> "PlannerConfig":
        return load(cls, Path(path))

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)


def resolve_to_modes(robot: RobotModel, stage: int = 1) -> dict[str, str]:
    """Query interaction -> the optimiser mode it is solved in at ``stage`` (1: edge costs, 2: refinement):
    itself when registered with the arm-only state (q, qd), or in stage 2 when it is one of
    ``STAGE2_CONTACT_MODES`` and registered; else its stand-in (``STAND_IN_MODES``)."""
    if stage not in (1, 2):
        raise ValueError(f"stage must be 1 or 2, got {stage!r}")
    modes = {}
    for interaction in INTERACTIONS:
        spec = TO_MODES.get(interaction)
        arm_only = spec is not None and set(spec.state_layout(robot)) == {"q", "qd"}
        contact = stage == 2 and spec is not None and interaction in STAGE2_CONTACT_MODES
        modes[interaction] = interaction if arm_only or contact else STAND_IN_MODES[interaction]
    return modes
