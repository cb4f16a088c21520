"""HM3D ObjectNav episode loader (scenes/hm3d.py) on a tiny scene written here in the HM3D formats.

The scene files are written with tmp_path: a ``.semantic.glb`` (a minimal hand-written glTF 2.0
binary: JSON chunk + BIN chunk, POSITION + COLOR_0 or TEXCOORD_0 + an embedded PNG), the same
geometry as ``.basis.glb``, a ``.semantic.txt`` and a gzip-compressed episode file laid out like
habitat-lab's ObjectNav-v1 per-scene content files.
"""

import gzip
import json
import math
import struct

import cv2
import numpy as np
import pytest

from scenes.ground_truth import GroundTruth
from scenes import categories
from scenes.hm3d import (
    Hm3dError,
    asset_to_habitat_rotation,
    habitat_quat_to_yaw,
    habitat_to_world,
    hm3d_category_id,
    load_hm3d_episode,
    read_semantic_txt,
    world_to_habitat,
)
from scenes.mesh import SceneRaycaster, build_mesh
from scenes.scenario import load_scenario

F = 0.1  # floor height of the test scene in the asset frame (and in Habitat y)
SCENE_ID = "hm3d/val/00001-TestScene/TestScene.basis.glb"

# id, hex colour, raw category, region, boxes (lo, hi) in the asset frame (Z-up, = W before the shift)
INSTANCES = [
    (1, "0BA0BA", "floor", 0, "quad", ((0, 0, F), (6, 4, F))),
    (2, "2B1FA8", "wall", 0, "boxes", [((-0.1, -0.1, F), (6.1, 0, F + 2.5)), ((-0.1, 4, F), (6.1, 4.1, F + 2.5)),
                                       ((-0.1, 0, F), (0, 4, F + 2.5)), ((6, 0, F), (6.1, 4, F + 2.5))]),
    (3, "3C2D1E", "wall", 0, "boxes", [((2.95, 0, F), (3.05, 2.5, F + 2.5))]),
    (4, "F0E1D2", "ceiling", 0, "quad", ((0, 0, F + 2.6), (6, 4, F + 2.6))),
    (5, "3D8C76", "chair", 0, "boxes", [((4.55, 2.75, F), (5.05, 3.25, F + 0.9))]),
    (6, "010203", "couch", 0, "boxes", [((0.5, 3.0, F), (1.8, 3.8, F + 0.8))]),
    (7, "FF0080", "potted plant", 0, "boxes", [((5.2, 0.3, F), (5.6, 0.7, F + 1.0))]),
    (8, "112233", "clutter", 0, "boxes", [((0.3, 0.2, F), (0.5, 0.4, F + 0.2))]),
    (9, "445566", "dining table", 0, "boxes", [((4.0, 0.8, F + 0.7), (5.0, 1.6, F + 0.75))]),
]

_BOX_T = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                   [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])


def _box(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    V = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], float)
    return V, _BOX_T.copy()


def _quad(lo, hi):
    (x0, y0, z), (x1, y1, _) = lo, hi
    return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float), np.array([[0, 1, 2], [0, 2, 3]])


def scene_geometry():
    """(V (N,3) asset frame, T, per-vertex RGB bytes, per-vertex instance row)."""
    Vs, Ts, Cs, Rs = [], [], [], []
    n = 0
    for row, (_, hexc, _, _, kind, spec) in enumerate(INSTANCES):
        parts = [_quad(*spec)] if kind == "quad" else [_box(*b) for b in spec]
        rgb = [int(hexc[i:i + 2], 16) for i in (0, 2, 4)]
        for V, T in parts:
            Vs.append(V)
            Ts.append(T + n)
            Cs.append(np.tile(rgb, (len(V), 1)))
            Rs.append(np.full(len(V), row))
            n += len(V)
    return np.concatenate(Vs), np.concatenate(Ts), np.concatenate(Cs).astype(np.uint8), np.concatenate(Rs)


