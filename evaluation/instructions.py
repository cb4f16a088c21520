"""Instruction conditions of an evaluation (issue 15: measure what a landmark hint is worth).

The suites' manifests carry each episode's instruction as its generator wrote it: the homes family
names the target only ("find a chair", as HM3D ObjectNav), the occlusion and apartment families
add a room or landmark phrase to about two thirds of theirs. An evaluation may override it, per
run, with one of :data:`INSTRUCTION_MODES`:

- ``manifest``: the manifest's instruction, unchanged (the default; no condition in the key);
- ``plain``: the target only, "find a <target>";
- ``hinted``: "find the <target> near the <landmark>", the landmark being the furniture object
  (``recipes.LANDMARKS``, not of the target's category) nearest to the target instance nearest
  the start, within :data:`HINT_RADIUS_M`; an episode without one keeps the plain instruction
  (counted by :func:`hint_landmark` returning None).

This is evaluation code: it reads the scenario to phrase the instruction, and the navigator
receives nothing but the instruction text.
"""

from __future__ import annotations

import math

from scenes.generator.homes import homes_instruction
from scenes.generator.recipes import LANDMARKS, say

INSTRUCTION_MODES = ("manifest", "plain", "hinted")
# m, the farthest a landmark may stand from the target's centre (the generators' own rule).
HINT_RADIUS_M = 2.0


def plain_instruction(target: str) -> str:
    """ "find a <target>" (the target category only): the homes family's own phrasing."""
    return homes_instruction(target)


def _target_instance(scenario):
    objs = scenario.target_objects()
    if not objs:
        raise ValueError(f"scenario {scenario.name!r}: no object of the target category {scenario.target!r}")
    sx, sy = scenario.start.xy
    return min(objs, key=lambda o: math.hypot(o.center[0] - sx, o.center[1] - sy))


def hint_landmark(scenario) -> str | None:
    """The category the hinted instruction names, or None when no landmark stands within
    HINT_RADIUS_M of the target instance nearest the start."""
    t = _target_instance(scenario)
    best = None
    for o in scenario.objects:
        if o is t or o.category == scenario.target or o.category not in LANDMARKS:
            continue
        d = math.hypot(o.center[0] - t.center[0], o.center[1] - t.center[1])
        if d <= HINT_RADIUS_M and (best is None or d < best[0]):
            best = (d, o.category)
    return None if best is None else best[1]


def hinted_instruction(scenario) -> str:
    """ "find the <target> near the <landmark>", or the plain instruction without a landmark."""
    lm = hint_landmark(scenario)
    if lm is None:
        return plain_instruction(scenario.target)
    return f"find the {say(scenario.target)} near the {say(lm)}"


def instruction_for(mode: str, scenario) -> str:
    """The instruction of ``scenario`` (its target and start already applied) under ``mode``."""
    if mode == "manifest":
        return scenario.instruction
    if mode == "plain":
        return plain_instruction(scenario.target)
    if mode == "hinted":
        return hinted_instruction(scenario)
    raise ValueError(f"unknown instruction mode {mode!r}; known: {', '.join(INSTRUCTION_MODES)}")
