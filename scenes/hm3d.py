"""HM3D / Habitat ObjectNav episodes -> this project's scene representation (for users who hold HM3D).

HM3D is licensed and is not shipped with this project. A user who holds it points
:func:`load_hm3d_episode` at an ObjectNav episode file and at the scene folder; the result is an
:class:`Hm3dEpisode`: a validated :class:`~scenes.scenario.Scenario` (start pose, target, the
goal objects' footprints, floor extent), the HM3D semantic mesh as a
:class:`~scenes.mesh.LabelledMesh` (per-triangle category ids of this project), and a primitive list
for the Drake scene builder.

Inputs (formats as habitat-lab / habitat-sim read them)
-------------------------------------------------------
- Episode file ``*.json.gz`` (habitat-lab ``ObjectNavDatasetV1``; a plain ``*.json`` is also read):
  top level ``episodes`` (list), optional ``goals_by_category`` (dict), optional
  ``category_to_task_category_id`` / ``category_to_scene_annotation_category_id``. An episode has
  ``episode_id``, ``scene_id`` (e.g. ``hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb``),
  ``start_position`` [x, y, z], ``start_rotation`` quaternion [x, y, z, w], ``object_category``,
  ``info`` {``geodesic_distance``, ...} and ``goals`` (empty in the per-scene content files: then the
  goals are ``goals_by_category["<basename(scene_id)>_<object_category>"]``, habitat-lab's
  ``ObjectGoalNavEpisode.goals_key``). A goal has ``object_id`` (the HM3D semantic instance id),
  ``object_name``, ``position`` and ``view_points`` [{``agent_state``: {``position``,
  ``rotation``}, ``iou``}]. The split index file (``val/val.json.gz``) has no episodes; the episodes
  are in ``val/content/<scene>.json.gz``.
- Scene: the ``scene_id`` file (``<name>.basis.glb``; it must exist, but only its name is used: its
  textures are Basis-compressed and its geometry is the semantic mesh's), plus, in the same folder,
  ``<name>.semantic.glb`` and ``<name>.semantic.txt`` (HM3D-Semantics).
- ``.semantic.txt``: first line ``HM3D Semantic Annotations``; then one line per instance
  ``<id>,<RRGGBB hex>,"<free-text category>",<region id>`` (habitat-sim ``HM3DSemanticScene.cpp``).
- ``.semantic.glb``: each instance's surface carries its colour. v0.1 stores it as vertex colours
  (``COLOR_0``; habitat-sim maps ``(R << 16) | (G << 8) | B`` of each vertex through the
  ``.semantic.txt`` table, ``GenericSemanticMeshData.cpp``); v0.2 stores it in the base-colour
  texture (``has_semantic_textures``). Both are read (open3d's glTF reader): a triangle takes the
  majority colour of its three vertices, or of four texture samples inside it (nearest texel).
  Colours absent from the table give semantic id -1 and category 0 (unknown).

Frames (documented once, used everywhere here)
----------------------------------------------
- Habitat world H is Y-up: x right, y up, z backward (an agent looks along -z).
- This project's world W is Z-up (SCENARIO_FORMAT.md):
  ``x_W = x_H,  y_W = -z_H,  z_W = y_H - z_offset``
  (:func:`habitat_to_world`). ``z_offset`` is the episode's floor height so that the episode's floor
  is at z = 0 as the rest of the project assumes (``floor_to_zero=False`` keeps z_offset = 0).
- HM3D's ``.glb`` assets are stored Z-up (the MP3D convention): habitat-sim gives a ``.glb`` stage
  the orientation ``up = (0, 0, 1)``, ``front = (0, 1, 0)`` (``StageAttributesManager``) and rotates
  it so that up -> +y_H and front -> -z_H, i.e. ``H = (x_a, z_a, -y_a)``. Composed with the line
  above, an asset vertex (x_a, y_a, z_a) lands at W = (x_a, y_a, z_a - z_offset). Pass
  ``asset_up`` / ``asset_front`` if a scene dataset config says otherwise.
- Start yaw: the agent's forward -z_H rotated by ``start_rotation``, expressed in W, gives
  ``yaw = atan2(f_y, f_x)`` about +z_W (counter-clockwise from +x_W). The identity quaternion looks
  along +y_W (yaw 90 deg).

Integration point
-----------------
:func:`scenes.geometry.scene_primitives` is used by the Drake builder (``scenes.drake_scene.AddScene``),
the mesh builder (``scenes.mesh.scenario_mesh``) and the GT grid (``scenes.grid.build_nav_grid``).
An HM3D scenario's ``objects`` are only the goal footprints (for the success region), so never feed
an HM3D scenario to ``scene_primitives``. Use instead:

- Drake: ``AddScene(plant, ep.scenario, prims=ep.sim_primitives(grid))``: one visual-only OBJ mesh
  per category (see :func:`hm3d_primitives` for why they have no collision geometry) plus
  collision-only boxes over the GT grid's obstacles (:func:`hm3d_collision_primitives`), so walls
  stop the simulated base;
- ray casting / rendering / oracle: ``SceneRaycaster(ep.mesh)`` (``ep.mesh`` keeps HM3D instance ids,
  which ``build_mesh(ep.primitives)`` would not);
- ground truth: ``GroundTruth.build(ep.scenario, ep.nav_grid(robot_radius=...))`` (:func:`hm3d_nav_grid`;
  ``build_nav_grid`` would use the meshes' bounding boxes and block almost everything).

``evaluation.episode.run_episode(ep, cfg)`` does all three (:func:`evaluation.episode.sim_world`).
The colour image of an HM3D episode is the sensor's label-shaded stand-in: the ``.basis.glb``
textures (Basis Universal) are not decoded, so a colour-reading segmenter sees flat category
shades, not HM3D's photographs; the ground-truth segmenter reads the label image and is unaffected.

Errors: anything malformed (gzip, JSON, a missing or mistyped field, a missing scene file, an
unparsable ``.semantic.txt`` line, an unreadable glb) raises :class:`Hm3dError` (a ``ValueError``)
whose message names the file and the field or line.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import math
import re
import tempfile
from pathlib import Path

import numpy as np
from scipy import ndimage

from scenes import categories
from scenes.geometry import Primitive, obj_text, pose_xyz_yaw
from scenes.grid import GROUND_CLEARANCE, NavGrid, ground_truth_radius, make_spec
from scenes.mesh import LabelledMesh
from scenes.scenario import (
    BLOCKING_HEIGHT,
    Object,
    Pose2,
    Rect,
    Scenario,
    ScenarioError,
    dump_scenario,
    parse_scenario,
    save_scenario,
)

HM3D_SEMANTIC_HEADER = "HM3D Semantic Annotations"
DEFAULT_SCENE_PATH_PREFIX = "data/scene_datasets/"  # habitat-lab strips it when scenes_dir is given
# habitat-sim's default orientation of a .glb stage (MP3D/HM3D convention: the asset is Z-up).
HM3D_ASSET_UP = (0.0, 0.0, 1.0)
HM3D_ASSET_FRONT = (0.0, 1.0, 0.0)

# Floor estimate near the start: floor-like triangles within this xy radius and height window.
_FLOOR_SEARCH_RADIUS = 1.5  # m
_FLOOR_SEARCH_HEIGHT = 0.3  # m
# A goal counts as on the start floor if a view point (or, without view points, the object's
# bottom) is within this height of the episode floor; others are dropped (2-D success region).
_GOAL_FLOOR_TOLERANCE = 0.5  # m
_MIN_BOX = 0.02  # m, smallest footprint box side
_FALLBACK_BOX = 0.3  # m, box around a goal position whose instance has no triangles

# HM3D's raw category names are free text (907 instances / 123 names in one v0.2 scene). Lookup
# order in :func:`hm3d_category_id`: this table on the whole name, the project's names and synonyms
# (scenes.categories) on the whole name, then both on the head noun (the last word: "office chair"
# -> chair, "tv stand" -> stand -> unknown, "kitchen cabinet" -> cabinet). ``None`` = unknown (0).
# Hazard categories are never produced: HM3D's "clutter" is small stuff on shelves, not debris.
HM3D_CATEGORY_MAP: dict[str, str | None] = {
    # goals
    "couch": "sofa", "sofa": "sofa", "sectional": "sofa", "sectional sofa": "sofa", "loveseat": "sofa",
    "love seat": "sofa", "sofa bed": "sofa", "futon": "sofa",
    "chair": "chair", "armchair": "chair", "arm chair": "chair", "sofa chair": "chair",
    "recliner": "chair", "office chair": "chair", "dining chair": "chair",
    "bed": "bed", "bunk bed": "bed", "dog bed": None, "cat bed": None, "pet bed": None,
    "flower bed": None, "bed frame": "bed",
    "plant": "plant", "potted plant": "plant", "house plant": "plant", "houseplant": "plant",
    "flower pot": "plant", "plant pot": "plant", "flowerpot": "plant",
    "toilet": "toilet", "toilet seat": "toilet", "toilet bowl": "toilet",
    "tv": "tv_monitor", "television": "tv_monitor", "tv screen": "tv_monitor",
    "monitor": "tv_monitor", "computer monitor": "tv_monitor", "tv monitor": "tv_monitor",
    "trash can": "trash_can", "trashcan": "trash_can", "trash bin": "trash_can",
    "garbage bin": "trash_can", "garbage can": "trash_can", "wastebasket": "trash_can",
    "waste basket": "trash_can", "wastebin": "trash_can", "waste bin": "trash_can",
    "dustbin": "trash_can", "recycling bin": "trash_can", "storage bin": None,
    "backpack": "backpack", "cat": "cat",
    # furniture
    "bedside table": "nightstand", "night stand": "nightstand", "nightstand": "nightstand",
    "bookshelf": "shelf", "bookcase": "shelf", "book shelf": "shelf", "shelves": "shelf",
    "shelving": "shelf", "closet": "wardrobe", "dresser": "cabinet", "chest of drawers": "cabinet",
    "drawers": "cabinet", "kitchen island": "counter", "countertop": "counter",
    "worktop": "counter", "fridge": "refrigerator", "bath": "bathtub", "tub": "bathtub",
    "bath tub": "bathtub", "washbasin": "sink", "wash basin": "sink", "partition": "divider",
    "room divider": "divider", "screen": None,
    # structure (the table has no ceiling/window category: ceiling -> wall, window stays unknown)
    "wall": "wall", "ceiling": "wall", "floor": "floor", "rug": "floor", "carpet": "floor",
    "floor mat": "floor", "mat": "floor", "door": "door", "door frame": "door",
    "doorframe": "door", "doorway": "door", "door/window frame": "door",
    # explicitly unknown although a word would match something above
    "clutter": None, "stand": None, "tv stand": None, "stairs": None, "stair": None,
    "toilet paper": None, "toilet brush": None, "unknown": None, "misc": None, "object": None,
}

_PLURALS = {"chairs": "chair", "beds": "bed", "plants": "plant", "toilets": "toilet",
            "sofas": "sofa", "couches": "couch", "tables": "table", "desks": "desk",
            "cabinets": "cabinet", "sinks": "sink", "counters": "counter", "walls": "wall",
            "doors": "door", "shelfs": "shelf", "tvs": "tv", "monitors": "monitor"}


class Hm3dError(ValueError):
    """An HM3D input was rejected. The message names the file and the field or line."""

    def __init__(self, file, where: str, message: str):
        self.file = str(file)
        self.where = where
        super().__init__(f"{file}: {where + ': ' if where else ''}{message}")


# --------------------------------------------------------------------------------------------
# Frames.

def habitat_to_world(p_H, z_offset: float = 0.0) -> np.ndarray:
    """Habitat Y-up points (..., 3) -> this project's Z-up world: (x, -z, y - z_offset)."""
    p = np.asarray(p_H, float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1] - z_offset], axis=-1)