def write_glb(path, V, T, colors=None, uvs=None, png=None, node_matrix=None):
    """Minimal glTF 2.0 binary: one mesh, one primitive; COLOR_0 (normalised ubyte RGBA) or a texture."""
    bin_ = bytearray()
    views, accs = [], []

    def view(data, target=None):
        while len(bin_) % 4:
            bin_.append(0)
        v = {"buffer": 0, "byteOffset": len(bin_), "byteLength": len(data)}
        if target:
            v["target"] = target
        views.append(v)
        bin_.extend(data)
        return len(views) - 1

    def acc(data, target, **kw):
        accs.append(dict(bufferView=view(data, target), **kw))
        return len(accs) - 1

    V = np.asarray(V, np.float32)
    idx = np.asarray(T, np.uint32).ravel()
    prim = {"attributes": {}, "mode": 4}
    prim["indices"] = acc(idx.tobytes(), 34963, componentType=5125, count=len(idx), type="SCALAR")
    prim["attributes"]["POSITION"] = acc(V.tobytes(), 34962, componentType=5126, count=len(V), type="VEC3",
                                         min=V.min(0).tolist(), max=V.max(0).tolist())
    js = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
          "meshes": [{"primitives": [prim]}]}
    if colors is not None:
        rgba = np.concatenate([np.asarray(colors, np.uint8), np.full((len(V), 1), 255, np.uint8)], axis=1)
        prim["attributes"]["COLOR_0"] = acc(rgba.tobytes(), 34962, componentType=5121, normalized=True,
                                            count=len(V), type="VEC4")
    if uvs is not None:
        uv = np.asarray(uvs, np.float32)
        prim["attributes"]["TEXCOORD_0"] = acc(uv.tobytes(), 34962, componentType=5126, count=len(uv), type="VEC2")
        js["images"] = [{"bufferView": view(png), "mimeType": "image/png"}]
        js["textures"] = [{"source": 0}]
        js["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
        prim["material"] = 0
    if node_matrix is not None:
        js["nodes"][0]["matrix"] = [float(x) for x in np.asarray(node_matrix).T.ravel()]
    js.update(accessors=accs, bufferViews=views, buffers=[{"byteLength": len(bin_)}])
    j = json.dumps(js).encode()
    j += b" " * ((4 - len(j) % 4) % 4)
    while len(bin_) % 4:
        bin_.append(0)
    total = 12 + 8 + len(j) + 8 + len(bin_)
    path.write_bytes(struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(j), 0x4E4F534A) + j
                     + struct.pack("<II", len(bin_), 0x004E4942) + bytes(bin_))


def semantic_txt_text():
    lines = ["HM3D Semantic Annotations"]
    lines += [f'{i},{h},"{name}",{reg}' for i, h, name, reg, _, _ in INSTANCES]
    return "\n".join(lines) + "\n"


def yaw_quat(theta):
    """Habitat rotation about +y by theta: [x, y, z, w]."""
    return [0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2)]


def h(p_W_asset):
    """Asset/W point (before the floor shift) -> Habitat coordinates."""
    x, y, z = p_W_asset
    return [x, z, -y]


def episode_data(**over):
    goal = {"object_id": 5, "object_name": "chair_0", "object_category": "chair",
            "position": h((4.8, 3.0, F + 0.45)),
            "view_points": [{"agent_state": {"position": h((4.0, 3.0, F)), "rotation": [0, 0, 0, 1]},
                             "iou": 0.5}]}
    ep = {"episode_id": "7", "scene_id": SCENE_ID,
          "scene_dataset_config": "hm3d_annotated_basis.scene_dataset_config.json",
          "start_position": h((1.0, 1.0, F + 0.02)), "start_rotation": yaw_quat(math.pi / 2),
          "info": {"geodesic_distance": 5.1, "euclidean_distance": 4.2, "closest_goal_object_id": 5},
          "goals": [], "object_category": "chair", "shortest_paths": None}
    ep.update(over.pop("episode", {}))
    data = {"episodes": [ep], "goals_by_category": {"TestScene.basis.glb_chair": [goal]},
            "category_to_task_category_id": {"chair": 0, "bed": 1, "plant": 2, "toilet": 3, "tv_monitor": 4, "sofa": 5},
            "category_to_scene_annotation_category_id": {"chair": 0, "bed": 1, "plant": 2, "toilet": 3,
                                                         "tv_monitor": 4, "sofa": 5}}
    data.update(over)
    return data


