# The paper's scalability experiment (Fig. 7; notes §7.3): planning time vs number of conveyor objects, with the
# causal-graph decomposition and without it (one search over the whole task), 1-4 objects in both modes, then
# decomposed only up to 10 objects. Like the authors' run, stage 1 (DDP) only, no ADMM refinement; with the quick
# discretisation (dt 0.05, stage-1 DDP capped at 30 iterations: the paper's dt 0.01 takes hours on 2 cores) and the
# quick config's 600 s search budget, so a monolithic search that runs out of time is recorded with that status.
# The smoke version is scalability_smoke.yaml.
# python experiments/sweep.py experiments/configs/scalability.yaml --workers 2
name: scalability
scenario: generated_conveyor     # sydebo.scenes.generate_conveyor_scene(objects, seed=scene_seed, group_size)
planner: planner_quick.yaml      # relative to this file
planner_overrides:
  refine: false
out: experiments/results/scalability
group_size: 1                    # decoupled belt boxes, one per belt slot
scene_seed: 0
seed: 0
grids:
  - objects: [1, 2, 3, 4]
    decompose: [true, false]
  - objects: [5, 6, 7, 8, 9, 10]
    decompose: true
