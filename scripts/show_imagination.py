#!/usr/bin/env python3
"""Shows one imagination decision at a scenario's start view (paper Fig. "3DGS generation and fusion").

    .venv/bin/python scripts/show_imagination.py --scenario scenes/builtin/cat_behind_sofa.yaml \\
        --world-model oracle --out fig.png [--json out.json] [--seed 0] [--width 640]

Renders the start frame with the ray caster (camera = scenario start + models/go2/go2.yaml mount,
B on the floor under the base centre), runs the occluder sampler (clearance checked against the
ground-truth occupancy: a simulation shortcut for this figure), the world model and the
imagination pipeline, and writes the figure.  Observed Gaussians G_obs are the start frame
back-projected (stride 2, 5 cm voxels).

``--json`` schema (angles in radians, world frame, categories by name):

    {"occluder": {"category", "center_xy", "radius", "d_c", "theta_min", "theta_max"} | null,
     "trajectories": [{"kind": "L"|"R"|"U", "valid": bool, "reason": str,
                       "poses": [{"p_W": [x, y, z], "yaw": rad, "pitch": rad}, ...]}],
     "futures": [{"kind", "scale", "overlap", "accepted", "reason", "num_gaussians",
                  "labels": {category: count}}]}

(pose yaw = heading of the optical axis, pitch > 0 looks down; scale is null if none was found.)
"""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from evaluation.cli import ArgumentParser, UsageError, check_world_model, fail, load_scenario_arg  # noqa: E402

PROG = "show_imagination.py"


def occupancy_from_nav_grid(nav):
    """The GT nav grid as the navigator's OccupancyMap (blocked -> OCCUPIED, pit -> NEGATIVE)."""
    from scenes import categories
    from systems.types import FREE, NEGATIVE, OCCUPIED, UNKNOWN, OccupancyMap

    cells = np.full(nav.blocked.shape, FREE, np.uint8)
    cells[~nav.floor] = UNKNOWN
    cells[nav.blocked > 0] = OCCUPIED
    cells[nav.hazard_kind == categories.PIT] = NEGATIVE
    return OccupancyMap(origin=tuple(nav.spec.origin), resolution=nav.spec.resolution, cells=cells,
                        explored=np.ones(cells.shape, bool), timestamp=0.0)


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True, help="scenario YAML file")
    ap.add_argument("--world-model", default="oracle", help="layout | oracle | noisy_oracle | none | remote")
    ap.add_argument("--out", required=True, help="output PNG")
    ap.add_argument("--json", default=None, help="optional JSON summary")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=None, help="render width (default: go2.yaml camera)")
    args = ap.parse_args(argv)
    try:  # the arguments, before any work (evaluation/cli.py: one line, exit 2)
        check_world_model(args.world_model)
        sc = load_scenario_arg(args.scenario)
    except UsageError as e:
        return fail(PROG, e)

    from scenes.grid import build_nav_grid
    from models.go2.params import load_go2_params
    from systems.imagination.config import ImaginationConfig
    from systems.imagination.pipeline import imagine_futures
    from systems.imagination.rendering import depth_to_gaussians
    from systems.imagination.imagination_viz import draw_imagination_figure, imagination_summary, render_start_frame
    from systems.imagination.occluder_sampler import SamplerParams, sample_trajectories
    from systems.imagination.world_models.registry import make_world_model

    cam = load_go2_params().camera
    width = cam.width if args.width is None else args.width
    height = int(round(cam.height * width / cam.width))
    frame, X_WB, caster = render_start_frame(sc, camera=cam, width=width, height=height)
    nav = build_nav_grid(sc)
    sr = sample_trajectories(frame, X_WB, occupancy_from_nav_grid(nav), SamplerParams())
    g_obs = depth_to_gaussians(frame.depth, frame.K, frame.X_WC, rgb=frame.rgb, labels=frame.labels,
                               stride=2, voxel=0.05)
    wm = make_world_model(args.world_model, None, scenario=caster)
    prompt = sc.instruction or f"find the {sc.target}"
    res = imagine_futures(frame, sr.trajectories, wm, g_obs, ImaginationConfig(), seed=args.seed, text_prompt=prompt)
    title = (f"{sc.name}: world model '{wm.name}'" + ("  (ORACLE, simulation-only upper bound)" if res.is_oracle else "")
             + f"  —  {res.reason}")
    draw_imagination_figure(args.out, sc, frame, sr, res, g_obs, title=title, nav_grid=nav)
    doc = imagination_summary(sr, res)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=1)
    for fut in res.futures:
        print(f"{fut.kind}: {'accepted' if fut.accepted else 'rejected'} ({fut.reason}) scale={fut.scale:.4g} "
              f"overlap={fut.overlap:.3f} n={fut.num_gaussians}")
    print(res.reason)
    return 0


if __name__ == "__main__":
    sys.exit(main())
