"""Scenario files (SCENARIO_FORMAT.md, version 1): typed dataclasses, loading and validation.

A scenario is the single source of truth for one episode's world: the scene, the start pose and
the goal. Loading is all-or-nothing: :func:`load_scenario` either returns a fully validated
:class:`Scenario` or raises :class:`ScenarioError` naming the file, the key path and the
offending value.

The schema is enforced twice on purpose. A structural pass walks the raw YAML against the
dataclass type hints so that errors carry a key path (``objects[2].size[1]``); then the text is
loaded with ``pydrake.common.yaml.yaml_load_typed`` (the project-wide config loader), and a
semantic pass checks categories, sizes, the start pose and the target.
"""


import dataclasses
import math
import re
import types
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from scenes import categories

FORMAT_VERSION = 1
ROOM_TYPES = ("living_room", "bedroom", "bathroom", "kitchen", "office", "dining_room",
              "hallway", "classroom", "common_room", "other")
HAZARD_KINDS = ("pit", "clutter")
CLUTTER_HEIGHT = 0.08  # metres; SCENARIO_FORMAT.md: "low debris, 0.08 m high"
# Geometry whose bottom is below this height blocks the robot (Go2 standing height ~0.40 m).
# Kept here (not in go2.yaml) because scenario validation must not depend on the robot config;
# models/go2/go2.yaml repeats the same figure as `body_height`.
BLOCKING_HEIGHT = 0.40


class ScenarioError(ValueError):
    """A scenario file was rejected. The message names file, key path and value."""

    def __init__(self, file: str, key_path: str, message: str, value=dataclasses.MISSING):
        self.file = file
        self.key_path = key_path
        self.value = value
        text = f"{file}: {key_path or '<root>'}: {message}"
        if value is not dataclasses.MISSING:
            text += f" (got {value!r})"
        super().__init__(text)


@dataclasses.dataclass(kw_only=True)
class Pose2:
    xy: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])  # metres, world frame
    yaw_deg: float = 0.0  # counter-clockwise about +z


@dataclasses.dataclass(kw_only=True)
class Rect:
    min: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    max: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])


@dataclasses.dataclass(kw_only=True)
class Room:
    name: str = ""
    type: str = "other"  # one of ROOM_TYPES
    min: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    max: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])


@dataclasses.dataclass(kw_only=True)
class Wall:
    start: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    end: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    height: float = 2.5
    thickness: float = 0.1


@dataclasses.dataclass(kw_only=True)
class Object:
    category: str = ""
    center: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])  # footprint centre
    size: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])  # [l, w, h]
    yaw_deg: float = 0.0
    z: float | None = None  # bottom height; None = stands on the floor
    mesh: str | None = None  # replaces the default primitive shape (path relative to the file)


@dataclasses.dataclass(kw_only=True)
class Hazard:
    kind: str = "pit"  # pit | clutter
    center: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    size: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])


