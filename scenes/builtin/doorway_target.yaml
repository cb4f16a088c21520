format: 1
name: doorway_target
target: cat
instruction: "find the cat in the next room"
max_steps: 300
success_distance: 1.0
# Room A (x < 3) and room B (x > 3) share one doorway: the wall segments end at y = 1.5 and 2.6,
# so the opening between the wall faces is 1.0 m (the Go2's planner needs ~0.9 m). The cat stands
# in room B behind the wall north of the doorway, 3.5 m from the start (geodesic 2.6 m to the
# success region). The start camera sees it through the doorway at a steep angle, but the floor
# around it is hidden behind that wall and the sliver of room B floor seen through the doorway is
# too narrow to stand on, so no path through observed free space reaches the cat: the navigator
# must walk into the doorway (through unknown space) to find one. The success region (1 m of the
# cat) stays in room B: the nearest a base centre in room A can get is 1.0 m touching the wall
# (1.27 m on the ground-truth grid). Failure before issue 14: the robot walked to the room A wall
# point nearest the cat (2.4, 3.5), 1.37 m from it, and stood there, beside the doorway, until
# the timeout.
start: {xy: [2.45, 0.5], yaw_deg: 66}
floor: {min: [0.0, 0.0], max: [6.0, 4.2]}
rooms:
  - {name: room_a, type: living_room, min: [0.0, 0.0], max: [3.0, 4.2]}
  - {name: room_b, type: bedroom, min: [3.0, 0.0], max: [6.0, 4.2]}
walls:
  - {start: [0, 0], end: [6, 0]}
  - {start: [6, 0], end: [6, 4.2]}
  - {start: [6, 4.2], end: [0, 4.2]}
  - {start: [0, 4.2], end: [0, 0]}
  - {start: [3.0, 0.0], end: [3.0, 1.5]}
  - {start: [3.0, 2.6], end: [3.0, 4.2]}
objects:
  - {category: cat, center: [3.9, 3.7], size: [0.45, 0.20, 0.30], yaw_deg: 90}
  - {category: table, center: [1.0, 3.4], size: [1.0, 0.7, 0.75]}
  - {category: bed, center: [5.0, 1.1], size: [1.9, 1.4, 0.5]}
