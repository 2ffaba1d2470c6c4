# The conveyor scene's box_3 placed 30 cm across the belt: it starts beside the belt and falls to the
# floor. The executor sees it gone, searches the task again from what it sees and drops box_3's actions
# (its goal is unreachable); the other eight boxes are still sorted (docs/benchmarks.md).
#   python -m sydebo execute RUN_DIR --disturbance experiments/configs/conveyor_box_3_off_the_belt.yaml --out DIR
box_offsets:
  box_3: [0.3, 0.0, 0.0]
