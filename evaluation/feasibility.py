"""Which episodes a disc-shaped robot of a given radius can solve at all (issue 14 diagnostics).

The benchmark's ground truth (scenes.grid) lets the Go2's circumscribed disc (0.383 m) pass; the
navigator's planner keeps its inflation (0.433 m: + inflation_margin) from *observed* obstacles,
whose rasterised cells stand up to a cell proud of the true surfaces. A failure in a scene whose
success region is unreachable at the planner's radius is a planner-clearance failure, which no
choice of goals fixes. This module reports, per episode of a results folder, the geodesic
distance from the start to the success region on the ground-truth grid rebuilt at several robot
radii (inf = unreachable at that radius) next to each variant's failure class.
"""

import dataclasses
import math
from pathlib import Path

from evaluation.inspect import load_results, scenario_of_result
from evaluation.suites import load_manifest
from scenes.grid import build_nav_grid
from scenes.ground_truth import GroundTruth

# Radii (m): the ground truth's disc (circumscribed 0.383), the planner's inflation (0.433), and
# that plus one 0.05 m cell of rasterisation on each obstacle (0.483).
DEFAULT_RADII = (0.383, 0.433, 0.483)


@dataclasses.dataclass(kw_only=True)
class EpisodeFeasibility:
    episode_id: str
    geodesic_m: dict  # radius (str, m) -> geodesic start -> success region (inf = unreachable)
    classes: dict  # "variant/world_model" -> failure class


def feasibility(results_dir, radii=DEFAULT_RADII) -> list[EpisodeFeasibility]:
    d = Path(results_dir)
    manifest = load_manifest(d / "manifest.json")
    results = load_results(d)
    by_ep: dict = {}
    for r in results:
        by_ep.setdefault(r.get("episode_id"), {})[f"{r.get('variant')}/{r.get('world_model')}"] = \
            r.get("failure_class", r.get("outcome", "?"))
    out = []
    for ep in manifest.episodes:
        sc = scenario_of_result(d, {"episode_id": ep.episode_id, "key": ep.episode_id, "variant": ""}, manifest)
        geo = {}
        for radius in radii:
            g = GroundTruth.build(sc, build_nav_grid(sc, robot_radius=radius))
            geo[f"{radius:g}"] = float(g.geodesic_to_success(sc.start.xy))
        out.append(EpisodeFeasibility(episode_id=ep.episode_id, geodesic_m=geo, classes=by_ep.get(ep.episode_id, {})))
    return out


def feasibility_table(rows: list[EpisodeFeasibility]) -> str:
    """Markdown: per radius, how many episodes are unreachable, and the failure classes there."""
    if not rows:
        return "no episodes\n"
    radii = list(rows[0].geodesic_m)
    groups = sorted({g for r in rows for g in r.classes})
    lines = ["| radius (m) | episodes unreachable | " + " | ".join(f"{g}: failed there / failed" for g in groups) + " |",
             "|---|---|" + "---|" * len(groups)]
    for rad in radii:
        bad = [r for r in rows if not math.isfinite(r.geodesic_m[rad])]
        cells = []
        for g in groups:
            failed = [r for r in rows if r.classes.get(g, "success") != "success"]
            there = [r for r in bad if r.classes.get(g, "success") != "success"]
            cells.append(f"{len(there)} / {len(failed)}")
        lines.append(f"| {rad} | {len(bad)} of {len(rows)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