@dataclasses.dataclass(kw_only=True)
class Scenario:
    format: int = FORMAT_VERSION
    name: str = ""
    target: str = ""
    instruction: str | None = None
    max_steps: int = 500  # one step = one decision = 0.5 s
    success_distance: float = 1.0  # metres from a target instance's footprint
    start: Pose2 = dataclasses.field(default_factory=Pose2)
    floor: Rect | None = None  # default: bounding box of the walls
    rooms: list[Room] = dataclasses.field(default_factory=list)
    walls: list[Wall] = dataclasses.field(default_factory=list)
    objects: list[Object] = dataclasses.field(default_factory=list)
    hazards: list[Hazard] = dataclasses.field(default_factory=list)

    # ---- derived, read-only helpers (not part of the file) ----
    @property
    def target_category(self) -> categories.Category:
        return categories.by_name(self.target)

    def floor_rect(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(min_xy, max_xy) of the floor: the `floor` key, else the walls' bounding box."""
        if self.floor is not None:
            return tuple(self.floor.min), tuple(self.floor.max)
        pts = [w.start for w in self.walls] + [w.end for w in self.walls]
        if not pts:
            pts = [o.center for o in self.objects] + [self.start.xy]
        xs = [p[0] for p in pts]
        ys = [p[1] for p in pts]
        return (min(xs), min(ys)), (max(xs), max(ys))

    def target_objects(self) -> list[Object]:
        cat = self.target_category.name
        return [o for o in self.objects if categories.canonical_name(o.category) == cat]

    @property
    def source_path(self) -> Path | None:
        return getattr(self, "_source_path", None)

    @property
    def generator(self):
        """``scenes.generator.GeneratorInfo`` (family, seed, version, ...) of a generated scene,
        None for one loaded from a file (not part of the file; lost by copies)."""
        return getattr(self, "_generator", None)


# --------------------------------------------------------------------------------------------
# Structural pass: raw YAML vs. dataclass type hints, with key paths.

def _check_structure(file: str, value, hint, path: str):
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None:
            if type(None) in args:
                return
            raise ScenarioError(file, path, "must not be null", value)
        return _check_structure(file, value, non_none[0], path)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ScenarioError(file, path, f"expected a mapping ({hint.__name__})", value)
        hints = typing.get_type_hints(hint)
        for key in value:
            if key not in hints:
                raise ScenarioError(
                    file, _join(path, str(key)),
                    f"unknown key; allowed: {', '.join(hints)}", value[key])
        for key, sub in value.items():
            _check_structure(file, sub, hints[key], _join(path, key))
        return
    if origin is list:
        if not isinstance(value, list):
            raise ScenarioError(file, path, "expected a list", value)
        for i, item in enumerate(value):
            _check_structure(file, item, args[0], f"{path}[{i}]")
        return
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(file, path, "expected a number", value)
        if not math.isfinite(float(value)):
            raise ScenarioError(file, path, "must be finite", value)
        return
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(file, path, "expected an integer", value)
        return
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(file, path, "expected a string", value)
        return
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(file, path, "expected true or false", value)
        return
    raise AssertionError(f"unsupported schema type {hint}")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


# --------------------------------------------------------------------------------------------
# Semantic pass.

def _check_len(file, path, seq, n):
    if len(seq) != n:
        raise ScenarioError(file, path, f"expected {n} numbers", seq)


def _check_positive(file, path, x):
    if not x > 0:
        raise ScenarioError(file, path, "must be > 0", x)


def footprint_contains(center, size_xy, yaw_deg, p, margin: float = 0.0) -> bool:
    """True if point p lies inside the rotated rectangle (grown by margin)."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    dx, dy = p[0] - center[0], p[1] - center[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return abs(lx) <= size_xy[0] / 2 + margin and abs(ly) <= size_xy[1] / 2 + margin


def wall_contains(wall: Wall, p, margin: float = 0.0) -> bool:
    (x0, y0), (x1, y1) = wall.start, wall.end
    length = math.hypot(x1 - x0, y1 - y0)
    yaw = math.degrees(math.atan2(y1 - y0, x1 - x0))
    center = ((x0 + x1) / 2, (y0 + y1) / 2)
    return footprint_contains(center, (length + wall.thickness, wall.thickness), yaw, p, margin)


def _validate(sc: Scenario, file: str) -> None:
    if sc.format != FORMAT_VERSION:
        raise ScenarioError(file, "format", f"unsupported format (this reader knows {FORMAT_VERSION})",
                            sc.format)
    if not re.fullmatch(r"[a-z0-9_]+", sc.name or ""):
        raise ScenarioError(file, "name", "required, must match [a-z0-9_]+", sc.name)
    if not sc.target:
        raise ScenarioError(file, "target", "required")
    target = categories.canonical_name(sc.target)
    if target is None:
        raise ScenarioError(file, "target", f"unknown category; known: {', '.join(categories.names())}",
                            sc.target)
    if sc.max_steps <= 0:
        raise ScenarioError(file, "max_steps", "must be > 0", sc.max_steps)
    _check_positive(file, "success_distance", sc.success_distance)
    _check_len(file, "start.xy", sc.start.xy, 2)
    if sc.floor is not None:
        _check_len(file, "floor.min", sc.floor.min, 2)
        _check_len(file, "floor.max", sc.floor.max, 2)
        for i in range(2):
            if not sc.floor.max[i] > sc.floor.min[i]:
                raise ScenarioError(file, f"floor.max[{i}]", "must be > floor.min", sc.floor.max[i])
    for i, r in enumerate(sc.rooms):
        p = f"rooms[{i}]"
        _check_len(file, f"{p}.min", r.min, 2)
        _check_len(file, f"{p}.max", r.max, 2)
        if r.type not in ROOM_TYPES:
            raise ScenarioError(file, f"{p}.type", f"unknown room type; known: {', '.join(ROOM_TYPES)}",
                                r.type)
        for k in range(2):
            if not r.max[k] > r.min[k]:
                raise ScenarioError(file, f"{p}.max[{k}]", "must be > min (size must be > 0)", r.max[k])
    for i, w in enumerate(sc.walls):
        p = f"walls[{i}]"
        _check_len(file, f"{p}.start", w.start, 2)
        _check_len(file, f"{p}.end", w.end, 2)
        if math.hypot(w.end[0] - w.start[0], w.end[1] - w.start[1]) <= 0:
            raise ScenarioError(file, f"{p}.end", "wall has zero length", w.end)
        _check_positive(file, f"{p}.height", w.height)
        _check_positive(file, f"{p}.thickness", w.thickness)
    base = Path(file).parent
    for i, o in enumerate(sc.objects):
        p = f"objects[{i}]"
        cat = categories.canonical_name(o.category)
        if cat is None:
            raise ScenarioError(file, f"{p}.category",
                                f"unknown category; known: {', '.join(categories.names())}", o.category)
        if categories.by_name(cat).kind != "object":
            raise ScenarioError(file, f"{p}.category",
                                "not an object category (structure/hazard go in walls/hazards)", o.category)
        _check_len(file, f"{p}.center", o.center, 2)
        _check_len(file, f"{p}.size", o.size, 3)
        for k in range(3):
            _check_positive(file, f"{p}.size[{k}]", o.size[k])
        if o.z is not None and o.z < 0:
            raise ScenarioError(file, f"{p}.z", "bottom height must be >= 0", o.z)
        if o.mesh is not None and not (base / o.mesh).is_file():
            raise ScenarioError(file, f"{p}.mesh", "mesh file not found", o.mesh)
    for i, h in enumerate(sc.hazards):
        p = f"hazards[{i}]"
        if h.kind not in HAZARD_KINDS:
            raise ScenarioError(file, f"{p}.kind", f"unknown hazard kind; known: {', '.join(HAZARD_KINDS)}",
                                h.kind)
        _check_len(file, f"{p}.center", h.center, 2)
        _check_len(file, f"{p}.size", h.size, 2)
        for k in range(2):
            _check_positive(file, f"{p}.size[{k}]", h.size[k])
    if not sc.target_objects():
        raise ScenarioError(file, "target", "target category is absent from the scene's objects", sc.target)
    # The start pose must be on the floor and in free space.
    xy = sc.start.xy
    (fx0, fy0), (fx1, fy1) = sc.floor_rect()
    if not (fx0 <= xy[0] <= fx1 and fy0 <= xy[1] <= fy1):
        raise ScenarioError(file, "start.xy", "start is outside the floor", xy)
    for i, w in enumerate(sc.walls):
        if wall_contains(w, xy):
            raise ScenarioError(file, "start.xy", f"start is inside walls[{i}]", xy)
    for i, o in enumerate(sc.objects):
        bottom = o.z or 0.0
        if bottom < BLOCKING_HEIGHT and footprint_contains(o.center, o.size[:2], o.yaw_deg, xy):
            raise ScenarioError(file, "start.xy", f"start is inside objects[{i}] ({o.category})", xy)
    for i, h in enumerate(sc.hazards):
        if footprint_contains(h.center, h.size, 0.0, xy):
            raise ScenarioError(file, "start.xy", f"start is inside hazards[{i}] (a {h.kind})", xy)


# --------------------------------------------------------------------------------------------
# Public API.

def parse_scenario(text: str, file: str = "<string>") -> Scenario:
    """Parses and validates scenario YAML text. Raises ScenarioError."""
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ScenarioError(file, "", f"not valid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ScenarioError(file, "", "a scenario must be a YAML mapping", raw)
    _check_structure(file, raw, Scenario, "")
    try:
        sc = yaml_load_typed(schema=Scenario, data=text)
    except Exception as e:  # noqa: BLE001 - the structural pass should have caught it
        raise ScenarioError(file, "", f"rejected by yaml_load_typed: {e}") from None
    _validate(sc, file)
    if file != "<string>":
        object.__setattr__(sc, "_source_path", Path(file).resolve())
    return sc


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(str(path), "", f"cannot read file: {e.strerror}") from None
    return parse_scenario(text, str(path))


def dump_scenario(sc: Scenario) -> str:
    return yaml_dump_typed(sc)


def save_scenario(sc: Scenario, path: str | Path) -> None:
    """Writes the scenario; validates first so that nothing invalid is ever written."""
    text = dump_scenario(sc)
    parse_scenario(text, str(path))
    Path(path).write_text(text)
