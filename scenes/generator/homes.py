"""Family: homes (issue 15): hint-free multi-room ObjectNav episodes.

A home of 3-6 typed rooms (BSP layout of :func:`layouts.make_layout`, one door of 1.0-1.2 m clear
width in every split wall), furnished by the room recipes plus free-standing occluders (sofa,
desk, shelf, cabinet, divider as the room type allows), a single target instance placed by the
room-type recipe that provides it (toilet in the bathroom, bed in a bedroom, ...) or, for a small
target with probability :data:`BEHIND_P`, in one of the occlusion family's occluder set-ups of
that room that no doorway of the room sees. A seeded coin decides whether the target is hidden from
the start camera (:data:`HIDDEN_P`) or in view; the start (uniform yaw) is drawn until it agrees.
The instruction names the target only ("find a chair").
"""

from __future__ import annotations

import numpy as np

from scenes import categories
from scenes.generator.checks import (FOOTPRINT_UNREACHABLE, camera_pose, ground_truth, in_doorway, reject,
                                     rooms_reachable, scenario, seen, start_clear, view_open)
from scenes.generator.constants import HIDDEN_MAX_FRACTION, ROBOT_RADIUS, START_TRIES, VIS_SAMPLES, VIS_TOL
from scenes.generator.furnish import Furniture, furnish_room
from scenes.generator.geometry2d import aabb, q, rect_pts
from scenes.generator.layouts import Layout, make_layout
from scenes.generator.occlusion import (_OCCLUDER_ROOMS, _OCCLUDERS_FOR, _SETUPS_FOR, _place_setup,
                                        _sample_triangles)
from scenes.generator.recipes import GROUP_MAIN, GROUPS, RECIPES, TARGET_GROUPS, Group, Part, cat, say, sample_size
from scenes.grid import build_nav_grid
from scenes.ground_truth import GroundTruth
from scenes.mesh import SceneRaycaster, scenario_mesh
from scenes.scenario import Pose2, Room, Scenario

ROOMS = (3, 6)  # rooms per home, inclusive
AREA = (50.0, 120.0)  # m², the whole floor (rooms tile it)
ROOM_AREA = (12.0, 24.0)  # m², range of the mean room area drawn for a home
SIDE = (5.0, 14.0)  # m, outer sides
OPEN_OCCLUDERS = (2, 4)  # free-standing occluders tried per room (besides the wall furniture), inclusive
OPEN_TRIES = 60  # placement tries per free-standing occluder
OCCLUDER_WALL_CLEARANCE = 0.8  # m from the walls: the robot (2 x 0.383 m) passes behind
OCCLUDER_SPACING = 0.8  # m from every other footprint, for the same reason
# Probability that a small target (cat, backpack, trash can, chair, plant, tv) stands in one of the
# occlusion family's occluder set-ups (behind a free-standing sofa, in a divider's nook, ...) that
# no doorway of its room sees; if SETUP_TRIES set-ups all fail, it is placed by the recipe.
BEHIND_P = 0.9
SETUP_TRIES = 8  # set-ups drawn per home to find one hidden from the doors
DOOR_VIEW_DEPTH = 0.3  # m: the door viewpoint is a robot this far inside the room, facing in
HIDDEN_P = 0.9  # probability that the target is hidden from the start camera
VISIBLE_MIN_FRACTION = 0.05  # "in view": at least this fraction of the target's surface samples seen
# m, start to the success region, for a target hidden from the start camera: long enough that the
# search, not the walk, decides the episode (calibration, BUILD_NOTES "The homes family").
GEODESIC_RANGE = (10.0, 25.0)
# m, the same for a target in view of the start camera: a target seen 10 m away through two
# doorways is rare (uniform yaw), so in-view episodes keep the short range.
GEODESIC_RANGE_IN_VIEW = (3.0, 25.0)
MAX_STEPS = 500
# m beyond ROBOT_RADIUS at which the start must also reach the success region: a gap the 5 cm
# ground-truth grid passes at 2 x 0.383 m may have a free band narrower than the 2 cm lattice of the
# independent check (scripts/check_scenes.py footprint_path), which then finds no path.
PATH_MARGIN = 0.03

# Room type -> the occluder kinds that plausibly stand free in it (occlusion's table, inverted).
_OPEN_KINDS = {t: tuple(k for k, rooms in _OCCLUDER_ROOMS.items() if t in rooms) for t in RECIPES}


def article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def homes_instruction(target: str) -> str:
    """The instruction names the target only, as HM3D ObjectNav: no room, no landmark."""
    t = say(target)
    return f"find {article(t)} {t}"


def _area(r: Room) -> float:
    return (r.max[0] - r.min[0]) * (r.max[1] - r.min[1])


