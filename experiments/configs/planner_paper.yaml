# Paper-size planner runs: the query's own discretisation (dt 0.01) and the optimisers' defaults.
# sydebo.planner.PlannerConfig; see docs/planner.md.
dt: null
refine: true
search:
  lookahead_depth: 15
  alpha: 1.5
  object_base_cost: 10.0
  node_budget: 20000
  time_budget: 3600.0
