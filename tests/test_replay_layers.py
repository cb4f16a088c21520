"""Issue 17 item 4: the HTML replay plays the navigator's layers at their decisions' times.

Reads the recording back out of the written page (the set_animation command Meshcat embeds) and
checks every drawn decision's visibility window: hidden from frame 0, visible exactly from its
decision's frame until the next drawn decision's frame, the last one to the end, one at a time."""

import math
from pathlib import Path

import pytest

from diagrams.meshcat_viz import recorded_commands, visibility_tracks
from evaluation.episode import EpisodeConfig, run_episode
from scenes.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenes/builtin/cat_behind_sofa.yaml"
STEPS = 24
DECISION_PERIOD, DECISION_OFFSET = 0.5, 0.001  # NavigatorParams defaults
HISTORY_EVERY = 2  # NavigatorVizConfig default


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    html = tmp_path_factory.mktemp("replay_layers") / "episode.html"
    r = run_episode(load_scenario(SCENARIO), EpisodeConfig(variant="full", max_steps=STEPS, width=160, height=120),
                    record=str(html))
    assert r["outcome"] != "error", r
    return html.read_text(), r


def _visible_at(keys, frame):
    """The value of a discrete (step) track at ``frame``; None before its first key."""
    v = None
    for f, val in keys:
        if f <= frame:
            v = val
    return v


def test_each_decisions_layers_are_visible_from_its_time_to_the_next(replay):
    html, result = replay
    tracks, fps = visibility_tracks(html, "/drake/navigator/")
    assert fps == pytest.approx(20.0)
    layers = sorted(tracks)
    decisions = result["steps"]
    assert len(layers) == math.ceil(decisions / HISTORY_EVERY) >= 10
    # The k-th drawn layer belongs to decision HISTORY_EVERY * k, taken at 0.5 s * that + 1 ms.
    starts = [math.floor(fps * (DECISION_PERIOD * HISTORY_EVERY * k + DECISION_OFFSET)) for k in range(len(layers))]
    for k, path in enumerate(layers):
        keys = tracks[path]
        expect = ([(0, False)] if starts[k] > 0 else []) + [(starts[k], True)]
        if k + 1 < len(layers):
            expect.append((starts[k + 1], False))
        assert keys == expect, (path, keys, expect)
    # At every frame of the episode exactly one decision's layers are shown.
    last = int(fps * result["sim_time_s"])
    for frame in range(0, last + 1):
        shown = [p for p in layers if _visible_at(tracks[p], frame)]
        assert len(shown) == 1, (frame, shown)
        assert shown[0] == layers[min(frame // int(fps * DECISION_PERIOD * HISTORY_EVERY), len(layers) - 1)]


def test_each_drawn_decision_has_its_own_layers(replay):
    html, _ = replay
    paths = {c["path"] for c in recorded_commands(html, ("set_object",)) if c["path"].startswith("/drake/navigator/")}
    layers = sorted({p.split("/")[3] for p in paths})
    assert len(layers) >= 10
    for name in layers:
        for part in ("occupancy", "candidates"):
            assert f"/drake/navigator/{name}/{part}" in paths, (name, part)
    # After the look-around turn the selector sets waypoints; imagination adds its futures.
    assert sum(f"/drake/navigator/{n}/waypoint" in paths for n in layers) >= 1
    assert any(f"/drake/navigator/{n}/imagined" in paths for n in layers)
