"""Issue 5 acceptance: on the hand-made scene where the cat hides behind a sofa whose north end is
open, `full` with the `oracle` world model sees the cat earlier than `no_imagination`.

Deterministic: the oracle ray-casts the true scene and `fixed:0.1` latency is counted in
simulated time, so the two step counts are reproducible (measured here: 54 vs 56 after issue 13's
event-order and footprint changes; 56 vs 69 before them).

Since issue 14 the value-map policy explores frontier waypoints only (NavigatorParams
explore_candidates = "frontiers"); with that, no_imagination already walks to the open side and
sees the cat at step 54, as early as full@oracle: on this scene imagination no longer helps the
observation navigator. The test keeps the mechanism check in the setting the scene was built for
(explore_candidates = "all": any reachable lattice point may be a waypoint).
"""

import dataclasses

from pathlib import Path

from evaluation.episode import EpisodeConfig, navigator_config_for_variant, run_episode
from scenes.scenario import load_scenario

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "builtin" / "cat_behind_sofa_open_side.yaml"


def test_full_with_oracle_reveals_the_hidden_side_earlier_than_no_imagination():
    sc = load_scenario(SCENE)
    def all_candidates(cfg):
        return dataclasses.replace(cfg, navigator=dataclasses.replace(cfg.navigator, explore_candidates="all"))

    base = run_episode(sc, EpisodeConfig(variant="no_imagination", max_steps=100,
                                         navigator=all_candidates(navigator_config_for_variant("no_imagination"))))
    full_cfg = all_candidates(navigator_config_for_variant("full", world_model="oracle", latency="fixed:0.1"))
    full = run_episode(sc, EpisodeConfig(variant="full", world_model="oracle", latency="fixed:0.1", max_steps=100,
                                         navigator=full_cfg))
    assert base["message"] == "" and full["message"] == ""
    assert full["first_target_sighting_step"] > 0 and base["first_target_sighting_step"] > 0
    assert full["first_target_sighting_step"] < base["first_target_sighting_step"]
    assert full["triggers"] >= 1 and full["faults"] == {}