def world_to_habitat(p_W, z_offset: float = 0.0) -> np.ndarray:
    """Inverse of :func:`habitat_to_world`."""
    p = np.asarray(p_W, float)
    return np.stack([p[..., 0], p[..., 2] + z_offset, -p[..., 1]], axis=-1)


def asset_to_habitat_rotation(up=HM3D_ASSET_UP, front=HM3D_ASSET_FRONT) -> np.ndarray:
    """Rotation R_HA taking asset coordinates to Habitat: ``up`` -> +y_H and ``front`` -> -z_H."""
    up = np.asarray(up, float)
    front = np.asarray(front, float)
    if np.linalg.norm(up) == 0 or np.linalg.norm(front) == 0 or abs(np.dot(up, front)) > 1e-6 * (
            np.linalg.norm(up) * np.linalg.norm(front)):
        raise ValueError(f"asset up {up.tolist()} and front {front.tolist()} must be non-zero and orthogonal")
    up, front = up / np.linalg.norm(up), front / np.linalg.norm(front)
    A = np.stack([front, up, np.cross(front, up)], axis=1)  # asset basis (columns)
    H = np.stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], np.cross([0.0, 0.0, -1.0], [0.0, 1.0, 0.0])], axis=1)
    return H @ A.T


def habitat_quat_to_yaw(q_xyzw) -> float:
    """Agent yaw in W (radians, CCW about +z_W from +x_W) from a Habitat quaternion [x, y, z, w]."""
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-9:
        raise ValueError(f"quaternion {list(q_xyzw)} has zero norm")
    x, y, z, w = x / n, y / n, z / n, w / n
    # Third column of R (image of +z_H); the agent's forward is minus that.
    r_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    f_W = habitat_to_world(-r_z)
    if math.hypot(f_W[0], f_W[1]) < 1e-6:
        raise ValueError(f"quaternion {list(q_xyzw)} points the agent straight up or down")
    return math.atan2(f_W[1], f_W[0])


