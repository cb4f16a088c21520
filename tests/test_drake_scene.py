"""Scenario primitives -> Drake geometry (scenes/drake_scene.py)."""

import textwrap

import numpy as np
import pytest
from pydrake.geometry import Box, Mesh, RenderLabel, Role
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from scenes import categories
from scenes.drake_scene import AddScene
from scenes.geometry import scene_primitives
from scenes.scenario import load_scenario, parse_scenario

SCENE = textwrap.dedent("""
    format: 1
    name: drake_scene_test
    target: sofa
    start: {xy: [1.0, 1.0], yaw_deg: 0}
    floor: {min: [0, 0], max: [6, 4]}
    walls:
      - {start: [0, 0], end: [6, 0]}
      - {start: [6, 0], end: [6, 4]}
    objects:
      - {category: sofa, center: [3.0, 3.0], size: [2.0, 0.9, 0.8]}
      - {category: cabinet, center: [5.0, 1.0], size: [0.5, 0.5, 1.0]}
    hazards:
      - {kind: pit, center: [2.0, 2.0], size: [0.6, 0.6]}
      - {kind: clutter, center: [4.0, 2.0], size: [0.4, 0.4]}
""")


def _build(sc):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.02), builder)
    dut = AddScene(plant, sc)
    plant.Finalize()
    return dut, plant, scene_graph


def test_every_primitive_is_registered_with_its_category_label():
    sc = parse_scenario(SCENE)
    prims = scene_primitives(sc)
    dut, plant, scene_graph = _build(sc)
    inspector = scene_graph.model_inspector()
    world = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    visual = inspector.GetGeometries(world, Role.kPerception)
    assert len(visual) == len(prims)
    assert len(inspector.GetGeometries(world, Role.kIllustration)) == len(prims)
    for gid in visual:
        props = inspector.GetPerceptionProperties(gid)
        label = props.GetProperty("label", "id")
        assert label == RenderLabel(dut.category_of(gid))
        rgba = props.GetProperty("phong", "diffuse")
        assert 0.0 <= rgba.r() <= 1.0
    assert {dut.category_of(g) for g in visual} == {
        categories.FLOOR, categories.PIT, categories.CLUTTER, categories.WALL,
        categories.id_of("sofa"), categories.id_of("cabinet")}


def test_collision_geometry_only_where_requested():
    sc = parse_scenario(SCENE)
    prims = scene_primitives(sc)
    dut, plant, scene_graph = _build(sc)
    inspector = scene_graph.model_inspector()
    world = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    collision = inspector.GetGeometries(world, Role.kProximity)
    assert len(collision) == sum(p.collision for p in prims) == len(dut.collision)
    cats = {dut.category_of(g) for g in collision}
    assert categories.FLOOR not in cats and categories.PIT not in cats
    assert categories.CLUTTER in cats and categories.WALL in cats
    # Poses and sizes come straight from the primitives.
    by_name = {p.name: p for p in prims}
    for gid in collision:
        p = by_name[dut.name_of(gid)]
        np.testing.assert_allclose(inspector.GetPoseInFrame(gid).GetAsMatrix4(), p.X_WG, atol=1e-12)
        shape = inspector.GetShape(gid)
        if p.shape == "box":
            assert isinstance(shape, Box)
            np.testing.assert_allclose([shape.width(), shape.depth(), shape.height()], p.size)


def test_mesh_objects_use_a_drake_mesh(tmp_path):
    (tmp_path / "cube.obj").write_text(textwrap.dedent("""
        v -0.2 -0.2 0.0
        v 0.2 -0.2 0.0
        v 0.2 0.2 0.0
        v -0.2 0.2 0.0
        v -0.2 -0.2 0.5
        v 0.2 -0.2 0.5
        v 0.2 0.2 0.5
        v -0.2 0.2 0.5
        f 1 3 2
        f 1 4 3
        f 5 6 7
        f 5 7 8
        f 1 2 6
        f 1 6 5
        f 2 3 7
        f 2 7 6
        f 3 4 8
        f 3 8 7
        f 4 1 5
        f 4 5 8
    """))
    text = SCENE.replace("size: [0.5, 0.5, 1.0]}", "size: [0.4, 0.4, 0.5], mesh: cube.obj}")
    (tmp_path / "scene.yaml").write_text(text)
    sc = load_scenario(tmp_path / "scene.yaml")
    dut, plant, scene_graph = _build(sc)
    inspector = scene_graph.model_inspector()
    meshes = [g for g in dut.labels if isinstance(inspector.GetShape(g), Mesh)]
    assert len(meshes) == 2  # visual + collision
    assert all(dut.category_of(g) == categories.id_of("cabinet") for g in meshes)


def test_finalized_plant_is_rejected():
    sc = parse_scenario(SCENE)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.02), builder)
    plant.Finalize()
    with pytest.raises(RuntimeError, match="finalized"):
        AddScene(plant, sc)
