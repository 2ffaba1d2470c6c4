# Geometric query for object sorting in clutter (sydebo.query; docs/query.md).
# Sources: the authors' setup/object_sorting/{geo,traj}_setup.json (notes = ../shared/reference/
# original-implementation.md §4.1-4.2, §9). Their offsets were componentwise (xyz; rpy) additions for the
# flange, with the robot-base shift folded in; here they are re-expressed for the TCP (wsg_tcp, centre
# between the fingertips) relative to the box, as frame compositions. Metres, radians, seconds.
timing:
  dt: 0.01                 # DDP/ADMM step in sorting (notes §4.2)
  velocity_margin: 1.5     # after IK, free/hold motions last >= 1.5 max_j |dq_j| / qd_max_j (rest to rest, a
                           # cubic peaks at 1.5 |dq| / T; 1 would leave no time to accelerate within the torque box)
  knots_per_segment: null  # null: N = duration / dt; an integer fixes N for every motion segment
gripper:
  open_width: 0.100        # notes §4.2: open 100 mm
  closed_width: 0.020      # close command 20 mm (the Python setups)
  push_width: 0.050        # unused in sorting
  force: 80.0              # N (notes §4.2)
ik:                         # of the robot's TCP frame (data/robots/iiwa7_limits.yaml)
  position_tolerance: 0.005  # notes §3.8 / §9: 5 mm, 0.05 rad
  rotation_tolerance: 0.05
  n_seeds: 8
  max_iterations: 100
  seed: 0
  joint_margin: 0.05       # rad inside the planning box: a pre-place at J6 = 2.094 (the URDF limit) met MuJoCo's
                           # joint-limit constraint, which saturated J6's 40 N m while the arm stood still
  step_rule: descent       # descent | projected (sydebo.kinematics.inverse_kinematics; docs/dynamics.md: projected
                           # solves more targets in fewer iterations, but changes the plans)
lift:
  height: 0.25             # HEAD traj_setup: lift +0.25 z in 0.75 s (notes §4.2)
  duration: 0.75
top_grasp:
  depth: 0.04              # TCP 4 cm below the box top (the authors' flange 0.175 above the box reference)
  approach: 0.125          # pre-grasp 0.3 - 0.175 above the grasp (notes §4.2)
  durations: [2.5, 0.75]   # move-* horizons [2.5, 0.75] s
  close_duration: 1.0      # grasp held for 1 s
side_grasp:
  depth: 0.04
  approach: 0.14           # side approach from 0.10 before to 0.04 past its pose (notes §4.2)
  durations: [2.5, 0.75]
  close_duration: 1.0
table:
  approach: 0.25           # pre-place above the place pose; the authors had 0.15 (0.40 - 0.25, notes §4.2), which
                           # carries the box through a 0.17 m box already on the table (box_5 hit box_0 in MuJoCo)
  clearance: 0.005
  durations: [2.5, 0.75]
  release_duration: 1.0
  slot_pitch: 0.15         # the authors' slot offsets are 0.15 m apart (notes §4.2)
  slot_edge_margin: 0.06
  slot_reach_top: [0.45, 0.75]   # slot distance from the base axis, by grasp (IK-feasible bands of the IIWA7)
  slot_reach_side: [0.68, 0.80]  # a level gripper pointing outward needs the slot farther out
transit:
  rise: 0.25               # the pre-pose raised by the lift height: turn and travel up there, then lower onto it
  min_turn: 0.5            # rad: a move whose approach axis turns more (top <-> side/level gripper) gets one; in
                           # clutter, the direct top-to-side move dipped the fingers onto table_0 (issue 7)
  descent_duration: 0.75   # s, the straight descent from the transit to the pre-pose (the transit gets the
                           # move's configured duration)
  min_distance: null       # m: no transit for distance alone (the clearance check adds one where needed)
clearance:
  margin: 0.02             # every gripper-hull / held-box corner 2 cm above the tables, belt, bin rims, box tops
  samples: 25              # points along each transfer move's straight joint-space path
  gripper_min: [-0.20, -0.073, -0.0375]  # hull of the WSG-50 (fingers, base) and the wrist flange in the TCP
  gripper_max: [0.0035, 0.073, 0.0375]   # frame (x approach, y closing), from data/robots/iiwa7.urdf