def write_episode(path, data):
    path.write_bytes(gzip.compress(json.dumps(data).encode()))
    return path


def make_scene(tmp_path, textured=False, habitat_frame=False, node_offset=None):
    root = tmp_path / "scene_datasets"
    d = root / "hm3d/val/00001-TestScene"
    d.mkdir(parents=True)
    V, T, C, R = scene_geometry()
    if habitat_frame:
        V = np.stack([V[:, 0], V[:, 2], -V[:, 1]], axis=1)
    M = None
    if node_offset is not None:
        M = np.eye(4)
        M[:3, 3] = node_offset
        V = V - np.asarray(node_offset)
    if textured:
        # Row 0 (top in glTF's uv convention) holds the instance colours, row 1 colours in no table:
        # sampling the wrong row (a v flip) would leave every triangle unmatched.
        img = np.zeros((2, len(INSTANCES), 3), np.uint8)
        for k, (_, hexc, *_rest) in enumerate(INSTANCES):
            img[0, k] = [int(hexc[i:i + 2], 16) for i in (0, 2, 4)]
        img[1] = [7, 7, 7]
        png = cv2.imencode(".png", img[..., ::-1])[1].tobytes()
        uvs = np.stack([(R + 0.5) / len(INSTANCES), np.full(len(R), 0.25)], axis=1)
        write_glb(d / "TestScene.semantic.glb", V, T, uvs=uvs, png=png, node_matrix=M)
    else:
        write_glb(d / "TestScene.semantic.glb", V, T, colors=C, node_matrix=M)
    write_glb(d / "TestScene.basis.glb", V, T, node_matrix=M)
    (d / "TestScene.semantic.txt").write_text(semantic_txt_text())
    ep_file = write_episode(tmp_path / "TestScene.json.gz", episode_data())
    return root, ep_file, d


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hm3d")
    root, ep_file, _ = make_scene(tmp)
    return load_hm3d_episode(ep_file, root, out_dir=tmp / "out")


# ---------------------------------------------------------------------------------------------
# Frames and categories.

def test_frame_conversion_helpers():
    p_H = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, -6.0]])
    assert np.allclose(habitat_to_world(p_H), [[1.0, -3.0, 2.0], [-4.0, 6.0, 0.5]])
    assert np.allclose(world_to_habitat(habitat_to_world(p_H, 0.3), 0.3), p_H)
    R = asset_to_habitat_rotation()  # HM3D .glb: up +z_a, front +y_a
    assert np.allclose(R @ [0, 0, 1], [0, 1, 0]) and np.allclose(R @ [0, 1, 0], [0, 0, -1])
    assert np.allclose(R @ [1, 0, 0], [1, 0, 0]) and np.isclose(np.linalg.det(R), 1.0)
    v_a = np.array([4.55, 2.75, 0.1])
    assert np.allclose(habitat_to_world(R @ v_a), v_a)  # HM3D asset frame == W up to the floor shift


def test_start_yaw_from_habitat_quaternion():
    assert math.isclose(math.degrees(habitat_quat_to_yaw([0, 0, 0, 1])), 90.0)  # looks along -z_H = +y_W
    assert math.isclose(abs(math.degrees(habitat_quat_to_yaw(yaw_quat(math.pi / 2)))), 180.0, abs_tol=1e-9)
    assert math.isclose(math.degrees(habitat_quat_to_yaw(yaw_quat(-math.pi / 2))), 0.0, abs_tol=1e-9)
    assert math.isclose(math.degrees(habitat_quat_to_yaw([0, 2 * math.sin(0.3), 0, 2 * math.cos(0.3)])),
                        90.0 + math.degrees(0.6))  # not normalised
    with pytest.raises(ValueError):
        habitat_quat_to_yaw([0, 0, 0, 0])