# --------------------------------------------------------------------------------------------
# Categories.

def _norm_name(name: str) -> str:
    return re.sub(r"[\s_\-]+", " ", str(name).strip().lower().replace('"', ""))


def _lookup(key: str) -> tuple[bool, str | None]:
    if key in HM3D_CATEGORY_MAP:
        return True, HM3D_CATEGORY_MAP[key]
    canon = categories.canonical_name(key)
    if canon is not None and canon != "unknown":
        return True, canon
    return False, None


def hm3d_category_id(raw_name: str) -> int:
    """This project's category id for an HM3D raw category name (0 = unknown; never a hazard)."""
    key = _norm_name(raw_name)
    if not key:
        return categories.UNKNOWN
    found, name = _lookup(key)
    if not found:
        words = key.split(" ")
        head = _PLURALS.get(words[-1], words[-1])
        found, name = _lookup(head)
        if not found and head.endswith("s"):
            found, name = _lookup(head[:-1])
    if name is None:
        return categories.UNKNOWN
    cat = categories.by_name(name)
    return categories.UNKNOWN if cat.kind == "hazard" else cat.id


# --------------------------------------------------------------------------------------------
# File readers.

@dataclasses.dataclass(frozen=True, kw_only=True)
class Hm3dInstance:
    id: int  # HM3D semantic instance id (first column of .semantic.txt)
    color: tuple[int, int, int]  # RGB bytes
    raw_category: str  # HM3D free-text category
    region: int
    category_id: int  # this project's category id


def read_semantic_txt(path) -> dict[int, Hm3dInstance]:
    """Parses an HM3D ``.semantic.txt``; raises Hm3dError naming the file, line and field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise Hm3dError(path, "", f"cannot read semantic annotation file: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise Hm3dError(path, "", f"not UTF-8 text: {e}") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != HM3D_SEMANTIC_HEADER:
        raise Hm3dError(path, "line 1", f"expected the header {HM3D_SEMANTIC_HEADER!r}"
                        + (f" (got {lines[0][:60]!r})" if lines else " (file is empty)"))
    out: dict[int, Hm3dInstance] = {}
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        where = f"line {lineno}"
        try:
            fields = next(csv.reader([line], skipinitialspace=True))
        except csv.Error as e:
            raise Hm3dError(path, where, f"cannot split the line: {e} ({line!r})") from None
        if len(fields) != 4:
            raise Hm3dError(path, where, "expected 4 comma-separated fields "
                            f"id,RRGGBB,\"category\",region (got {len(fields)}: {line!r})")
        sid, hex_color, name, region = (f.strip() for f in fields)
        try:
            sid_i = int(sid)
        except ValueError:
            raise Hm3dError(path, f"{where}: id", f"not an integer ({sid!r})") from None
        hex_c = hex_color.lstrip("#")
        if not re.fullmatch(r"[0-9a-fA-F]{6}", hex_c):
            raise Hm3dError(path, f"{where}: color", f"expected 6 hex digits RRGGBB ({hex_color!r})")
        try:
            region_i = int(region)
        except ValueError:
            raise Hm3dError(path, f"{where}: region", f"not an integer ({region!r})") from None
        if sid_i in out:
            raise Hm3dError(path, f"{where}: id", f"duplicate instance id {sid_i}")
        v = int(hex_c, 16)
        out[sid_i] = Hm3dInstance(id=sid_i, color=((v >> 16) & 255, (v >> 8) & 255, v & 255),
                                  raw_category=name, region=region_i,
                                  category_id=hm3d_category_id(name))
    if not out:
        raise Hm3dError(path, "", "no instances after the header")
    return out


def read_semantic_glb(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reads a semantic glb (node transforms applied) with open3d.

    Returns (vertices (V, 3) float64 in the asset frame, triangles (T, 3) int64, colours (T, 3)
    uint8): vertex colours when the mesh part has no base-colour texture, else texture samples.
    """
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise Hm3dError(path, "", "semantic mesh file not found")
    model = o3d.io.read_triangle_model(str(path))
    if len(model.meshes) == 0:
        raise Hm3dError(path, "", "open3d could not read a triangle mesh from this glTF file "
                        "(not a glb, empty, or compressed with an unsupported extension)")
    verts, tris, cols = [], [], []
    offset = 0
    for k, mi in enumerate(model.meshes):
        m = mi.mesh
        v = np.asarray(m.vertices, float)
        t = np.asarray(m.triangles, np.int64)
        if len(t) == 0:
            continue
        img = None
        if 0 <= mi.material_idx < len(model.materials):
            img = model.materials[mi.material_idx].albedo_img
        uvs = np.asarray(m.triangle_uvs, float)
        if img is not None and len(uvs) == 3 * len(t):
            c = _texture_triangle_colors(np.asarray(img), uvs.reshape(-1, 3, 2))
        elif m.has_vertex_colors():
            vc = np.clip(np.round(np.asarray(m.vertex_colors) * 255.0), 0, 255).astype(np.int64)
            c = _majority_rows(vc[t])
        else:
            raise Hm3dError(path, f"mesh {k} ({mi.mesh_name})",
                            "has neither vertex colours nor a readable base-colour texture: "
                            "cannot recover semantic instance ids")
        verts.append(v)
        tris.append(t + offset)
        cols.append(c.astype(np.uint8))
        offset += len(v)
    if not tris:
        raise Hm3dError(path, "", "the file contains no triangles")
    return np.concatenate(verts), np.concatenate(tris), np.concatenate(cols)


