"""Scenario primitives -> one triangle mesh with per-triangle labels, and CPU ray casting.

Used by the scene generator (visibility checks), the `oracle` world model and tests. The mesh is
built from exactly the primitives that the Drake scene renders (scenes.geometry).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from scenes.geometry import Primitive, scene_primitives
from scenes.scenario import Scenario


@dataclasses.dataclass(kw_only=True)
class LabelledMesh:
    vertices: np.ndarray  # (V, 3) float64, world frame
    triangles: np.ndarray  # (T, 3) int32
    category_ids: np.ndarray  # (T,) int32
    instance_ids: np.ndarray  # (T,) int32 (-1 = structure / hazard)
    colors: np.ndarray  # (T, 3) float32 in [0, 1]


def _primitive_mesh(p: Primitive) -> o3d.geometry.TriangleMesh:
    if p.shape == "box":
        m = o3d.geometry.TriangleMesh.create_box(*p.size)
        m.translate(-np.asarray(p.size) / 2)
    elif p.shape == "cylinder":
        m = o3d.geometry.TriangleMesh.create_cylinder(radius=p.size[0], height=p.size[1], resolution=16)
    elif p.shape == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(radius=p.size[0], resolution=10)
    elif p.shape == "mesh":
        m = o3d.io.read_triangle_mesh(p.mesh_path)
        if len(m.triangles) == 0:
            raise ValueError(f"mesh {p.mesh_path!r} has no triangles")
    else:
        raise ValueError(f"unknown primitive shape {p.shape!r}")
    m.transform(p.X_WG)
    return m


def build_mesh(prims: list[Primitive]) -> LabelledMesh:
    verts, tris, cats, insts, cols = [], [], [], [], []
    offset = 0
    for p in prims:
        if not p.visual:  # a collision-only proxy is never seen
            continue
        m = _primitive_mesh(p)
        v = np.asarray(m.vertices)
        t = np.asarray(m.triangles, dtype=np.int32)
        verts.append(v)
        tris.append(t + offset)
        cats.append(np.full(len(t), p.category_id, np.int32))
        insts.append(np.full(len(t), p.instance, np.int32))
        cols.append(np.tile(np.asarray(p.color, np.float32), (len(t), 1)))
        offset += len(v)
    return LabelledMesh(vertices=np.concatenate(verts), triangles=np.concatenate(tris),
                        category_ids=np.concatenate(cats), instance_ids=np.concatenate(insts),
                        colors=np.concatenate(cols))


def scenario_mesh(sc: Scenario) -> LabelledMesh:
    return build_mesh(scene_primitives(sc))


@dataclasses.dataclass(kw_only=True)
class RayHits:
    t_hit: np.ndarray  # (N,) distance along the (unit) ray, inf = no hit
    category_id: np.ndarray  # (N,) int32, 0 = no hit
    instance_id: np.ndarray  # (N,) int32, -1 = no hit / structure
    normal: np.ndarray  # (N, 3)
    color: np.ndarray  # (N, 3) float32


class SceneRaycaster:
    """open3d RaycastingScene over a labelled mesh."""

    def __init__(self, mesh: LabelledMesh):
        self.mesh = mesh
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                                  o3d.core.Tensor(mesh.triangles.astype(np.uint32)))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Casts rays; directions need not be unit (t_hit is then in units of |d|)."""
        origins = np.asarray(origins, np.float32).reshape(-1, 3)
        directions = np.asarray(directions, np.float32).reshape(-1, 3)
        rays = o3d.core.Tensor(np.concatenate([origins, directions], axis=1))
        ans = self._scene.cast_rays(rays)
        t = ans["t_hit"].numpy().astype(np.float64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        idx = np.where(hit, prim, 0)
        cat = np.where(hit, self.mesh.category_ids[idx], 0).astype(np.int32)
        inst = np.where(hit, self.mesh.instance_ids[idx], -1).astype(np.int32)
        col = np.where(hit[:, None], self.mesh.colors[idx], 0).astype(np.float32)
        return RayHits(t_hit=t, category_id=cat, instance_id=inst,
                       normal=ans["primitive_normals"].numpy(), color=col)

    def render(self, K: np.ndarray, X_WC: np.ndarray, width: int, height: int,
               min_depth: float = 0.0, max_depth: float = np.inf):
        """Pinhole render in Drake's camera convention (x right, y down, z forward).

        Returns (depth (H, W) float32 metres along the optical axis with 0 = invalid,
        labels (H, W) int32, rgb (H, W, 3) uint8, instance (H, W) int32).
        """
        u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        rays_C = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        R, p = X_WC[:3, :3], X_WC[:3, 3]
        d_W = rays_C.reshape(-1, 3) @ R.T  # z-component in C is 1, so t_hit = depth
        hits = self.cast(np.broadcast_to(p, d_W.shape), d_W)
        depth = hits.t_hit.reshape(height, width)
        valid = np.isfinite(depth) & (depth >= min_depth) & (depth <= max_depth)
        depth = np.where(valid, depth, 0.0).astype(np.float32)
        labels = np.where(valid, hits.category_id.reshape(height, width), 0).astype(np.int32)
        inst = np.where(valid, hits.instance_id.reshape(height, width), -1).astype(np.int32)
        rgb = (np.where(valid[..., None], hits.color.reshape(height, width, 3), 0) * 255).astype(np.uint8)
        return depth, labels, rgb, inst
