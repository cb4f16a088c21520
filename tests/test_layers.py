"""The import layers (BUILD_NOTES.md "Layout and import layers"): nothing imports upwards.

Layers, lowest first:
  0  the ground floor: ``models`` (the Go2 model and its parameters) and the modules directly
     under systems/ (Gaussians, voxel utilities, shared port types, numpy helpers);
  1  ``scenes`` (scenario schema, geometry, ground truth, the generator);
  2  the stages ``systems.<stage>`` (perception, imagination, decision, control, robot, sim);
  3  ``diagrams``;  4  ``evaluation``;  5  ``scripts``.
A module may import its own layer or lower ones, never a higher one. Between stages only the
edges in ``STAGE_DEPS`` are allowed (a DAG: no stage imports itself back through another).
Every import counts, also the ones inside functions.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("models", "systems", "scenes", "diagrams", "evaluation", "scripts")
STAGES = ("perception", "imagination", "decision", "control", "robot", "sim")
GROUND_FLOOR = {"gaussians", "image_codec", "nputil", "remote_http", "types", "voxels"}  # modules directly under systems/
# stage -> the stages it may import, each with the reason
STAGE_DEPS = {
    "perception": set(),
    "control": set(),
    "robot": {"control"},  # go2_sdk: the safety layer's command clamp and wall-clock watchdog
    "decision": {"control"},  # NavigationGoal / PlannerStatus: the selector's output is the planner's input
    "imagination": {"decision"},  # layout's object hypotheses: the language prior and instruction parser
    "sim": set(),
}
RANK = {"ground": 0, "scenes": 1, "stage": 2, "diagrams": 3, "evaluation": 4, "scripts": 5}


def layer_of(module: str) -> tuple[str, str]:
    """(layer, stage or '') of a dotted module name of this project."""
    parts = module.split(".")
    top = parts[0]
    if top == "models":
        return "ground", ""
    if top == "systems":
        if len(parts) == 1 or parts[1] in GROUND_FLOOR:
            return "ground", ""
        if parts[1] in STAGES:
            return "stage", parts[1]
        raise AssertionError(f"systems.{parts[1]} is neither a stage nor a ground-floor module")
    return top, ""


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, absolute dotted module) of every project import in the file, lazy ones included."""
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # `from systems.x import y` may import the submodule y: count the deeper name when it is one
            for a in node.names:
                deeper = f"{target}.{a.name}"
                out.append((node.lineno, deeper if _is_module(deeper) else target))
    return [(line, m) for line, m in out if m.split(".")[0] in PACKAGES]


def _is_module(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").exists() or (p / "__init__.py").exists()


def project_files():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def violations() -> list[str]:
    bad = []
    for path in project_files():
        me, my_stage = layer_of(module_name(path))
        for line, target in imports_of(path):
            if not _is_module(target) and not _is_module(target.rpartition(".")[0]):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {target}, which does not exist")
                continue
            other, stage = layer_of(target)
            where = f"{path.relative_to(ROOT)}:{line}: {module_name(path)} ({me}) imports {target} ({other})"
            if RANK[other] > RANK[me]:
                bad.append(where + " -- an upward import")
            elif me == other == "stage" and stage != my_stage and stage not in STAGE_DEPS[my_stage]:
                bad.append(where + f" -- stage {my_stage} may import only {sorted(STAGE_DEPS[my_stage]) or 'no other stage'}")
    return bad


def test_no_upward_imports():
    bad = violations()
    assert not bad, "import layer violations:\n" + "\n".join(bad)


def test_only_ground_floor_modules_directly_under_systems():
    direct = {p.stem for p in (ROOT / "systems").glob("*.py") if p.name != "__init__.py"}
    folders = {p.name for p in (ROOT / "systems").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert direct == GROUND_FLOOR, f"modules directly under systems/: {sorted(direct)}"
    assert folders == set(STAGES), f"packages under systems/: {sorted(folders)}"


def test_stage_dependencies_are_acyclic():
    seen, done = set(), set()

    def visit(s, path):
        assert s not in seen - done, f"stage import cycle: {' -> '.join(path + [s])}"
        if s in done:
            return
        seen.add(s)
        for t in STAGE_DEPS[s]:
            visit(t, path + [s])
        done.add(s)

    for s in STAGES:
        visit(s, [])


@pytest.mark.parametrize("source, expected", [
    ("from systems.perception.mapping import MapperConfig\n", "upward"),  # scenes -> stage
    ("from scenes.grid import NavGrid\n", None),
    ("def f():\n    from evaluation.metrics import spl\n", "upward"),  # lazy imports count
])
def test_the_checker_flags_an_upward_import(tmp_path, source, expected):
    """The checker itself: a scenes module that imports a stage (or evaluation) is flagged."""
    fake_root = tmp_path
    (fake_root / "scenes").mkdir()
    (fake_root / "scenes" / "__init__.py").write_text("")
    (fake_root / "scenes" / "grid.py").write_text("")
    (fake_root / "scenes" / "probe.py").write_text(source)
    for pkg in ("systems/perception", "evaluation"):
        (fake_root / pkg).mkdir(parents=True)
        (fake_root / pkg / "__init__.py").write_text("")
    (fake_root / "systems" / "__init__.py").write_text("")
    (fake_root / "systems" / "perception" / "mapping.py").write_text("")
    (fake_root / "evaluation" / "metrics.py").write_text("")
    globals()["ROOT"], old = fake_root, ROOT  # the checker reads the module-level ROOT
    try:
        bad = violations()
    finally:
        globals()["ROOT"] = old
    if expected is None:
        assert bad == []
    else:
        assert len(bad) == 1 and expected in bad[0] and "scenes/probe.py" in bad[0]
