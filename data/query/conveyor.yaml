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
ik:
  frame: wsg_tcp
  position_tolerance: 0.005
  rotation_tolerance: 0.05
  n_seeds: 8
  max_iterations: 100
  seed: 0
  joint_margin: 0.05       # rad inside the planning box: a pre-place at J6 = 2.094 (the URDF limit) met MuJoCo's
                           # joint-limit constraint, which saturated J6's 40 N m while the arm stood still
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
push:
  approach: 0.225          # pre-push 0.15 - (-0.075) above the stroke start (notes §4.3)
  standoff: 0.06           # the authors' stroke started about 6 cm behind the large box's face
  contact_height: 0.5      # push through the box's mid-height
  durations: [2.0, 1.0]    # move-to-push [2, 1] s, then the wait for the box (notes §4.4)
  stroke_duration: 1.0     # push: one 1 s stroke
throw:
  # Release: on a grid of TCP poses in the throw plane (radius 0.35-0.95 m, height 0.1-1.1 m, elevation
  # -1.2..1.2 rad) and launch angles (0-1.3 rad), the one whose box launch velocity the joints reach with the
  # smallest largest speed relative to the planning limits: 0.80x (the authors' keyframe poses needed
  # 1.5x). Its IK starts from that solution's joint vector (other branches need up to 1.15x). Wind-up and
  # follow-through follow from it in joint space.
  release: {radius: 0.90, height: 0.20, elevation: -1.0}
  launch_angle: 1.0
  max_speed_ratio: 0.95
  release_seed: [0.18, 1.15, -0.57, -0.68, 0.65, 0.84, -0.22]  # the grid's IK solution (the 0.80x branch)
  durations: [2.0, 1.0, 1.0]  # throw [2, 1] s (notes §4.3), plus a 1 s follow-through to rest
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
