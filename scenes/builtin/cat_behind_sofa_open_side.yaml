format: 1
name: cat_behind_sofa_open_side
target: cat
instruction: "find the cat"
start: {xy: [1.2, 2.0], yaw_deg: 0}
walls:
  - {start: [0, 0], end: [8, 0]}
  - {start: [8, 0], end: [8, 6]}
  - {start: [8, 6], end: [0, 6]}
  - {start: [0, 6], end: [0, 0]}
objects:
  - {category: sofa, center: [4.0, 2.0], size: [2.4, 0.9, 0.9], yaw_deg: 90}
  - {category: shelf, center: [4.0, 0.45], size: [1.6, 0.4, 1.8], yaw_deg: 90}
  - {category: cat, center: [4.9, 2.2], size: [0.45, 0.2, 0.3], yaw_deg: 90}
  - {category: table, center: [1.5, 5.0], size: [1.2, 0.8, 0.75]}
  - {category: plant, center: [7.5, 5.5], size: [0.4, 0.4, 1.1]}
