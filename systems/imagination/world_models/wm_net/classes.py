"""The learned model's compact class set and its input encoding (pure functions on arrays).

Classes (per 0.1 m cell of a top-down map): void (outside the home), floor (free floor), wall
(walls and doors), furniture (every non-goal object), hazard (pit / clutter), then one class per
goal category of scenes/categories.yaml (the navigation targets), so the target's probability can
be read per cell.  Input channels are built from the navigator's own observed map
(base.ObservedMap) only.
"""

import numpy as np

from scenes import categories

VOID, FLOOR, WALL, FURNITURE, HAZARD = 0, 1, 2, 3, 4
BASE_NAMES = ("void", "floor", "wall", "furniture", "hazard")
GOAL_NAMES = tuple(categories.goal_names())
CLASS_NAMES = BASE_NAMES + GOAL_NAMES
NUM_CLASSES = len(CLASS_NAMES)
FIRST_GOAL = len(BASE_NAMES)
OCCUPIED_CLASSES = tuple(c for c in range(NUM_CLASSES) if c not in (VOID, FLOOR, HAZARD))
HEIGHT_SCALE = 2.0  # m, heights are fed and predicted as height / HEIGHT_SCALE (clipped to [0, 1.25])

# Input channels: known, free, occupied, hazard, height, then one-hot of the observed class
# for wall, furniture and each goal class (class ids WALL.. except HAZARD).
OBS_CLASS_CHANNELS = (WALL, FURNITURE) + tuple(range(FIRST_GOAL, NUM_CLASSES))
NUM_INPUT_CHANNELS = 5 + len(OBS_CLASS_CHANNELS)


def _category_table() -> np.ndarray:
    """Lookup table category id -> class id (ids up to 255)."""
    lut = np.full(256, FURNITURE, np.int64)
    for c in categories.all_categories():
        if c.id == 0:
            lut[c.id] = VOID
        elif c.name == "floor":
            lut[c.id] = FLOOR
        elif c.kind == "structure":
            lut[c.id] = WALL
        elif c.kind == "hazard":
            lut[c.id] = HAZARD
        elif c.goal:
            lut[c.id] = FIRST_GOAL + GOAL_NAMES.index(c.name)
    return lut


CATEGORY_TO_CLASS = _category_table()


def class_of_category(cat_ids) -> np.ndarray:
    """Class id per category id (0 / unknown -> void; ids outside the table -> furniture)."""
    a = np.asarray(cat_ids, np.int64)
    return np.where((a >= 0) & (a < 256), CATEGORY_TO_CLASS[np.clip(a, 0, 255)], FURNITURE)


def category_of_class(cls) -> np.ndarray:
    """The category id an imagined primitive of each class is labelled with: floor 31, wall 30,
    goal classes their category, furniture and hazard 0 (unknown: the class set does not say
    which piece of furniture it is), void 0."""
    table = np.zeros(NUM_CLASSES, np.int32)
    table[FLOOR] = categories.by_name("floor").id
    table[WALL] = categories.by_name("wall").id
    for k, name in enumerate(GOAL_NAMES):
        table[FIRST_GOAL + k] = categories.by_name(name).id
    return table[np.asarray(cls, np.int64)]


CLASS_TO_CATEGORY = category_of_class(np.arange(NUM_CLASSES))  # (NUM_CLASSES,) label of an imagined primitive per class


def encode_input(known, free, occupied, hazard, obs_class, height) -> np.ndarray:
    """(NUM_INPUT_CHANNELS, H, W) float32 network input from the observed map's arrays.

    obs_class: int class id of the observed category per cell (VOID = none); height in metres."""
    known = np.asarray(known, bool)
    out = np.zeros((NUM_INPUT_CHANNELS,) + known.shape, np.float32)
    out[0] = known
    out[1] = np.asarray(free, bool) & known
    out[2] = np.asarray(occupied, bool) & known
    out[3] = np.asarray(hazard, bool) & known
    out[4] = np.clip(np.asarray(height, np.float32) / HEIGHT_SCALE, 0, 1.25) * known
    oc = np.asarray(obs_class, np.int64)
    for k, c in enumerate(OBS_CLASS_CHANNELS):
        out[5 + k] = (oc == c) & known
    return out
