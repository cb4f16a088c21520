"""Procedural scene generator: deterministic by (family, seed), writes scenario files.

Families (:data:`FAMILIES`):

- ``apartment``: 2-5 typed rooms from a BSP split of a rectangle (6-14 m per side), closed outer
  walls, one door (a >= 1.0 m clear gap) in every split wall, furniture of plausible sizes chosen
  by room type, placed with its back to a wall or in the open, no overlaps, doorways clear; one
  goal category is the target; the start pose is on the ground-truth grid, navigable and looks
  into open space.
- ``occlusion``: 1-3 rooms furnished the same way, plus an occluder set-up hiding the single
  target instance from the start camera (behind a free-standing sofa, divider, shelf, cabinet or
  desk, sometimes with a plant beside it; in the gap behind a sofa pulled from the wall; in a
  corner nook closed by a divider; next to a cabinet / shelf / desk seen along the wall): at most :data:`HIDDEN_MAX_FRACTION` of the target's surface samples are visible
  (ray cast with :class:`scenes.mesh.SceneRaycaster` from the Go2 head camera), while with the
  furniture removed at least :data:`EXPOSED_MIN_FRACTION` would be visible (so "hidden" means
  occluded by furniture, not out of view or behind a wall). The target is 2-6 m geodesic away.
- ``unknown_risk``: an occlusion scene plus a hazard (pit or clutter) that is hidden from the
  start camera behind furniture and lies within 1.5 m of every hazard-free shortest path.
- ``homes`` (issue 15): hint-free multi-room ObjectNav episodes (:mod:`scenes.generator.homes`):
  3-6 typed rooms of 50-120 m² in all (the same BSP layout and >= 1.0 m doors), furnished by the
  room recipes plus 1-3 free-standing occluders (sofa, desk, shelf, cabinet, divider) tried per
  room of 10 m² or more, each 0.8 m from the walls and from other furniture; a single target
  instance placed by the recipe of its room type (toilet in a bathroom, bed in a bedroom, ...)
  or, for half the small targets, in an occlusion set-up of that room that no doorway of the room
  sees (``homes.BEHIND_P``). The target category (uniform over the goal categories) and a coin
  are drawn once per seed (``homes.seed_choices``); the coin makes the target hidden from the
  start camera (at most :data:`HIDDEN_MAX_FRACTION` of its surface samples seen: behind
  furniture, a wall or out of view) with probability 0.75, else in view (at least 5 % seen). The
  start has a uniform yaw in [0, 360), is 3-15 m geodesic from the success region and reaches it
  at the footprint radius + 3 cm too (``homes.PATH_MARGIN``, so that the independent 2 cm lattice
  check agrees); the instruction is only "find a <target>" (no room or landmark hint, as HM3D
  ObjectNav); 500 steps.

Every scene is solvable on the ground-truth grid at the Go2's footprint (``scenes.grid``: the
circumscribed radius of the 0.70 x 0.31 m box, so the robot may turn anywhere on the way): a
candidate whose success region, a room, or the start's way to the target needs a narrower gap is
rejected (counted as ``checks.FOOTPRINT_UNREACHABLE``) and the seed retried. Rejection sampling
uses one ``numpy.random.Generator`` seeded from ``[family_index, seed]``; retries draw from the
same stream (MAX_ATTEMPTS at most), so a (family, seed) pair always yields the same scenario.

**Versions.** :data:`GENERATOR_VERSION` names the generator's output: any change that alters a
scene for some (family, seed) is a new version. ``generate`` attaches a :class:`GeneratorInfo`
(``scenario.generator``: family, seed, version, attempts, rejections) to every scene it returns;
evaluation manifests record the version beside each scene's hash. History (BUILD_NOTES.md,
"Footprint and generator versions"):

- 1: the ground-truth grid inflated by 0.35 m (distance transform between cell centres); the
  results in docs/results/ (up to commit 862b055).
- 2: the grid at the footprint's circumscribed radius (0.383 m), clearance computed exactly per
  primitive footprint (issue 13).

All placement rules live in this package and nowhere else: the navigator must never import it
(evaluation scripts call :func:`generate` and read the resulting scenario files only).
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from scenes.generator import checks
from scenes.generator.apartment import gen_apartment
from scenes.generator.constants import MAX_ATTEMPTS, ROBOT_RADIUS
from scenes.generator.homes import gen_homes, seed_choices
from scenes.generator.occlusion import gen_occlusion
from scenes.scenario import Scenario, dump_scenario, parse_scenario

# Append only: a family's index seeds its random stream, so reordering would change every scene.
FAMILIES = ("apartment", "occlusion", "unknown_risk", "homes")
GENERATOR_VERSION = 2  # bump whenever a change alters any generated scene (see the history above)


class GenerationError(RuntimeError):
    """No scene satisfying the family's constraints was found within MAX_ATTEMPTS."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class GeneratorInfo:
    """How ``generate`` made a scene (``scenario.generator``; not part of the scenario file)."""

    family: str
    seed: int
    version: int  # GENERATOR_VERSION
    robot_radius: float  # m, the footprint radius the solvability checks used
    attempts: int  # attempts drawn for this seed, the accepted one included
    rejected: tuple[tuple[str, int], ...] = ()  # (reason, attempts) counted by checks.reject

    def rejected_for(self, reason: str) -> int:
        return dict(self.rejected).get(reason, 0)


def generate(family: str, seed: int) -> Scenario:
    """The scenario of a family for a seed (deterministic: same inputs, same scenario), with its
    :class:`GeneratorInfo` as ``.generator``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be >= 0 (got {seed})")
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    name = f"{family}_{seed:04d}"
    counts: collections.Counter = collections.Counter()
    token = checks._REJECTS.set(counts)
    # homes: the target category and the target-hidden coin are drawn once per seed, so that a
    # rejected attempt does not redraw them (a redraw would favour what is easier to satisfy).
    fixed = seed_choices(rng) if family == "homes" else {}
    try:
        for attempt in range(1, MAX_ATTEMPTS + 1):
            if family == "apartment":
                sc = gen_apartment(rng, name)
            elif family == "homes":
                sc = gen_homes(rng, name, **fixed)
            else:
                sc = gen_occlusion(rng, name, with_hazard=family == "unknown_risk")
            if sc is None:
                continue
            text = dump_scenario(sc)
            out = parse_scenario(text)  # validates; equal to sc by construction
            if out != sc:
                raise AssertionError(f"{name}: scenario does not round-trip")
            info = GeneratorInfo(family=family, seed=seed, version=GENERATOR_VERSION, robot_radius=ROBOT_RADIUS,
                                 attempts=attempt, rejected=tuple(sorted(counts.items())))
            object.__setattr__(out, "_generator", info)
            return out
    finally:
        checks._REJECTS.reset(token)
    raise GenerationError(f"{name}: no valid scene in {MAX_ATTEMPTS} attempts")