@pytest.mark.parametrize("raw, expected", [
    ("chair", "chair"), ("Office Chair", "chair"), ("armchair", "chair"), ("couch", "sofa"),
    ("sofa chair", "chair"), ("tv", "tv_monitor"), ("TV", "tv_monitor"), ("computer monitor", "tv_monitor"),
    ("potted plant", "plant"), ("toilet", "toilet"), ("bed", "bed"), ("trash can", "trash_can"),
    ("kitchen cabinet", "cabinet"), ("dining table", "table"), ("bedside table", "nightstand"),
    ("bookshelf", "shelf"), ("kitchen counter", "counter"), ("fridge", "refrigerator"),
    ("wall", "wall"), ("shower wall", "wall"), ("ceiling", "wall"), ("floor", "floor"), ("rug", "floor"),
    ("door frame", "door"), ("chairs", "chair"),
    ("tv stand", "unknown"), ("clutter", "unknown"), ("dog bed", "unknown"), ("lamp", "unknown"),
    ("table lamp", "unknown"), ("stairs", "unknown"), ("window", "unknown"), ("", "unknown"),
    ("toilet paper", "unknown"), ("pit", "unknown"),
])
def test_hm3d_category_names(raw, expected):
    assert categories.by_id(hm3d_category_id(raw)).name == expected


# ---------------------------------------------------------------------------------------------
# Conversion.

def test_mesh_frame_categories_and_instances(loaded):
    ep = loaded
    assert math.isclose(ep.z_offset, F, abs_tol=1e-6) and ep.floor_z == 0.0
    V = ep.mesh.vertices
    # Known vertex: chair corner (4.55, 2.75, F) in the asset frame -> W (4.55, 2.75, 0).
    assert np.min(np.linalg.norm(V - [4.55, 2.75, 0.0], axis=1)) < 1e-6
    assert np.min(np.linalg.norm(V - [6.1, 4.1, 2.5], axis=1)) < 1e-6  # wall top corner
    assert math.isclose(V[:, 2].min(), 0.0, abs_tol=1e-6) and math.isclose(V[:, 2].max(), 2.6, abs_tol=1e-6)
    cid = ep.mesh.category_ids
    n_tris = {name: int(np.sum(cid == categories.id_of(name))) if name != "unknown" else int(np.sum(cid == 0))
              for name in ("floor", "wall", "chair", "sofa", "plant", "table", "unknown")}
    assert n_tris == {"floor": 2, "wall": 12 * 5 + 2, "chair": 12, "sofa": 12, "plant": 12, "table": 12,
                      "unknown": 12}  # ceiling -> wall; HM3D "clutter" -> unknown, never the hazard
    assert not np.isin(cid, [categories.PIT, categories.CLUTTER]).any()
    assert set(np.unique(ep.semantic_ids)) == {i for i, *_ in INSTANCES}
    assert ep.stats["matched_triangle_fraction"] == 1.0
    # Object instance ids are HM3D semantic ids; structure is -1.
    assert set(np.unique(ep.mesh.instance_ids[cid == categories.id_of("chair")])) == {5}
    assert set(np.unique(ep.mesh.instance_ids[cid == categories.WALL])) == {-1}
    assert ep.instances[6].raw_category == "couch" and ep.instances[6].color == (1, 2, 3)
    assert ep.mesh.colors.shape == (len(ep.mesh.triangles), 3)