def _codes(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.int64)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def _majority_rows(c: np.ndarray) -> np.ndarray:
    """(T, K, 3) colour samples -> (T, 3): the most frequent sample (ties: the earliest)."""
    codes = _codes(c)  # (T, K)
    counts = (codes[:, :, None] == codes[:, None, :]).sum(axis=2)
    best = np.argmax(counts, axis=1)
    return c[np.arange(len(c)), best]


def _texture_triangle_colors(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel colour at the centroid and 3 inner points of each triangle; majority vote.

    open3d gives OpenGL-style uvs (v flipped w.r.t. glTF), so the image row is (1 - v) * H.
    """
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    if img.dtype != np.uint8:
        img = np.clip(np.round(img.astype(float) * (255.0 if img.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
    h, w = img.shape[:2]
    bary = np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [0.2, 0.2, 0.6]])
    pts = np.einsum("kj,tjd->tkd", bary, uv)  # (T, 4, 2)
    u = np.mod(pts[..., 0], 1.0)
    v_gltf = np.mod(1.0 - pts[..., 1], 1.0)
    col = np.clip(np.floor(u * w).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(v_gltf * h).astype(np.int64), 0, h - 1)
    return _majority_rows(img[row, col].astype(np.int64))


def read_episode_file(path) -> dict:
    """Reads a Habitat episode file (``.json.gz``, or plain ``.json``)."""
    path = Path(path)
    if not path.is_file():
        raise Hm3dError(path, "", "episode file not found")
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise Hm3dError(path, "", f"cannot read episode file: {e.strerror}") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, gzip.BadGzipFile) as e:
            raise Hm3dError(path, "", f"corrupt gzip data: {e}") from None
    elif path.name.endswith(".gz"):
        raise Hm3dError(path, "", "not a gzip file (the name ends in .gz)")
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise Hm3dError(path, "", f"not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise Hm3dError(path, "", f"the top level must be a JSON object (got {type(data).__name__})")
    return data


# --------------------------------------------------------------------------------------------
# Field access with errors that name the field.

def _field(file, d: dict, key: str, where: str, kind, required: bool = True, default=None):
    if not isinstance(d, dict):
        raise Hm3dError(file, where, f"expected a JSON object (got {type(d).__name__})")
    path = f"{where}.{key}" if where else key
    if key not in d or d[key] is None:
        if required:
            raise Hm3dError(file, path, "missing required field")
        return default
    v = d[key]
    if kind == "vec3" or kind == "vec4":
        n = 3 if kind == "vec3" else 4
        if (not isinstance(v, (list, tuple)) or len(v) != n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
            raise Hm3dError(file, path, f"expected a list of {n} finite numbers (got {v!r})")
        return [float(x) for x in v]
    if kind is str:
        if not isinstance(v, str) or not v:
            raise Hm3dError(file, path, f"expected a non-empty string (got {v!r})")
        return v
    if kind is list:
        if not isinstance(v, list):
            raise Hm3dError(file, path, f"expected a list (got {type(v).__name__})")
        return v
    if kind is dict:
        if not isinstance(v, dict):
            raise Hm3dError(file, path, f"expected a JSON object (got {type(v).__name__})")
        return v
    return v


# --------------------------------------------------------------------------------------------
# The converted episode.

@dataclasses.dataclass(kw_only=True)
class Hm3dGoal:
    object_id: object  # as in the episode file
    semantic_id: int | None  # resolved HM3D instance (None: fallback box around `position_W`)
    object_name: str | None
    position_W: np.ndarray  # (3,)
    view_points_W: np.ndarray  # (N, 3)
    object_index: int  # index into scenario.objects


@dataclasses.dataclass(kw_only=True)
class Hm3dEpisode:
    """One HM3D ObjectNav episode converted to this project's representation (module docstring)."""

    scenario: Scenario  # objects = goal footprints only; floor = mesh xy bounds; no walls
    mesh: LabelledMesh  # W frame; instance_ids = HM3D semantic ids for objects, -1 structure/none
    primitives: list[Primitive]  # visual-only meshes for AddScene(..., prims=...)
    semantic_ids: np.ndarray  # (T,) HM3D semantic id of each triangle, -1 = colour not in the table
    instances: dict[int, Hm3dInstance]
    goals: list[Hm3dGoal]  # the goals kept (on the start floor)
    z_offset: float  # habitat y of the episode floor; z_W = y_H - z_offset
    floor_z: float  # the episode floor's height in W (0 unless floor_to_zero=False)
    episode_file: Path
    episode_index: int
    episode_id: str
    scene_path: Path
    semantic_glb: Path
    semantic_txt: Path
    object_category: str  # as in the episode file
    info: dict  # the episode's `info` (geodesic_distance, ...) plus `task_category_id` if given
    stats: dict  # colour matching etc.
    warnings: list[str]
    scenario_path: Path | None = None  # written when out_dir was given

    def nav_grid(self, **kwargs) -> NavGrid:
        """The GT navigability grid from the mesh (:func:`hm3d_nav_grid`)."""
        kwargs.setdefault("floor_z", self.floor_z)
        return hm3d_nav_grid(self.scenario, self.mesh, **kwargs)

    def habitat_to_world(self, p_H) -> np.ndarray:
        return habitat_to_world(p_H, self.z_offset)

    def sim_primitives(self, grid: NavGrid) -> list[Primitive]:
        """What the simulated station registers: the visual-only category meshes plus the
        collision-only proxies over ``grid``'s obstacles (:func:`hm3d_collision_primitives`)."""
        return list(self.primitives) + hm3d_collision_primitives(grid, floor_z=self.floor_z)


def _resolve_scene(episode_file: Path, scenes_dir, scene_id: str, where: str) -> Path:
    sid = scene_id
    rel = sid[len(DEFAULT_SCENE_PATH_PREFIX):] if sid.startswith(DEFAULT_SCENE_PATH_PREFIX) else sid
    cands = []
    if Path(sid).is_absolute():
        cands.append(Path(sid))
    if scenes_dir is not None:
        cands += [Path(scenes_dir) / rel, Path(scenes_dir) / sid]
    else:
        cands += [Path(sid), episode_file.parent / rel]
    for c in cands:
        if c.is_file():
            return c
    tried = ", ".join(dict.fromkeys(str(c) for c in cands))
    raise Hm3dError(episode_file, f"{where}.scene_id",
                    f"scene file {scene_id!r} not found (tried: {tried}); pass scenes_dir= the folder "
                    "that holds the scene datasets (the path habitat's scenes_dir points at; "
                    "scripts/evaluate.py --hm3d-scenes DIR)")


def _semantic_paths(scene_path: Path) -> tuple[Path, Path]:
    name = scene_path.name
    for suffix in (".basis.glb", ".glb"):
        if name.endswith(suffix):
            base = name[: -len(suffix)]
            break
    else:
        base = scene_path.stem
    return scene_path.with_name(base + ".semantic.glb"), scene_path.with_name(base + ".semantic.txt")


def _triangle_normals_areas(V: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = V[T]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    a = np.linalg.norm(n, axis=1)
    return n / np.maximum(a, 1e-12)[:, None], a / 2


def _dedupe_vertices(V: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uniq, inv = np.unique(V, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)[T]


def _estimate_floor(V, T, start_W, warnings: list[str]) -> float:
    """Area-weighted median height of floor-like triangles near the start (W, before any shift)."""
    normals, areas = _triangle_normals_areas(V, T)
    cen = V[T].mean(axis=1)
    near = ((np.abs(normals[:, 2]) >= 0.85)
            & (np.hypot(cen[:, 0] - start_W[0], cen[:, 1] - start_W[1]) <= _FLOOR_SEARCH_RADIUS)
            & (np.abs(cen[:, 2] - start_W[2]) <= _FLOOR_SEARCH_HEIGHT) & (areas > 0))
    if not near.any():
        warnings.append(f"no floor triangles within {_FLOOR_SEARCH_RADIUS} m of the start: the floor "
                        "height is taken from start_position[1]")
        return float(start_W[2])
    z, w = cen[near, 2], areas[near]
    order = np.argsort(z)
    cw = np.cumsum(w[order])
    return float(z[order][np.searchsorted(cw, cw[-1] / 2)])


def _match_colors(tri_colors: np.ndarray, instances: dict[int, Hm3dInstance], tolerance: int):
    """Per-triangle semantic id (-1 = no match) from colours; exact, then L-inf nearest within tolerance."""
    palette = np.array([inst.color for inst in instances.values()], np.int64).reshape(-1, 3)
    ids = np.array(list(instances.keys()), np.int64)
    code_to_id: dict[int, int] = {}
    dup = 0
    for c, i in zip(_codes(palette).tolist(), ids.tolist()):
        if c in code_to_id:
            dup += 1
            continue
        code_to_id[c] = i
    codes = _codes(tri_colors)
    uniq, inv = np.unique(codes, return_inverse=True)
    lut = np.array([code_to_id.get(int(c), -1) for c in uniq], np.int64)
    if tolerance > 0 and (lut < 0).any():
        from scipy.spatial import cKDTree

        tree = cKDTree(palette)
        miss = np.flatnonzero(lut < 0)
        rgb = np.stack([(uniq[miss] >> 16) & 255, (uniq[miss] >> 8) & 255, uniq[miss] & 255], axis=1)
        d, j = tree.query(rgb, p=np.inf)
        ok = d <= tolerance
        lut[miss[ok]] = ids[j[ok]]
    sem = lut[inv.reshape(-1)]
    return sem, dup


def load_hm3d_episode(episode_file, scenes_dir=None, *, index: int = 0, episode_id: str | None = None,
                      out_dir=None, semantic_glb=None, semantic_txt=None,
                      asset_up=HM3D_ASSET_UP, asset_front=HM3D_ASSET_FRONT,
                      floor_to_zero: bool = True, color_tolerance: int = 0,
                      max_steps: int = 500, success_distance: float = 1.0) -> Hm3dEpisode:
    """Loads one episode of an HM3D ObjectNav episode file and converts its scene (module docstring).

    ``index`` selects the episode by position (habitat-lab renumbers ``episode_id`` to the position
    when it loads a file); ``episode_id`` (if given) selects by the file's ``episode_id`` instead.
    ``scenes_dir`` is the folder the ``scene_id`` is relative to (habitat's ``scenes_dir``).
    ``out_dir`` receives ``meshes/<category>.obj`` (the primitives) and ``<scenario name>.yaml``;
    without it the meshes go to a fresh temporary folder.
    ``color_tolerance`` (0-255) lets a colour match the nearest table colour within that L-inf
    distance (use a few units for lossy textures).
    """
    episode_file = Path(episode_file)
    data = read_episode_file(episode_file)
    episodes = _field(episode_file, data, "episodes", "", list)
    if not episodes:
        raise Hm3dError(episode_file, "episodes", "no episodes (a split index file such as val.json.gz "
                        "holds none; the episodes are in content/<scene>.json.gz)")
    if episode_id is not None:
        hits = [i for i, e in enumerate(episodes)
                if isinstance(e, dict) and str(e.get("episode_id")) == str(episode_id)]
        if not hits:
            raise Hm3dError(episode_file, "episodes", f"no episode with episode_id {episode_id!r}")
        index = hits[0]
    if not 0 <= index < len(episodes):
        raise Hm3dError(episode_file, "episodes", f"index {index} out of range (the file has {len(episodes)} episodes)")
    where = f"episodes[{index}]"
    ep = episodes[index]
    if not isinstance(ep, dict):
        raise Hm3dError(episode_file, where, f"expected a JSON object (got {type(ep).__name__})")
    warnings: list[str] = []

    scene_id = _field(episode_file, ep, "scene_id", where, str)
    start_H = _field(episode_file, ep, "start_position", where, "vec3")
    start_q = _field(episode_file, ep, "start_rotation", where, "vec4")
    ep_goals = _field(episode_file, ep, "goals", where, list, required=False, default=[])
    category = _field(episode_file, ep, "object_category", where, str, required=False)
    if category is None:
        if ep_goals and isinstance(ep_goals[0], dict) and ep_goals[0].get("object_category"):
            category = _field(episode_file, ep_goals[0], "object_category", f"{where}.goals[0]", str)
        else:
            raise Hm3dError(episode_file, f"{where}.object_category", "missing required field")
    info = dict(_field(episode_file, ep, "info", where, dict, required=False, default={}))
    task_ids = _field(episode_file, data, "category_to_task_category_id", "", dict, required=False)
    if task_ids is not None:
        if category in task_ids:
            info["task_category_id"] = task_ids[category]
        else:
            warnings.append(f"object_category {category!r} is not in category_to_task_category_id")
    target = categories.canonical_name(category)
    if target is None:
        target_id = hm3d_category_id(category)
        target = categories.by_id(target_id).name if target_id else None
    if target is None or categories.by_name(target).kind != "object":
        raise Hm3dError(episode_file, f"{where}.object_category",
                        f"{category!r} maps to no object category of this project "
                        f"(known: {', '.join(categories.names())})")
    try:
        yaw = habitat_quat_to_yaw(start_q)
    except ValueError as e:
        raise Hm3dError(episode_file, f"{where}.start_rotation", str(e)) from None

    scene_path = _resolve_scene(episode_file, scenes_dir, scene_id, where)
    if ep_goals:
        goals_raw, goals_where = ep_goals, f"{where}.goals"
    else:
        gbc = _field(episode_file, data, "goals_by_category", "", dict, required=False)
        key = f"{Path(scene_id).name}_{category}"
        if gbc is None:
            raise Hm3dError(episode_file, f"{where}.goals", "empty, and the file has no goals_by_category")
        if key not in gbc:
            raise Hm3dError(episode_file, f"goals_by_category[{key!r}]", "missing (the episode's goals key "
                            "is '<basename(scene_id)>_<object_category>')")
        goals_raw, goals_where = gbc[key], f"goals_by_category[{key!r}]"
        if not isinstance(goals_raw, list):
            raise Hm3dError(episode_file, goals_where, f"expected a list (got {type(goals_raw).__name__})")
    if not goals_raw:
        raise Hm3dError(episode_file, goals_where, "no goals")

    sem_glb_default, sem_txt_default = _semantic_paths(scene_path)
    sem_glb = Path(semantic_glb) if semantic_glb is not None else sem_glb_default
    sem_txt = Path(semantic_txt) if semantic_txt is not None else sem_txt_default
    for p, what in ((sem_glb, "semantic mesh"), (sem_txt, "semantic annotation file")):
        if not p.is_file():
            raise Hm3dError(p, "", f"{what} not found (HM3D-Semantics files sit next to {scene_path.name})")

    # ---- semantic mesh -> W ----
    instances = read_semantic_txt(sem_txt)
    V_a, T, tri_colors = read_semantic_glb(sem_glb)
    R_HA = asset_to_habitat_rotation(asset_up, asset_front)
    V = habitat_to_world(V_a @ R_HA.T)
    V, T = _dedupe_vertices(V, T)
    sem, dup = _match_colors(tri_colors, instances, color_tolerance)
    if dup:
        warnings.append(f"{sem_txt.name}: {dup} instances share a colour with an earlier one (the first wins)")
    matched = float(np.mean(sem >= 0))
    if matched < 0.5:
        warnings.append(f"only {100 * matched:.0f}% of the triangles' colours are in {sem_txt.name}: "
                        "is this the matching .semantic.txt?")

    start_W = habitat_to_world(start_H)
    floor_abs = _estimate_floor(V, T, start_W, warnings)
    z_offset = floor_abs if floor_to_zero else 0.0
    V = V - np.array([0.0, 0.0, z_offset])
    floor_z = floor_abs - z_offset
    start_W = habitat_to_world(start_H, z_offset)

    cat_of = {i: inst.category_id for i, inst in instances.items()}
    sem_list = sem.tolist()
    cat_ids = np.array([cat_of.get(s, 0) if s >= 0 else 0 for s in sem_list], np.int32)
    n_ids = max(c.id for c in categories.all_categories()) + 1
    is_struct = np.zeros(n_ids, bool)
    color_lut = np.zeros((n_ids, 3), np.float32)
    for c in categories.all_categories():
        is_struct[c.id] = c.kind == "structure"
        color_lut[c.id] = c.color
    inst_ids = np.where((sem >= 0) & ~is_struct[cat_ids], sem, -1).astype(np.int32)
    tri_rgb = color_lut[cat_ids]
    mesh = LabelledMesh(vertices=V, triangles=T.astype(np.int32), category_ids=cat_ids,
                        instance_ids=inst_ids, colors=tri_rgb)

    # ---- goals -> footprint boxes ----
    tri_order = np.argsort(sem, kind="stable")
    sem_sorted = sem[tri_order]
    objects: list[Object] = []
    goals: list[Hm3dGoal] = []
    seen: dict[object, int] = {}
    for g_i, g in enumerate(goals_raw):
        gw = f"{goals_where}[{g_i}]"
        if not isinstance(g, dict):
            raise Hm3dError(episode_file, gw, f"expected a JSON object (got {type(g).__name__})")
        if "object_id" not in g or g["object_id"] is None:
            raise Hm3dError(episode_file, f"{gw}.object_id", "missing required field")
        oid = g["object_id"]
        pos_W = habitat_to_world(_field(episode_file, g, "position", gw, "vec3"), z_offset)
        vps = _field(episode_file, g, "view_points", gw, list, required=False, default=[])
        vp_W = []
        for v_i, vp in enumerate(vps):
            vw = f"{gw}.view_points[{v_i}]"
            st = _field(episode_file, vp, "agent_state", vw, dict)
            vp_W.append(habitat_to_world(_field(episode_file, st, "position", f"{vw}.agent_state", "vec3"), z_offset))
        vp_W = np.array(vp_W, float).reshape(-1, 3)
        sid = None
        if isinstance(oid, bool):
            pass
        elif isinstance(oid, int) or (isinstance(oid, str) and re.fullmatch(r"-?\d+", oid.strip())):
            sid = int(oid)
        elif isinstance(oid, float) and oid.is_integer():
            sid = int(oid)
        lo = hi = None
        if sid is not None and sid in instances:
            a, b = np.searchsorted(sem_sorted, [sid, sid + 1])
            if b > a:
                pts = V[T[tri_order[a:b]].ravel()]
                lo, hi = pts.min(axis=0), pts.max(axis=0)
        if lo is None:
            why = (f"is not in {sem_txt.name}" if sid is None or sid not in instances
                   else f"has no triangles in {sem_glb.name}")
            warnings.append(f"{gw}: object_id {oid!r} {why}; using a {_FALLBACK_BOX} m box at its position")
            h = _FALLBACK_BOX / 2
            lo, hi = pos_W - h, pos_W + h
            sid = None
        elif np.any(pos_W < lo - 0.5) or np.any(pos_W > hi + 0.5):
            warnings.append(f"{gw}: position {np.round(pos_W, 2).tolist()} is more than 0.5 m outside instance "
                            f"{sid}'s box (mismatched semantics version?)")
        if len(vp_W):
            on_floor = bool(np.any(np.abs(vp_W[:, 2] - floor_z) <= _GOAL_FLOOR_TOLERANCE))
        else:
            on_floor = bool(-_GOAL_FLOOR_TOLERANCE <= lo[2] - floor_z <= 2.0)
        if not on_floor:
            warnings.append(f"{gw}: object {oid!r} is not on the start floor; dropped (the success region is 2-D)")
            continue
        key = ("sid", sid) if sid is not None else ("pos", tuple(np.round(pos_W, 3)))
        if key in seen:
            continue
        size = np.maximum(hi - lo, _MIN_BOX)
        bottom = float(lo[2] - floor_z)
        objects.append(Object(category=target, center=[float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2)],
                              size=[float(s) for s in size], yaw_deg=0.0,
                              z=bottom if (floor_z == 0.0 and bottom > 0.01) else None))
        seen[key] = len(objects) - 1
        goals.append(Hm3dGoal(object_id=oid, semantic_id=sid, object_name=g.get("object_name"),
                              position_W=pos_W, view_points_W=vp_W, object_index=len(objects) - 1))
    if not objects:
        raise Hm3dError(episode_file, goals_where, "no goal object lies on the start floor "
                        "(multi-floor episodes are not supported)")

    # ---- scenario ----
    ep_id = str(ep.get("episode_id", index))
    scene_name = Path(scene_id).name.split(".")[0]
    name = re.sub(r"[^a-z0-9]+", "_", f"hm3d_{scene_name}_{ep_id}".lower()).strip("_")
    lo_xy, hi_xy = V[:, :2].min(axis=0), V[:, :2].max(axis=0)
    sc = Scenario(name=name, target=target, instruction=f"find a {category.replace('_', ' ')}",
                  max_steps=max_steps, success_distance=success_distance,
                  start=Pose2(xy=[float(start_W[0]), float(start_W[1])], yaw_deg=math.degrees(yaw)),
                  floor=Rect(min=[float(lo_xy[0]), float(lo_xy[1])], max=[float(hi_xy[0]), float(hi_xy[1])]),
                  objects=objects)
    try:
        sc = parse_scenario(dump_scenario(sc))
    except ScenarioError as e:
        raise Hm3dError(episode_file, where, f"the converted scenario is invalid: {e}") from None
    if floor_z != 0.0:
        warnings.append("floor_to_zero=False: the floor is not at z = 0 as scenario files assume; use this "
                        "episode's mesh, primitives and nav_grid(), not scenario-only helpers")

    out = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="hm3d_"))
    prims = hm3d_primitives(mesh, out / "meshes")
    scenario_path = None
    if out_dir is not None:
        scenario_path = out / f"{name}.yaml"
        save_scenario(sc, scenario_path)
    stats = {"triangles": int(len(T)), "vertices": int(len(V)), "matched_triangle_fraction": matched,
             "instances": len(instances), "floor_height_habitat": floor_abs,
             "start_position_habitat": start_H}
    return Hm3dEpisode(scenario=sc, mesh=mesh, primitives=prims, semantic_ids=sem.astype(np.int32),
                       instances=instances, goals=goals, z_offset=z_offset, floor_z=floor_z,
                       episode_file=episode_file, episode_index=index, episode_id=ep_id,
                       scene_path=scene_path, semantic_glb=sem_glb, semantic_txt=sem_txt,
                       object_category=category, info=info, stats=stats, warnings=warnings,
                       scenario_path=scenario_path)