def _add_open_occluders(rng, furn: Furniture, room: Room, target: str) -> None:
    kinds = [k for k in _OPEN_KINDS[room.type] if cat(k) != target]
    if not kinds:
        return
    lo, hi = OPEN_OCCLUDERS
    n = int(rng.integers(lo, hi + 1)) if _area(room) >= 10.0 else int(rng.integers(0, 2))
    for _ in range(n):
        kind = str(rng.choice(kinds))
        part = Part(kind, sample_size(rng, kind), 0.0, 0.0, 90.0, role="occluder")
        group = Group([part], "open", free_yaw=kind == "divider", clearance=OCCLUDER_WALL_CLEARANCE)
        furn.place_open(rng, group, room, tries=OPEN_TRIES, margin=OCCLUDER_SPACING)


def _target_view(sc: Scenario, t_idx: int) -> tuple[SceneRaycaster, np.ndarray]:
    """The scene's ray caster and VIS_SAMPLES surface samples of object ``t_idx`` (fixed seed)."""
    mesh = scenario_mesh(sc)
    return SceneRaycaster(mesh), _sample_triangles(mesh, mesh.instance_ids == t_idx, VIS_SAMPLES,
                                                   np.random.default_rng(0))


def _hidden_from_doors(rc: SceneRaycaster, layout: Layout, room: Room, t_pts: np.ndarray, t_idx: int) -> bool:
    """From no doorway of the room is the target in sight, whichever way the robot looks: the
    camera of a robot DOOR_VIEW_DEPTH inside each door, facing in, sees at most HIDDEN_MAX_FRACTION
    of the target's surface samples (line of sight only, no frustum)."""
    for x, y, _, axis in layout.doors:
        k = 0 if axis == "x" else 1  # the door lies on the line {p[k] = const}
        along = (y, room.min[1], room.max[1]) if k == 0 else (x, room.min[0], room.max[0])
        if not along[1] < along[0] < along[2] or (x, y)[k] not in (room.min[k], room.max[k]):
            continue  # not a door of this room
        inward = 1.0 if (x, y)[k] == room.min[k] else -1.0
        xy = [x + inward * DOOR_VIEW_DEPTH * (k == 0), y + inward * DOOR_VIEW_DEPTH * (k == 1)]
        o = camera_pose(Pose2(xy=xy, yaw_deg=(0.0 if k == 0 else 90.0) + (0.0 if inward > 0 else 180.0)))[:3, 3]
        d = t_pts - o
        dist = np.linalg.norm(d, axis=1)
        hits = rc.cast(np.broadcast_to(o, d.shape), d / dist[:, None])
        if ((hits.t_hit >= dist - VIS_TOL) & (hits.instance_id == t_idx)).mean() > HIDDEN_MAX_FRACTION:
            return False
    return True


def _behind_setup(rng, name: str, layout: Layout, room: Room, target: str,
                  occs: list[str]) -> tuple[Furniture, str] | None:
    """(A Furniture holding only an occluder set-up with the target that no doorway of ``room``
    sees, the occluder kind): checked with the walls and the set-up alone (furniture added later
    only hides more); None if SETUP_TRIES set-ups all fail."""
    for _ in range(SETUP_TRIES):
        furn = Furniture(layout)
        occ = str(rng.choice(occs))
        setup = _place_setup(rng, furn, room, target, occ, str(rng.choice(_SETUPS_FOR[occ])))
        if setup is None:
            continue
        rc, pts = _target_view(scenario(name, target, layout, furn.objects), setup.target)
        if _hidden_from_doors(rc, layout, room, pts, setup.target):
            return furn, occ
    return None


def _choose_start(rng, gt: GroundTruth, wide: GroundTruth, furn: Furniture, layout: Layout, rc: SceneRaycaster,
                  t_pts: np.ndarray, t_idx: int, want_hidden: bool) -> Pose2 | None:
    """A start on the footprint grid (and on ``wide``, the grid at ROBOT_RADIUS + PATH_MARGIN,
    connected to the success region there too), GEODESIC_RANGE from the success region, yaw
    uniform in [0, 360), with the target hidden from (``want_hidden``) or in view of the start camera."""
    lo, hi = GEODESIC_RANGE if want_hidden else GEODESIC_RANGE_IN_VIEW
    d = gt.dist_to_success
    ok = gt.grid.navigable & wide.grid.navigable & np.isfinite(wide.dist_to_success)
    cells = np.flatnonzero((ok & (d >= lo + 0.05) & (d <= hi - 0.05)).ravel())
    if len(cells) == 0:
        return None
    centers = gt.grid.spec.cell_centers().reshape(-1, 2)
    tries = START_TRIES if want_hidden else 3 * START_TRIES  # a random yaw rarely faces the target
    for cell in rng.choice(cells, size=min(tries, len(cells)), replace=False):
        xy = [q(centers[cell][0]), q(centers[cell][1])]
        yaw = q(rng.uniform(0.0, 360.0), 1.0) % 360.0
        if (not start_clear(xy, furn) or in_doorway(xy, layout) or not gt.grid.is_navigable(np.array(xy))
                or not wide.grid.is_navigable(np.array(xy))):
            continue
        if not lo <= gt.geodesic_to_success(xy) <= hi or not np.isfinite(wide.geodesic_to_success(xy)):
            continue
        start = Pose2(xy=xy, yaw_deg=yaw)
        vis = float(seen(rc, camera_pose(start), t_pts, lambda h: h.instance_id == t_idx).mean())
        if (vis > HIDDEN_MAX_FRACTION) if want_hidden else (vis < VISIBLE_MIN_FRACTION):
            continue
        if view_open(rc, start):
            return start
    return None


