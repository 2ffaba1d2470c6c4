# Smoke version of the scalability sweep (tests/test_sweep.py): generated clutter scenes with 1-2 decoupled
# boxes, quick planner settings, stage 1 only (refinement is the slow part). sydebo.sweep; docs/sweeps.md.
name: scalability_smoke
scenario: generated_clutter      # sydebo.scenes.generate_clutter_scene(objects, seed=scene_seed, group_size)
planner: planner_quick.yaml      # relative to this file
planner_overrides:
  refine: false
out: runs/sweeps/scalability_smoke
group_size: 1                    # every box its own red goal (one subtask each when decomposed)
scene_seed: 0
seed: 0
grids:                           # the points: the union of each grid's Cartesian product
  - objects: [1, 2]
    decompose: true
  - objects: [1]
    decompose: false
