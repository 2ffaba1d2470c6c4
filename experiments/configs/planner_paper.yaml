# Paper-size planner runs: the query's own discretisation (dt 0.01 in clutter, 0.005 on the conveyor), the optimisers' defaults and the planner's ADMM cap.
# sydebo.planner.PlannerConfig; see docs/planner.md.
dt: null
refine: true
search:
  lookahead_depth: 15
  alpha: 1.5
  object_base_cost: 10.0
  node_budget: 20000
  time_budget: 3600.0
admm:                     # sydebo.to.ADMMOptions: paper tolerances and the planner's cap (its default, stated:
  max_iterations: 1000    # ADMMOptions' own 200 ended a dt-0.01 clutter transit, 5x the quick knots, unconverged)
