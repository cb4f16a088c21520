"""Named evaluation suites and their manifests: the fixed episode lists every variant runs.

    manifest = build_manifest("occlusion")            # seeds 0-49 of the occlusion family
    write_manifest(manifest, out / "manifest.json")   # once; every later run reuses it
    episodes = select_episodes(load_manifest(out / "manifest.json"), 20)

An episode is (scenario, start, target): ``scenario`` is ``"FAMILY:SEED"`` (the procedural
generator, deterministic by (family, seed)), a scenario file path (a folder suite), or
``"hm3d:FILE#INDEX"`` (an HM3D/Habitat ObjectNav episode, see below). The manifest
stores each episode's start pose, target and instruction, plus a hash of the scene geometry, so
that a later run (another variant, a resumed run, another machine) provably sees the same
episodes: the runner applies the manifest's start and target and records an error if the scene
no longer hashes the same (the generator or the file changed). A procedural suite's manifest also
records the generator version (``scenes.generator.GENERATOR_VERSION``) and the seed purpose
(``scenes.seeds``: evaluation 0-999 unless another purpose is asked for); reusing one made by
another generator version for ``--resume`` is an error (the scenes differ).

Suites (:data:`SUITES`): ``objectnav`` (the apartment family; ``apartment`` is an alias),
``occlusion``, ``unknown_risk``, ``homes`` (issue 15: hint-free multi-room homes, "find a <target>",
500 steps): :data:`DEFAULT_EPISODES` seeds each (0-49; homes 0-99), or the seeds given.
A folder of scenario YAML files is a suite named after the folder (one episode per file, sorted
by name). ``hm3d:EPISODES.json.gz`` lists the episodes of a habitat-lab ObjectNav-v1 episode file
(fields as ``scenes/hm3d.py`` reads them); HM3D is licensed and not shipped, so a missing file is
a clear :class:`SuiteError`. The runner loads each HM3D episode with ``scenes.hm3d.load_hm3d_episode``
(scene files relative to ``scripts/evaluate.py --hm3d-scenes DIR``) and runs it like any other
(``evaluation.episode.sim_world``); its ``scene_sha`` is empty (the scan is not hashed).

Everything here is a pure function of its inputs except the ``write``/``load`` helpers; errors are
:class:`SuiteError` (a ``ValueError``) whose message names the file and the field.
"""

import dataclasses
import hashlib
import json
import math
from pathlib import Path

MANIFEST_FORMAT = 2  # 2 adds generator_version and purpose; format 1 (generator version 1) still loads
DEFAULT_EPISODES = 50
# Named procedural suites -> generator family.
SUITES = {"objectnav": "apartment", "apartment": "apartment", "occlusion": "occlusion",
          "unknown_risk": "unknown_risk", "homes": "homes"}
# homes (issue 15): 100 seeds by default, the size of the study it was made for.
DEFAULT_SEEDS = {name: tuple(range(100 if name == "homes" else DEFAULT_EPISODES)) for name in SUITES}
HM3D_PREFIX = "hm3d:"
SCENARIO_SUFFIXES = (".yaml", ".yml")


