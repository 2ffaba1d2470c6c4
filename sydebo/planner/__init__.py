"""The bilevel planner (paper §III, Algorithm 1): a symbolic search whose edges are costed by trajectory
optimisation, subtask by subtask. Where each step lives, in the order a plan is made:

    plan.plan(scene)                      the entry point: the query, the stages, the search, the plans
      scene -> PDDL task (sydebo.symbolic) -> causal-graph subtasks, solved in order (sydebo.search)
      stage1.edge_costs                   expanding a node: the geometric query of all its children
                                          (sydebo.query: waypoints, batched IK), then ONE batched DDP per
                                          (interaction, N) group; g = parent.g + J_path + J_discrete
      stage2.refine_path                  at a goal: DDP-ADMM of every segment of the path, chained, warm-
                                          started from stage 1; a rejected path sends the search on
        avoidance.Geometries              a piece's collision geometry: its constraint and its check
        pieces.refine_segment             a free or carrying piece (the held box merged into the arm)
        push.refine_push                  a push stroke in the push contact mode (friction cone)
      assembly.action_segment             one trajectory Segment per action: boxes moved, wrenches λ
    -> results.Plan                       a sydebo.trajectory.RunData plus costs, subtasks, statistics

`config` holds `PlannerConfig` and which optimiser mode each query interaction is solved in per stage
(`resolve_to_modes`): stage 1 (the paper's plain DDP edge costs) solves every interaction as arm-only
motion; stage 2 solves a push stroke in its contact mode and carrying pieces (hold, throw) with the box
merged into the arm, so in both τ carries the box. `results` holds the records the steps share (the
optimised pieces and edges, `Plan`, the telemetry), so the steps import downward only. Every segment of
a path is optimised, the stationary ones (gripper actions, waits) included, so stage 1 and stage 2 cost
the same segments. A run folder holds a plan: `sydebo.records.save_plan` / `load_plan`. See
docs/planner.md.
"""

from .config import CARRYING, STAGE2_CONTACT_MODES, STAND_IN_MODES, CollisionConfig, PlannerConfig, resolve_to_modes
from .plan import make_query, plan, query_settings
from .results import EdgeSolution, Payload, Plan, ProgressFn, PushContact, SegmentSolution, Telemetry

__all__ = ["CARRYING", "CollisionConfig", "EdgeSolution", "Payload", "Plan", "PlannerConfig", "ProgressFn", "PushContact",
           "STAGE2_CONTACT_MODES", "STAND_IN_MODES", "SegmentSolution", "Telemetry", "make_query", "plan", "query_settings",
           "resolve_to_modes"]