def test_scenario_target_start_and_footprint(loaded):
    sc = loaded.scenario
    assert sc.target == "chair" and sc.name == "hm3d_testscene_7"
    assert np.allclose(sc.start.xy, [1.0, 1.0])
    assert math.isclose(abs(sc.start.yaw_deg), 180.0, abs_tol=1e-6)
    (x0, y0), (x1, y1) = sc.floor_rect()
    assert np.allclose([x0, y0, x1, y1], [-0.1, -0.1, 6.1, 4.1])
    assert sc.walls == [] and len(sc.objects) == 1
    chair = sc.objects[0]
    assert chair.category == "chair" and chair.z is None and chair.yaw_deg == 0.0
    assert np.allclose(chair.center, [4.8, 3.0]) and np.allclose(chair.size, [0.5, 0.5, 0.9])
    g = loaded.goals[0]
    assert g.semantic_id == 5 and g.object_index == 0 and np.allclose(g.position_W, [4.8, 3.0, 0.45])
    assert np.allclose(g.view_points_W, [[4.0, 3.0, 0.0]])
    assert loaded.info["geodesic_distance"] == 5.1 and loaded.info["task_category_id"] == 0
    assert loaded.warnings == []
    # The written scenario file round-trips.
    again = load_scenario(loaded.scenario_path)
    assert again.target == "chair" and np.allclose(again.objects[0].center, chair.center)


def test_nav_grid_raycaster_and_reachable_target(loaded):
    ep = loaded
    grid = ep.nav_grid()
    assert bool(grid.is_navigable(np.array(ep.scenario.start.xy)))
    spec = grid.spec

    def cell(x, y):
        r, c = spec.world_to_cell(np.array([x, y]))
        return int(r), int(c)

    assert grid.blocked[cell(3.0, 1.0)]  # divider wall
    assert grid.blocked[cell(4.8, 2.76)] and not grid.navigable[cell(4.8, 3.0)]  # chair
    assert grid.blocked[cell(0.4, 0.3)]  # HM3D clutter is an obstacle, not a hazard
    assert not grid.hazard.any()
    assert grid.floor[cell(4.5, 1.2)] and not grid.blocked[cell(4.5, 1.2)]  # under the table top
    assert grid.navigable[cell(4.5, 1.2)]
    assert not grid.floor[cell(6.3, 2.0)]  # outside the scan
    assert grid.navigable[cell(2.0, 1.5)]  # the ceiling above does not block
    gt = GroundTruth.build(ep.scenario, grid)
    assert gt.solvable()
    d = gt.geodesic_to_success(ep.scenario.start.xy)
    # The divider forces a detour through the gap at y > 2.5.
    assert 3.0 < d < 8.0
    assert gt.geodesic_to_success([3.9, 3.0]) == 0.0

    rc = SceneRaycaster(ep.mesh)
    hits = rc.cast(np.array([[4.8, 1.9, 0.45], [2.0, 2.0, 1.5]]), np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]))
    assert np.allclose(hits.t_hit, [0.85, 1.5], atol=1e-5)
    assert hits.category_id.tolist() == [categories.id_of("chair"), categories.FLOOR]
    assert hits.instance_id.tolist() == [5, -1]


def test_primitives_rebuild_the_mesh_and_register_in_drake(loaded):
    prims = loaded.primitives
    assert {p.category_id for p in prims} == set(np.unique(loaded.mesh.category_ids).tolist())
    assert all(p.shape == "mesh" and not p.collision for p in prims)
    m = build_mesh(prims)
    assert len(m.triangles) == len(loaded.mesh.triangles)
    for p in prims:
        mine = loaded.mesh.triangles[loaded.mesh.category_ids == p.category_id]
        theirs = m.triangles[m.category_ids == p.category_id]
        assert len(mine) == len(theirs)
        assert np.allclose(loaded.mesh.vertices[mine].min(axis=(0, 1)), m.vertices[theirs].min(axis=(0, 1)), atol=1e-5)
        assert np.allclose(loaded.mesh.vertices[mine].max(axis=(0, 1)), m.vertices[theirs].max(axis=(0, 1)), atol=1e-5)
        lo, hi = p.z_range()
        assert math.isclose(lo, loaded.mesh.vertices[mine][..., 2].min(), abs_tol=1e-6)

    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    from scenes.drake_scene import AddScene

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.02), builder)
    ids = AddScene(plant, loaded.scenario, prims=prims)
    plant.Finalize()
    assert len(ids.labels) == len(prims) and not ids.collision


