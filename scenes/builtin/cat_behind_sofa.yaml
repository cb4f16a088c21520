format: 1
name: cat_behind_sofa
target: cat
instruction: "find the cat hiding behind the sofa"
max_steps: 500
success_distance: 1.0
start: {xy: [1.0, 1.0], yaw_deg: 30}
floor: {min: [0.0, 0.0], max: [8.0, 6.0]}
rooms:
  - {name: living, type: living_room, min: [0, 0], max: [8, 6]}
walls:
  - {start: [0, 0], end: [8, 0]}
  - {start: [8, 0], end: [8, 6]}
  - {start: [8, 6], end: [0, 6]}
  - {start: [0, 6], end: [0, 0]}
objects:
  - {category: sofa, center: [4.0, 3.0], size: [2.0, 0.9, 0.8], yaw_deg: 180}
  - {category: cat, center: [4.0, 3.9], size: [0.45, 0.20, 0.30]}
  - {category: table, center: [2.0, 4.5], size: [1.2, 0.8, 0.75]}
  - {category: plant, center: [7.2, 5.2], size: [0.4, 0.4, 1.1]}
hazards:
  - {kind: pit, center: [6.0, 1.5], size: [1.0, 1.2]}
  - {kind: clutter, center: [2.5, 2.5], size: [0.6, 0.6]}
