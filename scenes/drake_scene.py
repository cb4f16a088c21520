"""Scenario -> Drake geometry: every scene primitive welded to the world of a MultibodyPlant.

The shapes come from :func:`scenes.geometry.scene_primitives` (the one source of shapes, shared
with the ray-casting mesh and the ground-truth grid), so what the RGB-D sensor renders, what
open3d ray-casts and what the grid forbids always agree.

Each primitive gets
- a visual geometry with an illustration role (Meshcat, coloured by category) and a perception
  role (the render engine) whose render label is the category id, so label images carry
  category ids (SCENARIO_FORMAT.md); none when ``Primitive.visual`` is false (the collision-only
  proxies of an HM3D scene, which are never drawn);
- a collision geometry when ``Primitive.collision`` is true (walls, objects, clutter). The floor
  and pit bottoms have none: the Go2 base moves on a planar joint and never needs them.

The returned :class:`SceneGeometryIds` maps every registered geometry id to its category id and
primitive name, which the ground-truth monitor uses to classify contacts.
"""

import dataclasses
import hashlib
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    GeometryId,
    GeometryInstance,
    IllustrationProperties,
    Mesh,
    PerceptionProperties,
    RenderLabel,
    Rgba,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant

from scenes.geometry import Primitive, obj_text, scene_primitives
from scenes.scenario import Scenario

# Friction between the robot body and the scene: a plastic shell sliding on painted walls.
SCENE_FRICTION = CoulombFriction(static_friction=0.3, dynamic_friction=0.3)


@dataclasses.dataclass(kw_only=True)
class SceneGeometryIds:
    """What AddScene registered. Keys are ``GeometryId`` objects (hashable)."""

    # Every registered geometry (visual and collision) -> (category id, primitive name).
    labels: dict = dataclasses.field(default_factory=dict)
    # Collision geometries only, same values.
    collision: dict = dataclasses.field(default_factory=dict)
    # The primitives that were registered, in registration order.
    primitives: list = dataclasses.field(default_factory=list)

    def category_of(self, geometry_id: GeometryId) -> int:
        """Category id of a scene geometry; 0 (unknown) for a geometry that is not the scene's."""
        entry = self.labels.get(geometry_id)
        return 0 if entry is None else int(entry[0])

    def name_of(self, geometry_id: GeometryId) -> str:
        entry = self.labels.get(geometry_id)
        return "" if entry is None else entry[1]


def primitive_shape(p: Primitive) -> Shape:
    """The Drake shape of a primitive (the shape's own frame is centred as Primitive.X_WG says)."""
    if p.shape == "box":
        return Box(*p.size)
    if p.shape == "cylinder":
        return Cylinder(radius=p.size[0], length=p.size[1])
    if p.shape == "sphere":
        return Sphere(p.size[0])
    if p.shape == "mesh":
        if p.mesh_path is None or not Path(p.mesh_path).is_file():
            raise ValueError(f"primitive {p.name}: mesh file not found: {p.mesh_path!r}")
        return Mesh(str(p.mesh_path), 1.0)
    raise ValueError(f"primitive {p.name}: unknown shape {p.shape!r}")


def _visual_instance(p: Primitive, shape: Shape, perception_role: bool = True) -> GeometryInstance:
    instance = GeometryInstance(RigidTransform(np.asarray(p.X_WG, float)), shape, f"{p.name}/visual")
    rgba = Rgba(*p.color, 1.0)
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", rgba)
    instance.set_illustration_properties(illustration)
    if perception_role:
        perception = PerceptionProperties()
        perception.AddProperty("phong", "diffuse", rgba)
        perception.AddProperty("label", "id", RenderLabel(int(p.category_id)))
        instance.set_perception_properties(perception)
    return instance


def merged_mesh_file(prims: list[Primitive], cache_dir: str | Path | None = None) -> Path:
    """One Wavefront OBJ of the primitives' triangles (the open3d mesh that scenes.mesh ray-casts),
    in world coordinates. Named by a hash of its content in ``cache_dir`` (default: a folder under
    the system temp dir) and written atomically, so parallel workers share files safely."""
    from scenes.mesh import build_mesh  # noqa: PLC0415 - open3d is only needed here

    m = build_mesh(prims)
    text = obj_text(m.vertices, m.triangles)
    folder = Path(cache_dir) if cache_dir else Path(tempfile.gettempdir()) / "schrodinger_nav_meshes"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{hashlib.sha1(text.encode()).hexdigest()[:20]}.obj"
    if not path.is_file():
        fd, tmp = tempfile.mkstemp(dir=folder, suffix=".obj.tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path


def AddScene(plant: MultibodyPlant, scenario: Scenario,
             prims: list[Primitive] | None = None, merge_perception: bool = False) -> SceneGeometryIds:
    """Registers the scenario's primitives on ``plant`` (before Finalize), welded to the world.

    ``prims`` defaults to ``scene_primitives(scenario)``; pass a list to reuse one already built.
    The plant must be registered with a SceneGraph.

    ``merge_perception``: the perception role (what the render engine draws) goes to ONE mesh per
    category instead of one shape per primitive (mesh primitives stay as they are). Label and
    depth images are the same; per-primitive colour shades are lost, so use it with the
    sensor's label-shaded colour. It cuts the renderer's draw calls ~5x, which is most of a
    pass's cost on a CPU renderer. Illustration (Meshcat) and collision geometry stay per
    primitive.
    """
    if plant.is_finalized():
        raise RuntimeError("AddScene: the plant is already finalized")
    prims = scene_primitives(scenario) if prims is None else list(prims)
    ids = SceneGeometryIds(primitives=prims)
    world = plant.world_body()
    merged = defaultdict(list)
    for p in prims:
        shape = primitive_shape(p)
        X_WG = RigidTransform(np.asarray(p.X_WG, float))
        merge = merge_perception and p.shape != "mesh" and p.visual
        if merge:
            merged[int(p.category_id)].append(p)
        if p.visual:
            vid = plant.RegisterVisualGeometry(world, _visual_instance(p, shape, perception_role=not merge))
            ids.labels[vid] = (int(p.category_id), p.name)
        if p.collision:
            cid = plant.RegisterCollisionGeometry(world, X_WG, shape, f"{p.name}/collision",
                                                  SCENE_FRICTION)
            ids.labels[cid] = (int(p.category_id), p.name)
            ids.collision[cid] = (int(p.category_id), p.name)
    for cat, group in sorted(merged.items()):
        name = f"merged_perception/{cat}"
        instance = GeometryInstance(RigidTransform(), Mesh(str(merged_mesh_file(group)), 1.0), name)
        perception = PerceptionProperties()
        perception.AddProperty("phong", "diffuse", Rgba(*group[0].color, 1.0))
        perception.AddProperty("label", "id", RenderLabel(cat))
        instance.set_perception_properties(perception)
        ids.labels[plant.RegisterVisualGeometry(world, instance)] = (cat, name)
    return ids
