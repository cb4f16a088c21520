# Category table of SCENARIO_FORMAT.md (version 1). Ids are stable: label images carry them.
# kind: object | structure | hazard | none.  goal: may be a navigation target.
# color: RGB in [0, 1] used for rendering and Meshcat (a recognisable, distinct colour per category).
categories:
  - {id: 0,  name: unknown,      kind: none,      goal: false, color: [0.50, 0.50, 0.50]}
  - {id: 1,  name: chair,        kind: object,    goal: true,  color: [0.85, 0.33, 0.10]}
  - {id: 2,  name: bed,          kind: object,    goal: true,  color: [0.30, 0.45, 0.85]}
  - {id: 3,  name: plant,        kind: object,    goal: true,  color: [0.15, 0.65, 0.20]}
  - {id: 4,  name: toilet,       kind: object,    goal: true,  color: [0.95, 0.95, 0.95]}
  - {id: 5,  name: tv_monitor,   kind: object,    goal: true,  color: [0.10, 0.10, 0.12]}
  - {id: 6,  name: sofa,         kind: object,    goal: true,  color: [0.55, 0.25, 0.45]}
  - {id: 7,  name: cat,          kind: object,    goal: true,  color: [0.95, 0.60, 0.15]}
  - {id: 8,  name: trash_can,    kind: object,    goal: true,  color: [0.35, 0.40, 0.35]}
  - {id: 9,  name: table,        kind: object,    goal: false, color: [0.60, 0.42, 0.25]}
  - {id: 10, name: desk,         kind: object,    goal: false, color: [0.50, 0.35, 0.20]}
  - {id: 11, name: cabinet,      kind: object,    goal: false, color: [0.70, 0.60, 0.45]}
  - {id: 12, name: shelf,        kind: object,    goal: false, color: [0.45, 0.30, 0.15]}
  - {id: 13, name: divider,      kind: object,    goal: false, color: [0.75, 0.75, 0.65]}
  - {id: 14, name: wardrobe,     kind: object,    goal: false, color: [0.40, 0.28, 0.18]}
  - {id: 15, name: sink,         kind: object,    goal: false, color: [0.80, 0.85, 0.90]}
  - {id: 16, name: counter,      kind: object,    goal: false, color: [0.65, 0.65, 0.60]}
  - {id: 17, name: nightstand,   kind: object,    goal: false, color: [0.55, 0.40, 0.30]}
  - {id: 18, name: refrigerator, kind: object,    goal: false, color: [0.88, 0.88, 0.92]}
  - {id: 19, name: bathtub,      kind: object,    goal: false, color: [0.92, 0.92, 0.98]}
  - {id: 20, name: backpack,     kind: object,    goal: true,  color: [0.80, 0.10, 0.15]}
  - {id: 30, name: wall,         kind: structure, goal: false, color: [0.90, 0.88, 0.82]}
  - {id: 31, name: floor,        kind: structure, goal: false, color: [0.62, 0.58, 0.52]}
  - {id: 32, name: door,         kind: structure, goal: false, color: [0.55, 0.45, 0.35]}
  - {id: 40, name: pit,          kind: hazard,    goal: false, color: [0.05, 0.05, 0.05]}
  - {id: 41, name: clutter,      kind: hazard,    goal: false, color: [0.90, 0.80, 0.10]}
synonyms:
  couch: sofa
  tv: tv_monitor
  television: tv_monitor
  monitor: tv_monitor
  potted plant: plant
  trash: trash_can
  bin: trash_can
  garbage can: trash_can
  fridge: refrigerator