@pytest.mark.parametrize("variant", ["textured", "habitat_frame", "node_offset"])
def test_variants_give_the_same_scene(tmp_path, loaded, variant):
    kw = {"textured": dict(textured=True), "habitat_frame": dict(habitat_frame=True),
          "node_offset": dict(node_offset=(10.0, -3.0, 2.0))}[variant]
    root, ep_file, _ = make_scene(tmp_path, **kw)
    extra = dict(asset_up=(0, 1, 0), asset_front=(0, 0, -1)) if variant == "habitat_frame" else {}
    ep = load_hm3d_episode(ep_file, root, out_dir=tmp_path / "out", **extra)
    assert ep.stats["matched_triangle_fraction"] == 1.0
    a = np.sort(loaded.mesh.vertices[loaded.mesh.triangles].reshape(-1, 9).round(5), axis=0)
    b = np.sort(ep.mesh.vertices[ep.mesh.triangles].reshape(-1, 9).round(5), axis=0)
    assert np.allclose(a, b, atol=1e-5)
    assert np.array_equal(np.bincount(loaded.mesh.category_ids), np.bincount(ep.mesh.category_ids))
    assert np.allclose(ep.scenario.objects[0].center, [4.8, 3.0])


def test_floor_to_zero_false_keeps_habitat_heights(tmp_path):
    root, ep_file, _ = make_scene(tmp_path)
    ep = load_hm3d_episode(ep_file, root, floor_to_zero=False, out_dir=tmp_path / "o")
    assert ep.z_offset == 0.0 and math.isclose(ep.floor_z, F, abs_tol=1e-6)
    assert np.min(np.linalg.norm(ep.mesh.vertices - [4.55, 2.75, F], axis=1)) < 1e-6
    assert bool(ep.nav_grid().is_navigable(np.array([1.0, 1.0])))
    assert any("floor_to_zero=False" in w for w in ep.warnings)


def test_goals_in_episode_fallback_box_and_other_floor(tmp_path):
    root, _, _ = make_scene(tmp_path)
    goals = [
        {"object_id": 5, "position": h((4.8, 3.0, F + 0.45)), "view_points": []},
        {"object_id": 99, "position": h((5.5, 2.0, F + 0.5)), "view_points": []},  # not in semantic.txt
        {"object_id": "5", "position": h((4.8, 3.0, F + 0.45))},  # the same instance again
        {"object_id": 7, "position": h((5.4, 0.5, F + 3.5)),  # a view point one storey up
         "view_points": [{"agent_state": {"position": h((5.4, 1.2, F + 3.0))}, "iou": 0.1}]},
    ]
    data = episode_data(episode={"goals": goals, "object_category": "chair"}, goals_by_category={})
    ep = load_hm3d_episode(write_episode(tmp_path / "e.json.gz", data), root, out_dir=tmp_path / "o")
    assert [g.semantic_id for g in ep.goals] == [5, None]
    assert np.allclose(ep.scenario.objects[1].center, [5.5, 2.0]) and np.allclose(ep.scenario.objects[1].size[:2], 0.3)
    assert any("99" in w and "not in" in w for w in ep.warnings)
    assert any("not on the start floor" in w for w in ep.warnings)


