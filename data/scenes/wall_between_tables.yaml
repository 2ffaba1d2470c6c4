# A wall between the pick and the place table (docs/collision.md, "Scenes with obstacles"). The tables and the
# robot are the clutter scene's; the wall stands on the floor in the gap between table_0 and table_1, along
# the line from the robot's base at 38 degrees, 1.10 m high: the held box's straight transfer passes 3 cm
# into it.
name: wall_between_tables
description: one red box on table_0 goes to the goal table table_1; a wall between the two tables stands across the query's straight path, so only the optimiser's collision constraint finds the way (over it).
robot: {name: iiwa, model: iiwa7, position: [-0.2, 0.0, 0.7645], yaw: 0.0, reach: 0.8}
tables:
- {name: robot_table, role: robot, centre: [0.0, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_0, role: init, centre: [0.7112, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_1, role: goal, centre: [0.0, 0.762], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_2, role: free, centre: [0.0, -0.762], size: [0.7112, 0.762], top_z: 0.736}
boxes:
- {name: box_0, colour: red, size: [0.06, 0.06, 0.17], position: [0.6, 0.2, 0.821]}
obstacles:
- {name: wall, centre: [0.509, 0.554, 0.55], size: [0.35, 0.02, 1.10], yaw: 0.663}
sorting:
  red: [table_1]
  black: []