# --------------------------------------------------------------------------------------------
# Drake primitives.

def _write_obj(path: Path, V: np.ndarray, T: np.ndarray) -> None:
    Path(path).write_text("# written by scenes/hm3d.py\n" + obj_text(V, T))


def hm3d_primitives(mesh: LabelledMesh, out_dir) -> list[Primitive]:
    """One visual-only ``mesh`` primitive per category, written as ``out_dir/<category>.obj``.

    Each OBJ holds its vertices relative to the group's bottom-centre, which is the primitive's
    ``X_WG`` (the Primitive convention for meshes: size = bounding box). ``collision`` is False:
    Drake's point contact uses a mesh's convex hull, which for a room's walls would fill the room.
    Collisions with HM3D geometry are therefore not simulated; the GT grid (:func:`hm3d_nav_grid`)
    is what keeps paths out of geometry.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prims: list[Primitive] = []
    for cid in np.unique(mesh.category_ids):
        cat = categories.by_id(int(cid))
        T = mesh.triangles[mesh.category_ids == cid]
        used, inv = np.unique(T.ravel(), return_inverse=True)
        V = mesh.vertices[used]
        lo, hi = V.min(axis=0), V.max(axis=0)
        origin = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        path = out_dir / f"{cat.name}.obj"
        _write_obj(path, V - origin, inv.reshape(-1, 3))
        prims.append(Primitive(shape="mesh", size=tuple(float(max(s, 1e-3)) for s in hi - lo),
                               X_WG=pose_xyz_yaw(origin[0], origin[1], origin[2], 0.0),
                               category_id=int(cid), color=cat.color, name=f"hm3d_{cat.name}",
                               instance=-1, collision=False, mesh_path=str(path)))
    return prims


def grid_rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Axis-aligned rectangles ``(row0, col0, row1, col1)`` (end-exclusive) that exactly cover the
    True cells of ``mask`` without overlap: each row's runs, grown downward while the rows below
    hold the same run (greedy; far fewer boxes than cells for walls and open outside space)."""
    mask = np.asarray(mask, bool)
    rows = mask.shape[0]
    used = np.zeros_like(mask)
    out = []
    for r in range(rows):
        free = mask[r] & ~used[r]
        if not free.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], free.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):
            r1 = r + 1
            while r1 < rows and mask[r1, a:b].all() and not used[r1, a:b].any():
                r1 += 1
            used[r:r1, a:b] = True
            out.append((r, int(a), r1, int(b)))
    return out