def test_select_episode_by_id_and_index(tmp_path):
    root, _, _ = make_scene(tmp_path)
    data = episode_data()
    second = dict(data["episodes"][0], episode_id="42", start_position=h((2.3, 3.5, F)))
    data["episodes"].append(second)
    f = write_episode(tmp_path / "two.json.gz", data)
    by_id = load_hm3d_episode(f, root, episode_id="42", out_dir=tmp_path / "a")
    assert np.allclose(by_id.scenario.start.xy, [2.3, 3.5])
    assert load_hm3d_episode(f, root, index=1, out_dir=tmp_path / "b").episode_id == "42"
    with pytest.raises(Hm3dError, match="no episode with episode_id"):
        load_hm3d_episode(f, root, episode_id="nope")
    with pytest.raises(Hm3dError, match="out of range"):
        load_hm3d_episode(f, root, index=5)


# ---------------------------------------------------------------------------------------------
# Errors name the file and the field.

def test_malformed_episode_files(tmp_path):
    root, _, _ = make_scene(tmp_path)
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(b"this is not gzip")
    with pytest.raises(Hm3dError, match=r"bad\.json\.gz.*not a gzip file"):
        load_hm3d_episode(bad, root)
    bad.write_bytes(gzip.compress(b'{"episodes": [')[:-6])
    with pytest.raises(Hm3dError, match="corrupt gzip"):
        load_hm3d_episode(bad, root)
    bad.write_bytes(gzip.compress(b'{"episodes": ['))
    with pytest.raises(Hm3dError, match="not valid JSON"):
        load_hm3d_episode(bad, root)
    bad.write_bytes(gzip.compress(b"[1, 2]"))
    with pytest.raises(Hm3dError, match="top level must be a JSON object"):
        load_hm3d_episode(bad, root)
    with pytest.raises(Hm3dError, match="episode file not found"):
        load_hm3d_episode(tmp_path / "missing.json.gz", root)
    f = write_episode(tmp_path / "val.json.gz", {"episodes": [], "category_to_task_category_id": {}})
    with pytest.raises(Hm3dError, match="content/<scene>.json.gz"):
        load_hm3d_episode(f, root)
    with pytest.raises(Hm3dError, match=r"e\.json\.gz: episodes: missing required field"):
        load_hm3d_episode(write_episode(tmp_path / "e.json.gz", {"goals_by_category": {}}), root)


@pytest.mark.parametrize("change, pattern", [
    (lambda d: d["episodes"][0].pop("start_position"), r"episodes\[0\]\.start_position: missing required field"),
    (lambda d: d["episodes"][0].update(start_rotation=[0, 0, 1]),
     r"episodes\[0\]\.start_rotation: expected a list of 4"),
    (lambda d: d["episodes"][0].update(start_rotation=[0, 0, 0, 0]), r"episodes\[0\]\.start_rotation: .*zero norm"),
    (lambda d: d["episodes"][0].pop("scene_id"), r"episodes\[0\]\.scene_id: missing required field"),
    (lambda d: d["episodes"][0].pop("object_category"), r"episodes\[0\]\.object_category: missing required field"),
    (lambda d: d["episodes"][0].update(object_category="spaceship"), r"episodes\[0\]\.object_category: 'spaceship'"),
    (lambda d: d["episodes"][0].update(scene_id="hm3d/val/00002-Nope/Nope.basis.glb"),
     r"episodes\[0\]\.scene_id: scene file 'hm3d/val/00002-Nope/Nope.basis.glb' not found"),
    (lambda d: d.update(goals_by_category={}), r"goals_by_category\['TestScene.basis.glb_chair'\]: missing"),
    (lambda d: d["goals_by_category"]["TestScene.basis.glb_chair"][0].pop("object_id"),
     r"goals_by_category\['TestScene.basis.glb_chair'\]\[0\]\.object_id: missing required field"),
    (lambda d: d["goals_by_category"]["TestScene.basis.glb_chair"][0].update(position=[1, "a", 2]),
     r"\[0\]\.position: expected a list of 3 finite numbers"),
    (lambda d: d["goals_by_category"]["TestScene.basis.glb_chair"][0]["view_points"][0].pop("agent_state"),
     r"\[0\]\.view_points\[0\]\.agent_state: missing required field"),
    (lambda d: d["episodes"][0].update(start_position=h((4.8, 3.0, F))),
     r"converted scenario is invalid.*inside objects"),
])
def test_missing_or_bad_fields(tmp_path, change, pattern):
    root, _, _ = make_scene(tmp_path)
    data = episode_data()
    change(data)
    f = write_episode(tmp_path / "ep.json.gz", data)
    with pytest.raises(Hm3dError, match=pattern) as err:
        load_hm3d_episode(f, root)
    assert str(err.value).startswith(str(f) + ": ")


