# Quick planner runs (tests, smoke checks): coarse knots and capped stage-1 DDP.
# sydebo.planner.PlannerConfig; see docs/planner.md. Paper settings: planner_paper.yaml.
dt: 0.05                  # TO step (the query's default is 0.01 in clutter, as the paper)
knots_per_segment: null
refine: true              # stage 2: DDP-ADMM of every segment of the found path
ddp:                      # stage 1 (sydebo.to.DDPOptions)
  max_iterations: 30
admm:                     # stage 2 (sydebo.to.ADMMOptions), paper tolerances
  max_iterations: 200
  eps_abs: 1.0e-4
  eps_rel: 1.0e-4
collision:                # stage 2's collision avoidance (sydebo.planner.CollisionConfig); null: none
  margin: 0.005           # m, every active pair at every knot
search:                   # sydebo.search.SearchConfig
  node_budget: 2000
  time_budget: 600.0