def hm3d_collision_primitives(grid: NavGrid, *, floor_z: float = 0.0, band: float = 0.5,
                              z_lo: float = GROUND_CLEARANCE, z_hi: float = BLOCKING_HEIGHT) -> list[Primitive]:
    """Collision-only boxes (``visual=False``) over the obstacle cells of an HM3D GT grid.

    :func:`hm3d_primitives` gives HM3D geometry no collision (a mesh's convex hull would fill a
    room), so without these the simulated Go2 would drive through walls. The boxes cover every
    non-floor or blocked cell within ``band`` of open floor (farther cells can only be reached
    through nearer ones; 0.5 m > the 0.38 m the body reaches from its centre), merged into
    rectangles (:func:`grid_rectangles`), from ``z_lo`` to ``z_hi`` above ``floor_z`` (the height
    band the grid calls blocking, which the body box spans). A contact with one counts as a
    collision (category ``wall``; the monitor does not tell walls from furniture here).
    """
    obstacle = ~grid.floor | grid.blocked
    open_floor = grid.floor & ~grid.blocked
    if not open_floor.any():
        return []
    near = ndimage.distance_transform_edt(~open_floor) * grid.spec.resolution <= band
    res = grid.spec.resolution
    wall = categories.by_id(categories.id_of("wall"))
    prims = []
    for k, (r0, c0, r1, c1) in enumerate(grid_rectangles(obstacle & near)):
        x0, y0 = grid.spec.origin[0] + c0 * res, grid.spec.origin[1] + r0 * res
        lx, ly = (c1 - c0) * res, (r1 - r0) * res
        prims.append(Primitive(shape="box", size=(lx, ly, z_hi - z_lo),
                               X_WG=pose_xyz_yaw(x0 + lx / 2, y0 + ly / 2, floor_z + (z_lo + z_hi) / 2, 0.0),
                               category_id=wall.id, color=wall.color, name=f"hm3d_proxy_{k}",
                               collision=True, visual=False))
    return prims


