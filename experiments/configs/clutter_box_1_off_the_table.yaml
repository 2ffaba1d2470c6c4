# generate_clutter_scene(2, group_size=2)'s black box_1, which stands in front of the red box_0, placed
# 20 cm off the table's edge: it falls to the floor. The executor drops box_1's actions and plans the
# approach to box_0 from where the arm is (docs/benchmarks.md).
box_offsets:
  box_1: [0.0, -0.2, 0.0]
