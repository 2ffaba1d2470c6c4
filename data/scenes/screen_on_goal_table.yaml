# A screen on the goal table in front of the place slot (docs/collision.md, "Scenes with obstacles"). The
# tables and the robot are the clutter scene's; the screen, 2 cm thick and 36.4 cm high, stands on table_1's
# top at x = 0.33 m: the held box's straight transfer passes 3 cm into it.
name: screen_on_goal_table
description: one red box on table_0 goes to the goal table table_1; a screen standing on table_1 in front of the place slot reaches into the query's straight path, so only the optimiser's collision constraint finds the way (over it).
robot: {name: iiwa, model: iiwa7, position: [-0.2, 0.0, 0.7645], yaw: 0.0, reach: 0.8}
tables:
- {name: robot_table, role: robot, centre: [0.0, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_0, role: init, centre: [0.7112, 0.0], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_1, role: goal, centre: [0.0, 0.762], size: [0.7112, 0.762], top_z: 0.736}
- {name: table_2, role: free, centre: [0.0, -0.762], size: [0.7112, 0.762], top_z: 0.736}
boxes:
- {name: box_0, colour: red, size: [0.06, 0.06, 0.17], position: [0.6, 0.2, 0.821]}
obstacles:
- {name: screen, centre: [0.33, 0.6, 0.918], size: [0.02, 0.3, 0.364]}
sorting:
  red: [table_1]
  black: []