# --------------------------------------------------------------------------------------------
# Ground-truth navigability from the mesh.

def sample_triangles(tri: np.ndarray, step: float, max_div: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """Points on triangles (T, 3, 3) on a barycentric lattice no coarser than ``step`` along edges.

    Returns (points (N, 3), triangle index (N,)). Every vertex is a sample.
    """
    if len(tri) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    edge = np.max(np.stack([np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1),
                            np.linalg.norm(tri[:, 2] - tri[:, 1], axis=1),
                            np.linalg.norm(tri[:, 0] - tri[:, 2], axis=1)]), axis=0)
    div = np.clip(np.ceil(edge / step).astype(np.int64), 1, max_div)
    pts, idx = [], []
    for n in np.unique(div):
        sel = np.flatnonzero(div == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        w1, w2 = i[keep] / n, j[keep] / n
        W = np.stack([1 - w1 - w2, w1, w2], axis=1)  # (K, 3)
        pts.append(np.einsum("kj,tjd->tkd", W, tri[sel]).reshape(-1, 3))
        idx.append(np.repeat(sel, len(W)))
    return np.concatenate(pts), np.concatenate(idx)


def hm3d_nav_grid(scenario: Scenario, mesh: LabelledMesh, *, floor_z: float = 0.0,
                  robot_radius: float | None = None, resolution: float = 0.05,
                  body_height: float = BLOCKING_HEIGHT, clearance: float = GROUND_CLEARANCE,
                  floor_tolerance: float = 0.10, floor_normal_min: float = 0.85,
                  margin: float = 0.5) -> NavGrid:
    """GT navigability grid of a mesh scene (same cells and semantics as ``scenes.grid``).

    The mesh is sampled at ``resolution / 2``. A cell is *floor* if it holds a sample of a
    floor-like triangle (``|n_z| >= floor_normal_min``) within ``floor_tolerance`` of ``floor_z``; its
    local floor is the highest such sample. A floor cell is *blocked* if any sample lies between
    ``clearance`` and ``body_height`` above its local floor (the space under a table top stays
    free). Navigable = floor and farther than ``robot_radius`` (None: ``scenes.grid.ground_truth_radius``,
    the Go2 footprint's circumscribed radius) from every non-floor or blocked cell centre (a
    distance transform: a mesh has no primitive footprints to measure exactly, so clearance may be
    up to about half a cell less than the radius). There are no hazards. Other storeys are ignored.
    """
    robot_radius = ground_truth_radius() if robot_radius is None else float(robot_radius)
    spec = make_spec(scenario, resolution, margin)
    rows, cols = spec.shape
    V, T = np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)
    tri = V[T]
    zlo, zhi = tri[..., 2].min(axis=1), tri[..., 2].max(axis=1)
    keep = (zhi >= floor_z - floor_tolerance) & (zlo <= floor_z + floor_tolerance + body_height)
    tri = tri[keep]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nz = np.abs(n[:, 2]) / np.maximum(np.linalg.norm(n, axis=1), 1e-12)
    pts, tidx = sample_triangles(tri, resolution / 2)
    r, c = spec.world_to_cell(pts[:, :2])
    inb = spec.in_bounds(r, c)
    pts, tidx, flat = pts[inb], tidx[inb], (r * cols + c)[inb]
    z = pts[:, 2]
    floorlike = (nz[tidx] >= floor_normal_min) & (np.abs(z - floor_z) <= floor_tolerance)
    local = np.full(rows * cols, -np.inf)
    np.maximum.at(local, flat[floorlike], z[floorlike])
    floor = np.isfinite(local)
    f = local[flat]
    blk = np.isfinite(f) & (z > f + clearance) & (z <= f + body_height)
    blocked = np.zeros(rows * cols, bool)
    blocked[flat[blk]] = True
    floor = floor.reshape(rows, cols)
    blocked = blocked.reshape(rows, cols) & floor
    obstacle = blocked | ~floor
    dist = ndimage.distance_transform_edt(~obstacle) * resolution
    navigable = (dist > robot_radius) & floor
    return NavGrid(spec=spec, floor=floor, blocked=blocked, hazard=np.zeros_like(floor),
                   hazard_kind=np.zeros(spec.shape, np.int32), navigable=navigable,
                   robot_radius=robot_radius)
