# Geometric query for conveyor-belt sorting (sydebo.query; docs/query.md).
# Sources: the authors' setup/conveyor_belt/{geo,traj}_setup.json (notes = ../shared/reference/
# original-implementation.md §4.3-4.5, §9), re-expressed for the TCP (wsg_tcp) as in clutter.yaml.
# The belt velocity (0.033 m/s) is part of the scene (data/scenes/conveyor.yaml). Metres, radians, seconds.
timing:
  dt: 0.005                # DDP/ADMM step on the conveyor (notes §4.3)
  velocity_margin: 1.5     # after IK, free/hold motions last >= 1.5 max_j |dq_j| / qd_max_j (rest to rest, a
                           # cubic peaks at 1.5 |dq| / T; 1 would leave no time to accelerate within the torque box)
  knots_per_segment: null
gripper:
  open_width: 0.100        # notes §4.3: open 100 mm, close 20 mm, 40 N; push width 50 mm (§4.4)
  closed_width: 0.020
  push_width: 0.050
  force: 40.0
ik:                         # of the robot's TCP frame (data/robots/iiwa7_limits.yaml)
  position_tolerance: 0.005
  rotation_tolerance: 0.05
  n_seeds: 8
  max_iterations: 100
  seed: 0
  joint_margin: 0.05       # rad inside the planning box: a pre-place at J6 = 2.094 (the URDF limit) met MuJoCo's
                           # joint-limit constraint, which saturated J6's 40 N m while the arm stood still
  step_rule: descent       # descent | projected (sydebo.kinematics.inverse_kinematics; docs/dynamics.md: projected
                           # solves more targets in fewer iterations, but changes the plans)
lift:
  height: 0.25             # move-to-object lift +0.25 z in 1 s (notes §4.3)
  duration: 1.0
belt:
  pick_reach: 0.70         # wait for a belt box until it is this close to the base axis (a top grasp and
                           # its 0.25 m lift reach about 0.72 m at belt height); the authors never waited
top_grasp:
  depth: 0.04
  approach: 0.075          # pre-grasp 0.225 - 0.15 above the grasp (notes §4.3)
  durations: [2.0, 1.0]    # move-to-object [2, 1] s
  close_duration: 0.5      # grasp 0.5 s
side_grasp:
  depth: 0.04
  approach: 0.15           # side waypoints 0.15 apart (notes §4.3)
  durations: [2.0, 1.0]
  close_duration: 0.5
bin:
  approach: 0.25           # move-to-bin: 0.25 above, then at the bin tilted 0.75 rad (notes §4.3)
  release_height: 0.15     # the authors' release TCP sat about 0.15 m above the rim
  tilt: 0.75
  wall_margin: 0.08
  surface_clearance: 0.05  # release this far beyond the belt's edge
  durations: [2.0, 1.0]
  release_duration: 0.5
  release_spacing: 0.12    # a block dropped beside the last one (not onto it), along the belt edge within reach
push:
  approach: 0.225          # pre-push 0.15 - (-0.075) above the stroke start (notes §4.3)
  standoff: 0.06           # the authors' stroke started about 6 cm behind the large box's face
  contact_height: 0.5      # push through the box's mid-height
  durations: [2.0, 1.0]    # move-to-push [2, 1] s, then the wait for the box (notes §4.4)
  stroke_duration: 1.0     # push: one 1 s stroke
throw:
  # Release: on a grid of TCP poses in the throw plane (radius 0.50-1.00 m by 0.05, height 0.0-1.0 m by 0.1,
  # elevation -1.4..1.2 rad by 0.2), launch angles 0.2-1.3 rad by 0.1, IK seeded from the old 0.80x release
  # and from box_0's lift, and swing / follow-through durations {0.2, 0.25, 0.3, 0.4, 0.5} x {0.3, 0.5} s,
  # with both paper throws (box_0, box_7): 1600 candidates under max_speed_ratio with the wind-up and
  # follow-through inside the joint box, 34 of them clear (clearance section, 2 cm) on the lift -> wind-up,
  # swing and follow-through paths, all with a swing of 0.2-0.3 s (the straight wind-up q_r - qd_r T/2 of a
  # longer swing drags the box down through the belt or its corner onto it: at 1 s every candidate failed,
  # best -3 mm). The smallest ratio clears by 32 mm only (0.87x, radius 0.9, height 0.3, elevation -0.8,
  # 1.1 rad, 0.2 s); this one clears by 63 mm (box corner over the belt at the swing's start) at 0.93x,
  # launch 2.68 m/s; a 0.2 s swing would clear by 99 mm, 0.3 s by 34 mm, 0.4 s by 1 mm. Uniform acceleration
  # over 0.25 s needs at most 0.50 of tau_max (RNEA of the arm, without the 0.1 kg block). The old release
  # (0.90, 0.20, -1.0; 1.0 rad; 0.80x; 1 s swing) put the box 198 mm under the belt top. docs/query.md.
  release: {radius: 0.80, height: 0.40, elevation: -1.0}
  launch_angle: 1.1
  max_speed_ratio: 0.95
  release_seed: [0.31, 0.74, -0.66, -0.94, 0.55, 1.02, -0.24]  # the grid's IK solution (the 0.93x branch)
  durations: [2.0, 0.25, 0.5]  # wind-up (notes §4.3: 2 s), a 0.25 s swing to the release, 0.5 s follow-through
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
