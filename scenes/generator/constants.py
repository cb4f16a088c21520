"""Constants of the procedural generator: structure, furniture and visibility."""

from scenes.grid import ground_truth_radius

# ---- structure ------------------------------------------------------------------------------
WALL_THICKNESS = 0.1  # m (SCENARIO_FORMAT.md default)
WALL_HEIGHT = 2.5  # m
MIN_ROOM_SIDE = 2.6  # m, wall centre line to wall centre line
DOOR_CLEAR_WIDTH = (1.0, 1.2)  # m between the wall faces of a door gap
DOOR_JAMB_MIN = 0.3  # m of wall between a door opening and a corner / T-junction face
DOOR_ZONE_DEPTH = 0.9  # m on each side of a door kept free of furniture
# m, added to the ground-truth radius (scenes.grid.ground_truth_radius: the Go2 footprint's
# circumscribed radius, 0.383 m) for the generator's solvability grid, start clearance and hazard
# placement. 0: the generator accepts exactly the passages the ground truth (the metric) counts,
# i.e. those the 0.70 x 0.31 m box can use turning anywhere (>= 2 x 0.383 m); a scene whose
# success region is reachable only through a narrower gap is rejected and the seed retried.
FOOTPRINT_MARGIN = 0.0
ROBOT_RADIUS = ground_truth_radius() + FOOTPRINT_MARGIN  # m, derived: do not set by hand

# ---- furniture ------------------------------------------------------------------------------
WALL_GAP = 0.02  # m between a piece of furniture's back and the wall face
OBJECT_MARGIN = 0.03  # m, minimum gap between two footprints that do not stack
OPEN_CLEARANCE = 0.6  # m from the walls for furniture placed in the open
PLACE_TRIES = 25  # placement tries per furniture group

# ---- visibility and the occlusion families -------------------------------------------------
HIDDEN_MAX_FRACTION = 0.005  # generator's bound; the acceptance bound is 1 %, half leaves noise room
EXPOSED_MIN_FRACTION = 0.10  # visible fraction with all furniture removed (occluded, not out of view)
VIS_SAMPLES = 1500  # surface samples per visibility test
VIS_TOL = 0.02  # m, a sample is seen if the first hit is within this of it
OCC_GEODESIC_RANGE = (2.0, 6.0)  # m, start to the success region
HAZARD_CUT_RADIUS = 1.4  # m: every hazard-free shortest path passes this close to the hazard centre
START_TRIES = 40  # start poses tried per occluder set-up
START_OCCLUDER_MIN = 1.2  # m from the start to the occluder's footprint
VIEW_NEAR_DEPTH = 0.7  # m: the start view may not be mostly this close ...
VIEW_NEAR_MAX_FRACTION = 0.2  # ... at most this fraction of the start image
HAZARD_TRIES = 60
MAX_ATTEMPTS = 400
