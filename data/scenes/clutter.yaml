# Object sorting in clutter: the paper's 11-box scene (Sec. V-A, Fig. 5).
# Sources (docs/symbolic.md has the details): box xy and yaw from the authors' geo_setup (notes §4.2),
# which are world coordinates; tables and robot base from their simulation station (notes §7.1);
# box sizes from their URDFs (notes §6.3). World frame, metres, radians; box positions are centres.
name: clutter
description: 11 boxes on table_0; the two red ones (box_0, box_5) go to the goal table table_1, black
  boxes that are in the way go to the free table table_2.
robot: {name: iiwa, model: iiwa7, position: [-0.2, 0.0, 0.7645], yaw: 0.0, reach: 0.8}
tables:
- {name: robot_table, role: robot, centre: [0.0, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_0, role: init, centre: [0.7112, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_1, role: goal, centre: [0.0, 0.762], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_2, role: free, centre: [0.0, -0.762], size: [0.7112, 0.762], top_z: 0.736}
boxes:
- {name: box_0, colour: red, size: [0.06, 0.06, 0.17], position: [0.66, -0.098, 0.821]}
- {name: box_1, colour: black, size: [0.065, 0.055, 0.17], position: [0.53, -0.15, 0.821]}
- {name: box_2, colour: black, size: [0.065, 0.055, 0.17], position: [0.52, -0.03, 0.821]}
- {name: box_3, colour: black, size: [0.065, 0.055, 0.17], position: [0.38, -0.1, 0.821]}
- {name: box_4, colour: black, size: [0.065, 0.055, 0.17], position: [0.46, 0.25, 0.821]}
- {name: box_5, colour: red, size: [0.06, 0.06, 0.17], position: [0.60, 0.24, 0.821]}
- {name: box_6, colour: black, size: [0.065, 0.055, 0.17], position: [0.5, 0.125, 0.821]}
- {name: box_7, colour: black, size: [0.065, 0.055, 0.17], position: [0.6, 0.1, 0.821]}
- {name: box_8, colour: black, size: [0.065, 0.055, 0.17], position: [0.85, -0.12, 0.821], yaw: 0.25}
- {name: box_9, colour: black, size: [0.065, 0.055, 0.17], position: [0.72, -0.2, 0.821]}
- {name: box_10, colour: black, size: [0.065, 0.055, 0.17], position: [0.78, 0.0, 0.821], yaw: 0.5}
# colour -> destinations; black boxes have no goal of their own.
sorting:
  red: [table_1]
  black: []