@pytest.mark.parametrize("line, pattern", [
    ('x,FFFFFF,"wall",0', r"line 3: id: not an integer"),
    ('10,GGGGGG,"wall",0', r"line 3: color: expected 6 hex digits"),
    ('10,FFFFFF,"wall"', r"line 3: expected 4 comma-separated fields"),
    ('10,FFFFFF,"wall",zero', r"line 3: region: not an integer"),
    ('1,FFFFFF,"wall",0', r"line 3: id: duplicate instance id 1"),
])
def test_bad_semantic_txt_lines(tmp_path, line, pattern):
    root, ep_file, d = make_scene(tmp_path)
    txt = d / "TestScene.semantic.txt"
    lines = semantic_txt_text().splitlines()
    txt.write_text("\n".join(lines[:2] + [line] + lines[2:]) + "\n")
    with pytest.raises(Hm3dError, match=r"TestScene\.semantic\.txt: " + pattern):
        load_hm3d_episode(ep_file, root)


def test_semantic_txt_header_and_quoted_commas(tmp_path):
    p = tmp_path / "s.semantic.txt"
    p.write_text('1,FFFFFF,"wall",0\n')
    with pytest.raises(Hm3dError, match=r"s\.semantic\.txt: line 1: expected the header"):
        read_semantic_txt(p)
    p.write_text('HM3D Semantic Annotations\n3,#00ff10,"door, window frame",-1\n\n')
    inst = read_semantic_txt(p)
    assert inst[3].color == (0, 255, 16) and inst[3].raw_category == "door, window frame" and inst[3].region == -1


def test_missing_or_unreadable_semantic_files(tmp_path):
    root, ep_file, d = make_scene(tmp_path)
    (d / "TestScene.semantic.glb").write_bytes(b"garbage" * 20)
    with pytest.raises(Hm3dError, match=r"TestScene\.semantic\.glb: open3d could not read"):
        load_hm3d_episode(ep_file, root)
    (d / "TestScene.semantic.glb").unlink()
    with pytest.raises(Hm3dError, match=r"TestScene\.semantic\.glb: semantic mesh not found"):
        load_hm3d_episode(ep_file, root)
    V, T, _, _ = scene_geometry()
    write_glb(d / "TestScene.semantic.glb", V, T)  # geometry without colours
    with pytest.raises(Hm3dError, match="neither vertex colours nor a readable base-colour texture"):
        load_hm3d_episode(ep_file, root)
    (d / "TestScene.semantic.txt").unlink()
    with pytest.raises(Hm3dError, match=r"TestScene\.semantic\.txt: semantic annotation file not found"):
        load_hm3d_episode(ep_file, root)


def test_scene_id_prefix_and_relative_resolution(tmp_path):
    root, _, _ = make_scene(tmp_path)
    data = episode_data(episode={"scene_id": "data/scene_datasets/" + SCENE_ID})
    ep = load_hm3d_episode(write_episode(tmp_path / "p.json.gz", data), root, out_dir=tmp_path / "o")
    assert ep.scene_path == root / SCENE_ID
    # Without scenes_dir the scene_id is tried relative to the episode file's folder.
    f = write_episode(root / "ep.json.gz", episode_data())
    assert load_hm3d_episode(f, out_dir=tmp_path / "o2").scene_path == root / SCENE_ID