class SuiteError(ValueError):
    """A suite or manifest was rejected; the message says which and why."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Episode:
    """One episode of a suite (the unit every variant runs once)."""

    episode_id: str  # unique within the suite, e.g. "occlusion_0007"
    scenario: str  # "FAMILY:SEED" | scenario file path | "hm3d:FILE#INDEX"
    start_xy: tuple[float, float]  # m, world frame
    start_yaw_deg: float  # counter-clockwise about +z
    target: str  # the goal category as the scenario names it
    instruction: str | None = None  # the scenario's instruction (None: the target alone)
    max_steps: int = 500  # the scenario's step budget (a run's --max-steps overrides it)
    scene_sha: str = ""  # geometry hash (scene_hash); "" = not checked (HM3D)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SuiteManifest:
    """The fixed episode list of a suite, written once per output folder."""

    suite: str  # "objectnav" | "occlusion" | "unknown_risk" | "homes" | folder name | "hm3d"
    source: str  # how the list was made, e.g. "generator family occlusion, seeds 0-49"
    episodes: tuple[Episode, ...]
    format: int = MANIFEST_FORMAT
    # scenes.generator.GENERATOR_VERSION the episodes were generated with; None: no generated
    # episodes (a folder or HM3D suite). Format-1 manifests predate it: version 1.
    generator_version: int | None = None
    # scenes.seeds purpose of the seeds ("evaluation" | "calibration" | "training"); None: not a
    # procedural suite, or a format-1 manifest.
    purpose: str | None = None


# --------------------------------------------------------------------------------------------
# Seeds and scene identity.

def parse_seeds(text: str) -> list[int]:
    """"0-9,12,20-24" -> [0..9, 12, 20..24] (order kept, duplicates dropped)."""
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise SuiteError(f"bad seed list {text!r}: expected e.g. '0-49' or '0,3,7-9' "
                             "(non-negative integers, ranges low-high)") from None
    if any(s < 0 for s in out):
        raise SuiteError(f"bad seed list {text!r}: seeds must be >= 0")
    if not out:
        raise SuiteError(f"bad seed list {text!r}: no seeds")
    return list(dict.fromkeys(out))


def format_seeds(seeds) -> str:
    """[0, 1, 2, 5] -> "0-2,5" (inverse of parse_seeds for sorted unique lists)."""
    seeds = list(seeds)
    parts, i = [], 0
    while i < len(seeds):
        j = i
        while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
            j += 1
        parts.append(str(seeds[i]) if i == j else f"{seeds[i]}-{seeds[j]}")
        i = j + 1
    return ",".join(parts)


def scene_hash(sc) -> str:
    """Hash of a scenario's world (floor, rooms, walls, objects, hazards, success distance):
    the start, target, instruction, name and step budget are the episode's, not the scene's."""
    doc = {k: getattr(sc, k) for k in ("floor", "rooms", "walls", "objects", "hazards", "success_distance")}
    text = json.dumps(_plain(doc), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(x):
    if dataclasses.is_dataclass(x):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float):
        return round(x, 9)
    return x


def episode_of(episode_id: str, scenario_spec: str, sc) -> Episode:
    """The manifest entry of a loaded scenario."""
    return Episode(episode_id=episode_id, scenario=scenario_spec,
                   start_xy=(float(sc.start.xy[0]), float(sc.start.xy[1])),
                   start_yaw_deg=float(sc.start.yaw_deg), target=sc.target, instruction=sc.instruction,
                   max_steps=int(sc.max_steps), scene_sha=scene_hash(sc))


# --------------------------------------------------------------------------------------------
# Building manifests.

def is_suite_name(suite: str) -> bool:
    return suite in SUITES or suite.startswith(HM3D_PREFIX) or Path(suite).is_dir()


def build_manifest(suite: str, seeds=None, purpose: str = "evaluation") -> SuiteManifest:
    """The manifest of a named suite (seeds: None = the suite's default list; every seed must lie
    in the range of ``purpose``, scenes/seeds.py), a folder of scenario files, or an HM3D episode
    file ("hm3d:FILE"). Generates / loads every scenario."""
    if suite.startswith(HM3D_PREFIX):
        if seeds is not None:
            raise SuiteError("--seeds applies to the procedural suites only (an HM3D suite is its episode file)")
        return _hm3d_manifest(Path(suite[len(HM3D_PREFIX):]))
    if suite in SUITES:
        seeds = list(DEFAULT_SEEDS[suite] if seeds is None else seeds)
        return _family_manifest(suite, seeds, purpose)
    if Path(suite).is_dir():
        if seeds is not None:
            raise SuiteError("--seeds applies to the procedural suites only (a folder suite is its files)")
        return _folder_manifest(Path(suite))
    raise SuiteError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}, a folder of scenario files, "
                     f"or {HM3D_PREFIX}EPISODES.json.gz")


def _family_manifest(suite: str, seeds: list[int], purpose: str = "evaluation") -> SuiteManifest:
    from scenes.generator import GENERATOR_VERSION, GenerationError, generate  # evaluation may call the generator
    from scenes.seeds import SeedRangeError, check_seeds

    fam = SUITES[suite]
    try:
        check_seeds(seeds, purpose)
    except SeedRangeError as e:
        raise SuiteError(f"suite {suite}: {e}") from None
    episodes = []
    for s in seeds:
        try:
            sc = generate(fam, int(s))
        except (GenerationError, ValueError) as e:
            raise SuiteError(f"suite {suite}: seed {s}: {e}") from None
        episodes.append(episode_of(f"{fam}_{int(s):04d}", f"{fam}:{int(s)}", sc))
    return SuiteManifest(suite=suite, source=f"generator family {fam}, seeds {format_seeds(seeds)}",
                         episodes=tuple(episodes), generator_version=GENERATOR_VERSION, purpose=purpose)


def _folder_manifest(folder: Path) -> SuiteManifest:
    from scenes.scenario import ScenarioError, load_scenario

    files = sorted(p for p in folder.iterdir() if p.suffix in SCENARIO_SUFFIXES and p.is_file())
    if not files:
        raise SuiteError(f"suite folder {folder}: no scenario files (*.yaml)")
    episodes = []
    for p in files:
        try:
            sc = load_scenario(p)
        except ScenarioError as e:
            raise SuiteError(f"suite folder {folder}: {e}") from None
        episodes.append(episode_of(p.stem, str(p.resolve()), sc))
    return SuiteManifest(suite=folder.resolve().name, source=f"scenario files in {folder.resolve()}",
                         episodes=tuple(episodes))


def _hm3d_manifest(path: Path) -> SuiteManifest:
    from scenes import categories
    from scenes.hm3d import Hm3dError, habitat_quat_to_yaw, habitat_to_world, hm3d_category_id, read_episode_file

    if not path.is_file():
        raise SuiteError(f"HM3D episode file not found: {path} (HM3D is licensed and not shipped with this "
                         "project; point hm3d:FILE at a habitat-lab ObjectNav-v1 content file, e.g. "
                         "objectnav_hm3d_v1/val/content/<scene>.json.gz)")
    try:
        data = read_episode_file(path)
    except Hm3dError as e:
        raise SuiteError(str(e)) from None
    eps = data.get("episodes")
    if not isinstance(eps, list) or not eps:
        raise SuiteError(f"{path}: episodes: missing or empty (a split index file such as val.json.gz holds "
                         "none; the episodes are in content/<scene>.json.gz)")
    episodes = []
    for i, ep in enumerate(eps):
        where = f"{path}: episodes[{i}]"
        try:
            pos, q, cat = ep["start_position"], ep["start_rotation"], ep["object_category"]
            xy = habitat_to_world([float(v) for v in pos])[:2]
            yaw = math.degrees(habitat_quat_to_yaw([float(v) for v in q]))
        except (KeyError, TypeError, ValueError) as e:
            raise SuiteError(f"{where}: missing or malformed start_position / start_rotation / "
                             f"object_category ({type(e).__name__}: {e})") from None
        target = categories.canonical_name(str(cat))
        if target is None:
            cid = hm3d_category_id(str(cat))
            target = categories.by_id(cid).name if cid else None
        if target is None:
            raise SuiteError(f"{where}.object_category: {cat!r} maps to no object category of this project")
        episodes.append(Episode(episode_id=f"hm3d_{ep.get('episode_id', i)}", scenario=f"{HM3D_PREFIX}{path.resolve()}#{i}",
                                start_xy=(float(xy[0]), float(xy[1])), start_yaw_deg=yaw, target=target,
                                instruction=f"find a {str(cat).replace('_', ' ')}"))
    ids = [e.episode_id for e in episodes]
    if len(set(ids)) != len(ids):
        episodes = [dataclasses.replace(e, episode_id=f"hm3d_{i:05d}") for i, e in enumerate(episodes)]
    return SuiteManifest(suite="hm3d", source=f"HM3D ObjectNav episode file {path.resolve()}",
                         episodes=tuple(episodes))


def select_episodes(manifest: SuiteManifest, n: int | None = None) -> list[Episode]:
    """The first n episodes of the manifest (all with None)."""
    if n is None:
        return list(manifest.episodes)
    if n < 1:
        raise SuiteError(f"--episodes must be >= 1 (got {n})")
    if n > len(manifest.episodes):
        raise SuiteError(f"--episodes {n}: the suite {manifest.suite!r} has only {len(manifest.episodes)} "
                         "episodes in its manifest")
    return list(manifest.episodes[:n])


# --------------------------------------------------------------------------------------------
# (De)serialisation.

def manifest_to_json(m: SuiteManifest) -> str:
    doc = dict(format=m.format, suite=m.suite, source=m.source, generator_version=m.generator_version,
               purpose=m.purpose,
               episodes=[dict(episode_id=e.episode_id, scenario=e.scenario, start_xy=list(e.start_xy),
                              start_yaw_deg=e.start_yaw_deg, target=e.target, instruction=e.instruction,
                              max_steps=e.max_steps, scene_sha=e.scene_sha) for e in m.episodes])
    return json.dumps(doc, indent=1) + "\n"


_EPISODE_FIELDS = {f.name: f for f in dataclasses.fields(Episode)}


def manifest_from_json(text: str, file: str = "<string>") -> SuiteManifest:
    """Parses a manifest; every error names the file and the field."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise SuiteError(f"{file}: not valid JSON: {e}") from None
    if not isinstance(doc, dict):
        raise SuiteError(f"{file}: a manifest must be a JSON object")
    fmt = doc.get("format")
    if fmt not in (1, MANIFEST_FORMAT) or isinstance(fmt, bool):
        raise SuiteError(f"{file}: format: expected {MANIFEST_FORMAT} (or the older 1; got {fmt!r})")
    for key in ("suite", "source"):
        if not isinstance(doc.get(key), str) or not doc[key]:
            raise SuiteError(f"{file}: {key}: expected a non-empty string (got {doc.get(key)!r})")
    eps = doc.get("episodes")
    if not isinstance(eps, list) or not eps:
        raise SuiteError(f"{file}: episodes: expected a non-empty list")
    known = {"format", "suite", "source", "episodes"} | ({"generator_version", "purpose"} if fmt >= 2 else set())
    unknown = set(doc) - known
    if unknown:
        raise SuiteError(f"{file}: unknown keys {sorted(unknown)}")
    version, purpose = doc.get("generator_version"), doc.get("purpose")
    if fmt >= 2:
        if version is not None and not (isinstance(version, int) and not isinstance(version, bool) and version >= 1):
            raise SuiteError(f"{file}: generator_version: expected a positive integer or null (got {version!r})")
        if purpose is not None and purpose not in _purposes():
            raise SuiteError(f"{file}: purpose: expected one of {', '.join(_purposes())} or null (got {purpose!r})")
    episodes = []
    for i, e in enumerate(eps):
        where = f"{file}: episodes[{i}]"
        if not isinstance(e, dict):
            raise SuiteError(f"{where}: expected a JSON object")
        extra = set(e) - set(_EPISODE_FIELDS)
        if extra:
            raise SuiteError(f"{where}: unknown keys {sorted(extra)}")
        try:
            xy = e["start_xy"]
            if not (isinstance(xy, list) and len(xy) == 2 and all(_is_num(v) for v in xy)):
                raise SuiteError(f"{where}.start_xy: expected [x, y] (got {xy!r})")
            if not _is_num(e["start_yaw_deg"]):
                raise SuiteError(f"{where}.start_yaw_deg: expected a number (got {e['start_yaw_deg']!r})")
            for key in ("episode_id", "scenario", "target"):
                if not isinstance(e[key], str) or not e[key]:
                    raise SuiteError(f"{where}.{key}: expected a non-empty string (got {e[key]!r})")
            inst = e.get("instruction")
            if inst is not None and not isinstance(inst, str):
                raise SuiteError(f"{where}.instruction: expected a string or null (got {inst!r})")
            steps = e.get("max_steps", 500)
            if not (isinstance(steps, int) and not isinstance(steps, bool) and steps > 0):
                raise SuiteError(f"{where}.max_steps: expected a positive integer (got {steps!r})")
            sha = e.get("scene_sha", "")
            if not isinstance(sha, str):
                raise SuiteError(f"{where}.scene_sha: expected a string (got {sha!r})")
        except KeyError as k:
            raise SuiteError(f"{where}.{k.args[0]}: missing required field") from None
        episodes.append(Episode(episode_id=e["episode_id"], scenario=e["scenario"],
                                start_xy=(float(xy[0]), float(xy[1])), start_yaw_deg=float(e["start_yaw_deg"]),
                                target=e["target"], instruction=inst, max_steps=steps, scene_sha=sha))
    ids = [e.episode_id for e in episodes]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise SuiteError(f"{file}: episodes: duplicate episode_id {dup}")
    if fmt == 1:  # written before versions were recorded: generated episodes are generator version 1
        version = 1 if any(_is_generated(e.scenario) for e in episodes) else None
    return SuiteManifest(suite=doc["suite"], source=doc["source"], episodes=tuple(episodes), format=MANIFEST_FORMAT,
                         generator_version=version, purpose=purpose)


