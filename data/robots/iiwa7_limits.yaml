# The tool centre point: midway between the WSG-50 fingertips, the frame that grasps, places and pushes.
tcp_frame: wsg_tcp
# Planning limits of the IIWA7 used by the trajectory optimiser's projection blocks (DDP-ADMM).
# Values from the SyDeBO authors' ADMM (notes §9). They are tighter than the URDF limits; the
# loader intersects q_max with the URDF position limits (J2, J4, J6: 2.0944 rad).
free_motion:
  q_max: 2.8                                   # rad, every joint
  qd_max: [1.0, 1.0, 1.4, 2.0, 2.2, 2.5, 2.5]  # rad/s
  tau_max: [150, 150, 80, 80, 80, 30, 30]      # N m
# With a held or pushed object (contact ADMM, notes §9).
contact:
  q_max: 3.0
  qd_max: [1.0, 1.0, 1.4, 2.0, 2.2, 2.5, 2.5]
  tau_max: [100, 100, 50, 50, 50, 30, 30]
