"""Scenario file loading: the format of SCENARIO_FORMAT.md and every rejection it lists."""

from pathlib import Path

import pytest

from scenes import categories
from scenes.scenario import (ScenarioError, dump_scenario, load_scenario, parse_scenario,
                             save_scenario)

BUILTIN = Path(__file__).resolve().parent.parent / "scenes" / "builtin"

BASE = """\
format: 1
name: tiny_room
target: cat
start: {xy: [1.0, 1.0], yaw_deg: 0}
walls:
  - {start: [0, 0], end: [5, 0]}
  - {start: [5, 0], end: [5, 4]}
  - {start: [5, 4], end: [0, 4]}
  - {start: [0, 4], end: [0, 0]}
objects:
  - {category: sofa, center: [3.0, 2.0], size: [2.0, 0.9, 0.8]}
  - {category: cat, center: [3.0, 3.0], size: [0.45, 0.2, 0.3]}
hazards:
  - {kind: pit, center: [4.0, 0.8], size: [0.6, 0.6]}
"""


def _err(text, tmp_path=None, name="bad.yaml"):
    if tmp_path is not None:
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
    else:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(text, "bad.yaml")
    return info.value


def test_base_loads_with_defaults():
    sc = parse_scenario(BASE)
    assert sc.max_steps == 500
    assert sc.success_distance == 1.0
    assert sc.walls[0].height == 2.5 and sc.walls[0].thickness == 0.1
    assert sc.floor_rect() == ((0.0, 0.0), (5.0, 4.0))  # default: bounding box of the walls
    assert sc.target_category.id == 7
    assert len(sc.target_objects()) == 1


def test_builtin_scenarios_load_and_round_trip(tmp_path):
    files = sorted(BUILTIN.glob("*.yaml"))
    assert files
    for f in files:
        sc = load_scenario(f)
        out = tmp_path / f.name
        save_scenario(sc, out)
        again = load_scenario(out)
        assert again == sc
        assert dump_scenario(again) == dump_scenario(sc)


def test_synonym_target_accepted():
    sc = parse_scenario(BASE.replace("target: cat", "target: couch"))
    assert sc.target_category.name == "sofa"


@pytest.mark.parametrize("text, key, value", [
    # unknown key (top level and nested)
    (BASE.replace("target: cat", "target: cat\ncolour: red"), "colour", "red"),
    (BASE.replace("size: [2.0, 0.9, 0.8]}", "size: [2.0, 0.9, 0.8], weight: 3}"), "objects[0].weight", 3),
    # wrong type
    (BASE.replace("max_steps", "x") if False else BASE + "max_steps: many\n", "max_steps", "many"),
    (BASE.replace("center: [3.0, 2.0]", "center: [3.0, two]"), "objects[0].center[1]", "two"),
    (BASE.replace("start: {xy: [1.0, 1.0], yaw_deg: 0}", "start: [1, 1]"), "start", [1, 1]),
    # unknown category (object and target)
    (BASE.replace("category: sofa", "category: spaceship"), "objects[0].category", "spaceship"),
    (BASE.replace("target: cat", "target: unicorn"), "target", "unicorn"),
    # degenerate sizes
    (BASE.replace("size: [2.0, 0.9, 0.8]", "size: [2.0, 0.0, 0.8]"), "objects[0].size[1]", 0.0),
    (BASE.replace("size: [0.6, 0.6]", "size: [0.6, -1]"), "hazards[0].size[1]", -1),
    (BASE.replace("{start: [0, 0], end: [5, 0]}", "{start: [0, 0], end: [5, 0], height: 0}"),
     "walls[0].height", 0),
    (BASE.replace("{start: [0, 0], end: [5, 0]}", "{start: [1, 1], end: [1, 1]}"), "walls[0].end", [1.0, 1.0]),
    (BASE.replace("size: [2.0, 0.9, 0.8]", "size: [2.0, 0.9]"), "objects[0].size", [2.0, 0.9]),
    # start inside an obstacle / a pit / outside the floor
    (BASE.replace("xy: [1.0, 1.0]", "xy: [3.0, 2.0]"), "start.xy", [3.0, 2.0]),
    (BASE.replace("xy: [1.0, 1.0]", "xy: [4.0, 0.8]"), "start.xy", [4.0, 0.8]),
    (BASE.replace("xy: [1.0, 1.0]", "xy: [9.0, 1.0]"), "start.xy", [9.0, 1.0]),
    (BASE.replace("xy: [1.0, 1.0]", "xy: [0.02, 1.0]"), "start.xy", [0.02, 1.0]),
    # target category absent from the scene
    (BASE.replace("target: cat", "target: bed"), "target", "bed"),
    # others
    (BASE.replace("kind: pit", "kind: lava"), "hazards[0].kind", "lava"),
    (BASE.replace("name: tiny_room", "name: Tiny Room"), "name", "Tiny Room"),
    (BASE.replace("format: 1", "format: 2"), "format", 2),
])
def test_rejections_name_file_key_and_value(text, key, value):
    e = _err(text)
    assert e.file == "bad.yaml"
    assert e.key_path == key, str(e)
    assert e.value == value, str(e)
    msg = str(e)
    assert msg.startswith("bad.yaml: ") and key in msg and repr(value) in msg


def test_rejection_from_file_names_the_file(tmp_path):
    e = _err(BASE.replace("category: sofa", "category: spaceship"), tmp_path)
    assert str(tmp_path / "bad.yaml") in str(e)


@pytest.mark.parametrize("text", ["", "- a\n- b\n", "format: [1\n", "::: {", "null\n", "42\n"])
def test_garbage_is_rejected_cleanly(text):
    _err(text)


def test_missing_file_and_missing_mesh(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.yaml")
    text = BASE.replace("size: [2.0, 0.9, 0.8]}", "size: [2.0, 0.9, 0.8], mesh: meshes/none.obj}")
    e = _err(text, tmp_path)
    assert e.key_path == "objects[0].mesh"


def test_nothing_half_loaded_on_save(tmp_path):
    sc = parse_scenario(BASE)
    sc.objects[0].size[0] = -1.0
    with pytest.raises(ScenarioError):
        save_scenario(sc, tmp_path / "x.yaml")
    assert not (tmp_path / "x.yaml").exists()


def test_category_table_is_the_spec():
    assert categories.id_of("chair") == 1 and categories.id_of("backpack") == 20
    assert categories.id_of("pit") == 40 and categories.id_of("clutter") == 41
    assert categories.by_name("fridge").name == "refrigerator"
    assert categories.by_name("Garbage Can").name == "trash_can"
    assert categories.by_name("potted plant").name == "plant"
    assert set(categories.goal_names()) >= {"chair", "bed", "plant", "toilet", "tv_monitor", "sofa"}
    with pytest.raises(KeyError, match="known: "):
        categories.by_name("spaceship")