def _purposes() -> tuple[str, ...]:
    from scenes.seeds import PURPOSES

    return tuple(PURPOSES)


def _is_generated(scenario: str) -> bool:
    """A "FAMILY:SEED" episode of the procedural generator."""
    fam, sep, seed = scenario.partition(":")
    return bool(sep) and fam in set(SUITES.values()) and seed.isdigit()


def version_mismatch(m: SuiteManifest) -> str | None:
    """Why the manifest's generated episodes are not this checkout's (None: they are, or it has none)."""
    from scenes.generator import GENERATOR_VERSION

    if m.generator_version is None or m.generator_version == GENERATOR_VERSION:
        return None
    return (f"the manifest was made by scene generator version {m.generator_version}, this checkout's generator "
            f"is version {GENERATOR_VERSION} (its scenes differ)")


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def write_manifest(m: SuiteManifest, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(manifest_to_json(m))
    tmp.replace(path)  # atomic: a reader never sees half a manifest


def load_manifest(path: Path) -> SuiteManifest:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise SuiteError(f"{path}: cannot read manifest: {e.strerror}") from None
    return manifest_from_json(text, str(path))


def resolve_manifest(out_dir: Path, suite: str | None, seeds=None, *, manifest_path: Path | None = None,
                     resume: bool = False, purpose: str = "evaluation") -> tuple[SuiteManifest, str]:
    """The manifest a run uses, written to OUT/manifest.json if it is not there yet.

    - ``manifest_path`` given: that manifest (copied to OUT/manifest.json; an existing, different
      OUT/manifest.json is an error).
    - OUT/manifest.json exists and matches the request (same suite; with ``seeds``, every requested
      episode in it): reused as is, so every variant run into OUT sees the same episodes.
    - otherwise built from (suite, seeds) and written. A mismatching OUT/manifest.json (another
      suite, missing seeds, another generator version or seed purpose) is an error with ``resume``
      (the results there refer to it) and is replaced without. A given ``manifest_path`` of another
      generator version is always an error (its scenes cannot be regenerated here).

    Returns (manifest, what was done: "given" | "reused" | "built" | "replaced").
    """
    out_dir = Path(out_dir)
    here = out_dir / "manifest.json"
    if manifest_path is not None:
        m = load_manifest(manifest_path)
        why = version_mismatch(m)
        if why:
            raise SuiteError(f"--manifest {manifest_path}: {why}; use a new --out and build the manifest "
                             "afresh (--suite), or run it with the code of that version")
        if suite and suite != m.suite and not (Path(suite).is_dir() and Path(suite).resolve().name == m.suite):
            raise SuiteError(f"--manifest {manifest_path} is for suite {m.suite!r}, not {suite!r}")
        if here.exists() and Path(manifest_path).resolve() != here.resolve():
            if load_manifest(here) != m:
                raise SuiteError(f"{here} exists and differs from --manifest {manifest_path}; "
                                 "use another --out")
        if not here.exists():
            write_manifest(m, here)
        return m, "given"
    if suite is None:
        if here.exists():
            old = load_manifest(here)
            why = version_mismatch(old)
            if why:
                raise SuiteError(f"{here}: {why}; use a new --out, or give --suite (without --resume) to "
                                 "regenerate the manifest")
            return old, "reused"
        raise SuiteError("no --suite given and no manifest.json in the output folder")
    if here.exists():
        old = load_manifest(here)
        why = _mismatch(old, suite, seeds, purpose)
        if why is None:
            return old, "reused"
        if resume:
            raise SuiteError(f"{here}: {why}; the results there were run on it. Use a new --out, "
                             "or drop --resume to regenerate the manifest and start afresh")
    m = build_manifest(suite, seeds, purpose)
    existed = here.exists()
    write_manifest(m, here)
    return m, "replaced" if existed else "built"


def _mismatch(m: SuiteManifest, suite: str, seeds, purpose: str = "evaluation") -> str | None:
    name = Path(suite).resolve().name if Path(suite).is_dir() and suite not in SUITES else suite
    if suite.startswith(HM3D_PREFIX):
        name = "hm3d"
    if m.suite != name:
        return f"the manifest is for suite {m.suite!r}, not {name!r}"
    why = version_mismatch(m)
    if why:
        return why
    if suite in SUITES and m.purpose is not None and m.purpose != purpose:
        return f"the manifest's seeds are for {m.purpose}, not {purpose}"
    if seeds is not None and suite in SUITES:
        fam = SUITES[suite]
        have = {e.episode_id for e in m.episodes}
        missing = [s for s in seeds if f"{fam}_{int(s):04d}" not in have]
        if missing:
            return f"the manifest ({m.source}) lacks seeds {format_seeds(sorted(missing))}"
    return None


def manifest_for_seeds(m: SuiteManifest, suite: str, seeds) -> list[Episode]:
    """The manifest's episodes for the requested seeds, in the requested order (named suites)."""
    if seeds is None or suite not in SUITES:
        return list(m.episodes)
    by_id = {e.episode_id: e for e in m.episodes}
    fam = SUITES[suite]
    return [by_id[f"{fam}_{int(s):04d}"] for s in seeds]
