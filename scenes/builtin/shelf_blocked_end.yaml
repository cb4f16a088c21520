format: 1
name: shelf_blocked_end
target: plant
instruction: "find the plant"
max_steps: 300
success_distance: 1.0
# A 3 m long, 0.6 m high shelf across the middle of one room (x 1.5 .. 4.5, y 2.3 .. 2.7). The
# plant (1.1 m tall) stands behind it near its east end and shows over the shelf from the start;
# the floor behind the shelf is hidden. The east end (nearer the start and the plant) is blocked
# by a clutter patch from the shelf to the east wall, so the only way round is the west end
# (geodesic 7.0 m). The success region (1 m of the plant) does not reach the south side: the
# nearest a base centre there can get is 1.18 m (1.29 m at the navigator's clearance). Failure
# before issue 14: the robot walked to the reachable point nearest the plant, south of the shelf
# by the blocked end (4.1, 1.8), 0.29 m outside the success region, and stood there until the
# timeout.
start: {xy: [4.8, 0.8], yaw_deg: 104}
floor: {min: [0.0, 0.0], max: [6.0, 5.0]}
rooms:
  - {name: living, type: living_room, min: [0.0, 0.0], max: [6.0, 5.0]}
walls:
  - {start: [0, 0], end: [6, 0]}
  - {start: [6, 0], end: [6, 5]}
  - {start: [6, 5], end: [0, 5]}
  - {start: [0, 5], end: [0, 0]}
objects:
  - {category: shelf, center: [3.0, 2.5], size: [3.0, 0.4, 0.6]}
  - {category: plant, center: [4.2, 3.25], size: [0.4, 0.4, 1.1]}
hazards:
  - {kind: clutter, center: [5.25, 2.5], size: [1.4, 0.8]}