def seed_choices(rng) -> dict:
    """What ``generate`` draws once per seed, before the first attempt, so that rejected attempts
    do not redraw it (a redraw would favour what is easier to satisfy: a large target, a target in
    sight): the target category (uniform over the goal categories; every home has a living room,
    a bedroom and a bathroom, so each has a room for it) and the target-hidden coin (HIDDEN_P)."""
    return dict(target=str(rng.choice(categories.goal_names())), hidden=bool(rng.random() < HIDDEN_P))


def gen_homes(rng, name: str, target: str | None = None, hidden: bool | None = None) -> Scenario | None:
    """One candidate home (None: rejected, draw again) for a target category and whether it must
    be hidden from the start camera (None: drawn here as :func:`seed_choices` does)."""
    n_rooms = int(rng.integers(ROOMS[0], ROOMS[1] + 1))
    area = rng.uniform(max(AREA[0], ROOM_AREA[0] * n_rooms), min(AREA[1], ROOM_AREA[1] * n_rooms))
    layout = make_layout(rng, n_rooms, SIDE, (area / n_rooms, area / n_rooms))  # rooms summing to `area`
    if layout is None or not AREA[0] <= layout.size[0] * layout.size[1] <= AREA[1]:
        return None
    # Wall ends are rounded to the cm, so a door gap may be up to 5 mm wider than its zone: grow
    # the furniture-free zones by 1 cm so that nothing stands in the opening itself.
    layout.door_zones = [rect_pts(x0 - 0.01, y0 - 0.01, x1 + 0.01, y1 + 0.01)
                         for x0, y0, x1, y1 in map(aabb, layout.door_zones)]
    if target is None or hidden is None:
        drawn = seed_choices(rng)
        target = drawn["target"] if target is None else target
        hidden = drawn["hidden"] if hidden is None else hidden
    # The target's room: any room of a type whose recipe provides the category (TARGET_GROUPS).
    cands = [(r, grp) for t, grp in TARGET_GROUPS[target] for r in layout.rooms if r.type == t]
    if not cands:
        return None
    t_room, t_group = cands[int(rng.integers(len(cands)))]
    # The one target instance first: with probability BEHIND_P (where the room type has an
    # occluder for it) in one of the occlusion family's set-ups that no doorway of the room sees
    # (SETUP_TRIES; else, and otherwise, by its room's recipe). The category is kept out of the rest.
    occs = [o for o in _OCCLUDERS_FOR.get(target, ()) if t_room.type in _OCCLUDER_ROOMS[o]]
    behind = bool(occs) and rng.random() < BEHIND_P
    got = _behind_setup(rng, name, layout, t_room, target, occs) if behind else None
    if got is not None:
        furn, occ = got
        t_main = cat(occ)  # the room's recipe adds no second piece of the occluder's category
    else:
        t_main = GROUP_MAIN[t_group]
        furn = Furniture(layout)
        if furn.place(rng, GROUPS[t_group](rng), t_room) is None:
            return None
    for room in layout.rooms:
        skip = ({t_group} | {g for g, _ in RECIPES[room.type] if GROUP_MAIN[g] == t_main}
                if room is t_room else set())
        if not furnish_room(rng, furn, room, exclude={target}, skip_groups=skip):
            return None
        _add_open_occluders(rng, furn, room, target)
    t_idx = [k for k, o in enumerate(furn.objects) if o.category == target]
    if len(t_idx) != 1:
        return None
    sc = scenario(name, target, layout, furn.objects)
    gt = ground_truth(sc)
    if not np.isfinite(gt.dist_to_success).any() or not rooms_reachable(gt, layout.rooms):
        return reject(FOOTPRINT_UNREACHABLE)
    rc, t_pts = _target_view(sc, t_idx[0])
    wide = GroundTruth.build(sc, build_nav_grid(sc, robot_radius=ROBOT_RADIUS + PATH_MARGIN))
    start = _choose_start(rng, gt, wide, furn, layout, rc, t_pts, t_idx[0], hidden)
    if start is None:
        return None
    sc.start = start
    if not gt.solvable():
        return reject(FOOTPRINT_UNREACHABLE)
    sc.instruction = homes_instruction(target)
    sc.max_steps = MAX_STEPS
    return sc
