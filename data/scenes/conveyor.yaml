# Conveyor-belt sorting: the paper's 9-block scene (Sec. V-B, Fig. 7).
# Sources (docs/symbolic.md has the details): box xy at time 0 from the authors' geo_setup (notes §4.3,
# world coordinates), belt velocity 0.033 m/s along +y and belt surface (top at z 0.746, 0.4 m wide)
# from notes §4.3/§4.6, bins at the simulation's positions (notes §4.6) under the planner's names (bin_0 is
# the one at y = +0.55, bin_3 the far one), Drake's manipulation-station bin.sdf (outer 0.49 x 0.63 x 0.21 m:
# walls at x +-0.22, y +-0.29, 0.05 thick; turned 90 degrees, so 0.63 m along world x and 0.49 m along y: the
# bins at y = 0, +-0.55 leave 6 cm between them and bin_3 (x from 1.315) clears bin_1 (x to 1.215); an earlier
# 0.56 x 0.83 made them overlap), box sizes from the URDFs (notes §6.3). The belt's x centre is not recorded; 0.6 m
# puts every block on it. World frame, metres, radians, m/s; box positions are centres at time 0.
name: conveyor
description: 9 blocks arrive on a belt; red ones go to bin_0 or the far bin_3 (throw), black ones to
  bin_1 or bin_2, the large block is pushed.
robot: {name: iiwa, model: iiwa7, position: [0.05, 0.0, 0.7645], yaw: 0.0, reach: 0.8}
belt: {name: belt, centre: [0.6, 0.0], size: [0.4, 50.0], top_z: 0.746, thickness: 0.02, velocity: [0.0, 0.033, 0.0]}
bins:
- {name: bin_0, centre: [0.9, 0.55], bottom_z: 0.5045, size: [0.49, 0.63, 0.21], yaw: 1.5707963267948966}
- {name: bin_1, centre: [0.9, 0.0], bottom_z: 0.5045, size: [0.49, 0.63, 0.21], yaw: 1.5707963267948966}
- {name: bin_2, centre: [0.9, -0.55], bottom_z: 0.5045, size: [0.49, 0.63, 0.21], yaw: 1.5707963267948966}
- {name: bin_3, centre: [1.63, 0.0], bottom_z: 0.5045, size: [0.49, 0.63, 0.21], yaw: 1.5707963267948966}
# Red blocks follow the colour rule (round robin over their bins in arrival order); the black blocks'
# bins are the authors' goal list (notes §1.3), which the round robin would not reproduce.
boxes:
- {name: box_0, colour: red, size: [0.06, 0.06, 0.17], position: [0.585, -0.5, 0.831]}
- {name: box_1, colour: black, size: [0.065, 0.055, 0.17], position: [0.655, -0.95, 0.831], target: bin_1}
- {name: box_2, colour: black, size: [0.065, 0.055, 0.17], position: [0.505, -0.95, 0.831], target: bin_1}
- {name: box_3, colour: red, size: [0.06, 0.06, 0.17], position: [0.6, -1.4, 0.831]}
- {name: box_4, colour: red, size: [0.18, 0.18, 0.2], position: [0.655, -1.6, 0.846]}
- {name: box_5, colour: black, size: [0.065, 0.055, 0.17], position: [0.52, -2.05, 0.831], target: bin_2}
- {name: box_6, colour: black, size: [0.065, 0.055, 0.17], position: [0.6, -2.68, 0.831], target: bin_2}
- {name: box_7, colour: red, size: [0.06, 0.06, 0.17], position: [0.505, -3.28, 0.831]}
- {name: box_8, colour: black, size: [0.065, 0.055, 0.17], position: [0.55, -3.9, 0.831], target: bin_1}
# colour -> bins (paper: red to Bin 1 and 4, small black to Bin 2 and 3).
sorting:
  red: [bin_3, bin_0]
  black: [bin_1, bin_2]
