"""The benchmark report of an output folder, built from its results.jsonl alone.

    paths = write_report(Path("out/occlusion"))   # summary.json, summary.md, report.md, plots/*.png

- ``summary.json``: {group: {sr, sr_ci95, spl, spl_ci95, dtg_m, collisions, hazard_rate,
  triggers_per_episode, latency_per_trigger_s, wait_ratio, waypoint_change_rate, n, n_error,
  outcomes, variant, world_model, condition, ...}} with group = ``variant`` (no world model) or
  ``variant@world_model``, plus ``[condition]`` for a non-default run condition (a noisy_oracle
  sweep point, a fixed latency); prefixed ``suite/`` when the results hold several suites.
  SR and SPL carry 95 % bootstrap confidence intervals (evaluation/summary.py). An episode
  recorded as ``error`` counts as a failure.
- ``report.md``: a Table-1-style table (method x SR / SPL / DTG), a Table-2-style ablation table
  per world model (full, n1, n5, beta02, beta08, no_E, no_S, no_R, no_imagination), the sweep
  table, every group with every metric, and the paper's published HM3D numbers in separate,
  clearly labelled columns and tables: never ranked together with ours. Variants without results
  show as "not run".
- ``plots/``: SR/SPL bars with CIs per group, SR vs world-model fidelity (the noisy_oracle
  sweep, if run), wait ratio vs latency per trigger (if an imagination variant ran).

Nothing here reads the manifest, the episode code or the simulator: the tables are a pure
function of the result lines (tested from a fixture).
"""

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from evaluation.failures import FAILURE_CLASSES, with_failure_classes
from evaluation.runner import json_safe, latest_results, read_results
from evaluation.summary import bootstrap_ci, episodes_to_resolve, markdown_table, mcnemar_exact_p, summarize

# ---- the paper's published numbers (HM3D; ../shared/seed, Tables 1 and 2) -------------------
PAPER_SOURCE = ("Schrödinger's Navigator (paper), HM3D ObjectNav in Habitat, GPT-4o + FlashWorld + GLEE; "
                "published numbers, not rerun here")
# (method, training-free, SR, SPL, DTG m); None = not reported.
PAPER_TABLE1 = (
    ("ZSON", False, 0.255, 0.126, None), ("PixNav", False, 0.379, 0.205, None),
    ("SPNet", False, 0.312, 0.101, None), ("SGM", False, 0.602, 0.308, None),
    ("ESC", True, 0.392, 0.223, None), ("VLFM", True, 0.525, 0.304, None),
    ("VoroNav", True, 0.420, 0.260, None), ("L3MVN", True, 0.504, 0.231, 4.43),
    ("TriHelper", True, 0.565, 0.253, 3.87), ("GAMap", True, 0.531, 0.260, None),
    ("InstructNav", True, 0.510, 0.187, 2.89), ("ImagineNav", True, 0.530, 0.238, None),
    ("ImagineNav++", True, 0.625, 0.328, None), ("BeliefMapNav", True, 0.614, 0.306, None),
    ("Schrödinger's Navigator (Ours)", True, 0.652, 0.311, 2.23),
)
# Table 2 rows by our variant name: (paper row, SR, trig/ep, lat/trig s, wait %, waypoint change %).
PAPER_TABLE2 = {
    "no_imagination": ("No Imagination", 0.553, 0.00, None, 0.0, None),
    "n1": ("Single Traj. (N=1)", 0.582, 4.31, 3.0, 7.2, 28.4),
    "n5": ("Dense Sampling (N=5)", 0.636, 4.18, 15.0, 30.8, 51.6),
    "beta02": ("Imagination-heavy (β=0.2)", 0.450, 4.36, 9.0, 22.9, 67.2),
    "beta08": ("Observation-heavy (β=0.8)", 0.604, 4.12, 9.0, 18.6, 30.5),
    "no_E": ("FAVM w/o Exploration E(g)", 0.615, 4.20, 9.0, 19.8, 40.8),
    "no_S": ("FAVM w/o Semantic S(g)", 0.599, 4.27, 9.0, 20.5, 38.4),
    "no_R": ("FAVM w/o Risk R(g)", 0.617, 4.19, 9.0, 19.3, 42.1),
    "full": ("Ours (N=3, β=0.5)", 0.652, 4.24, 9.0, 20.1, 46.8),
}
# Our Table-1 rows and their paper counterparts (Table 1 "Ours"; No Imagination from Table 2).
TABLE1_VARIANTS = ("random", "frontier", "no_imagination", "full")
PAPER_TABLE1_COUNTERPART = {"full": ("Ours (Table 1)", 0.652, 0.311, 2.23),
                            "no_imagination": ("No Imagination (Table 2)", 0.553, None, None)}
TABLE2_VARIANTS = ("no_imagination", "n1", "n5", "beta02", "beta08", "no_E", "no_S", "no_R", "full")
IMAGINATION_VARIANTS = ("full", "n1", "n5", "beta02", "beta08", "no_E", "no_S", "no_R")
NOT_RUN = "not run"
# The SR difference the resolution line sizes a suite for (the paper's ablations differ by 3.5-10 points).
RESOLVE_DELTA_SR = 0.05
# Fewer paired episodes than this and the paired table warns (issue 15).
MIN_PAIRED_N = 30


def group_label(r: dict) -> str:
    """``variant``, ``variant@world_model`` and ``...[condition]`` of a result line."""
    v = r.get("variant", "?")
    wm = r.get("world_model") or "none"
    name = v if wm == "none" else f"{v}@{wm}"
    cond = r.get("condition") or ""
    return f"{name}[{cond}]" if cond else name


def summarize_results(results: list[dict]) -> dict:
    """summary.json's content: one entry per group (module docstring), in a stable order."""
    results = latest_results([r for r in results if isinstance(r, dict)])
    suites = sorted({str(r.get("suite", "")) for r in results})
    multi = len(suites) > 1
    labelled, meta = [], {}
    for r in results:
        label = group_label(r)
        if multi:
            label = f"{r.get('suite', '')}/{label}"
        labelled.append(dict(r, variant=label, world_model="none"))
        m = meta.setdefault(label, dict(variant=r.get("variant", "?"), world_model=r.get("world_model") or "none",
                                        condition=r.get("condition") or "", suite=r.get("suite", ""),
                                        world_model_config=r.get("world_model_config") or {},
                                        latency=(r.get("settings") or {}).get("latency", "measured")))
        m.setdefault("episodes", set()).add(r.get("episode_id"))
    out = {}
    for label, s in summarize(labelled).items():
        m = meta[label]
        s = dict(s, n_error=int(s["outcomes"].get("error", 0)), episodes=len(m["episodes"]),
                 **{k: v for k, v in m.items() if k != "episodes"})
        out[label] = s
    return {k: out[k] for k in sorted(out, key=_order_key)}


def _order_key(label: str):
    core = label.split("/")[-1]
    v = core.split("@")[0].split("[")[0]
    order = {name: i for i, name in enumerate(("random", "frontier", "no_imagination") + IMAGINATION_VARIANTS)}
    return (label.split("/")[0] if "/" in label else "", order.get(v, 99), core)


# ---- formatting -----------------------------------------------------------------------------

def _isnum(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _f(x, fmt="{:.3f}", none="–") -> str:
    return fmt.format(x) if _isnum(x) else none


def _ci(s: dict, key: str) -> str:
    lo, hi = (s.get(f"{key}_ci95") or (None, None))[:2]
    return f"{_f(s.get(key))} [{_f(lo, '{:.2f}')}, {_f(hi, '{:.2f}')}]"


def _pct(x) -> str:
    return _f(100 * x if _isnum(x) else None, "{:.1f} %")


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _groups_of(summary: dict, variant: str, world_model: str | None = None, *, suite: str | None = None,
               condition: str = "") -> list[tuple[str, dict]]:
    return [(k, s) for k, s in summary.items() if s["variant"] == variant and s["condition"] == condition
            and (world_model is None or s["world_model"] == world_model) and (suite is None or s["suite"] == suite)]


def table1(summary: dict, suite: str | None = None) -> str:
    """Method x SR / SPL / DTG (ours), with the paper's counterpart in separate columns."""
    header = ["method (ours)", "n", "SR [95 % CI]", "SPL [95 % CI]", "DTG (m)",
              "‖ paper row (HM3D)", "paper SR", "paper SPL", "paper DTG (m)"]
    rows = []
    for v in TABLE1_VARIANTS:
        groups = _groups_of(summary, v, suite=suite)
        paper = PAPER_TABLE1_COUNTERPART.get(v)
        pcols = ([paper[0], _f(paper[1]), _f(paper[2]), _f(paper[3], "{:.2f}")] if paper else ["–", "–", "–", "–"])
        if not groups:
            rows.append([v, "–", NOT_RUN, NOT_RUN, NOT_RUN] + pcols)
        for k, s in groups:
            rows.append([k.split("/")[-1], str(s["n"]), _ci(s, "sr"), _ci(s, "spl"), _f(s["dtg_m"], "{:.2f}")] + pcols)
    return _table(header, rows)


def table2(summary: dict, world_model: str | None, suite: str | None = None) -> str:
    """The ablation table (ours) for one world model, with the paper's Table 2 beside it."""
    header = ["variant (ours)", "n", "SR [95 % CI]", "trig/ep", "lat/trig (s)", "wait ratio", "waypoint change",
              "‖ paper row (HM3D)", "paper SR", "paper trig/ep", "paper lat/trig (s)", "paper wait", "paper wp change"]
    rows = []
    for v in TABLE2_VARIANTS:
        wm = world_model if v in IMAGINATION_VARIANTS else "none"
        groups = _groups_of(summary, v, wm, suite=suite)
        p = PAPER_TABLE2[v]
        pcols = [p[0], _f(p[1]), _f(p[2], "{:.2f}"), _f(p[3], "{:.1f}"), _f(p[4], "{:.1f} %"), _f(p[5], "{:.1f} %")]
        name = v if wm == "none" else f"{v}@{wm}"
        if not groups:
            rows.append([name, "–"] + [NOT_RUN] * 5 + pcols)
            continue
        (_, s), = groups[:1]
        imag = v in IMAGINATION_VARIANTS
        rows.append([name, str(s["n"]), _ci(s, "sr"), _f(s["triggers_per_episode"], "{:.2f}"),
                     _f(s["latency_per_trigger_s"], "{:.2f}") if imag else "–", _pct(s["wait_ratio"]),
                     _pct(s["waypoint_change_rate"]) if imag else "–"] + pcols)
    return _table(header, rows)


def sweep_table(summary: dict, suite: str | None = None) -> str:
    groups = [(k, s) for k, s in summary.items() if s["world_model_config"] and (suite is None or s["suite"] == suite)]
    if not groups:
        return ""
    params = sorted({p for _, s in groups for p in s["world_model_config"]})
    header = ["variant@world model"] + params + ["n", "SR [95 % CI]", "SPL [95 % CI]", "DTG (m)", "trig/ep"]
    rows = [[f"{s['variant']}@{s['world_model']}"] + [_f(s["world_model_config"].get(p), "{:g}") for p in params]
            + [str(s["n"]), _ci(s, "sr"), _ci(s, "spl"), _f(s["dtg_m"], "{:.2f}"), _f(s["triggers_per_episode"], "{:.2f}")]
            for _, s in sorted(groups, key=lambda g: (g[1]["variant"], [g[1]["world_model_config"].get(p, 0) for p in params]))]
    return _table(header, rows)


def failure_table_md(summary: dict, suite: str | None = None) -> str:
    """Group x failure class counts (evaluation/failures.py); "" when no line carries a class."""
    groups = [(k, s) for k, s in summary.items() if (suite is None or s.get("suite") == suite)
              and s.get("failure_classes")]
    if not groups:
        return ""
    used = [c for c in FAILURE_CLASSES if any(s["failure_classes"].get(c) for _, s in groups)]
    rows = [[k, str(s["n"])] + [str(s["failure_classes"].get(c, 0)) for c in used] for k, s in groups]
    return _table(["group", "n"] + used, rows)


def all_groups_table(summary: dict) -> str:
    header = ["group", "n", "SR [95 % CI]", "SPL [95 % CI]", "DTG (m)", "collisions/ep", "hazard rate", "trig/ep",
              "lat/trig (s)", "wait ratio", "waypoint change", "wall/ep (s)", "outcomes"]
    rows = [[k, str(s["n"]), _ci(s, "sr"), _ci(s, "spl"), _f(s["dtg_m"], "{:.2f}"), _f(s["collisions"], "{:.2f}"),
             _f(s["hazard_rate"], "{:.2f}"), _f(s["triggers_per_episode"], "{:.2f}"), _f(s["latency_per_trigger_s"], "{:.2f}"),
             _pct(s["wait_ratio"]), _pct(s["waypoint_change_rate"]), _f(s.get("wall_time_s"), "{:.1f}"),
             ", ".join(f"{o} {c}" for o, c in sorted(s["outcomes"].items()))] for k, s in summary.items()]
    return _table(header, rows)


def _paired_stats(base: dict, group: dict, common: list) -> dict:
    """n, ΔSR / ΔSPL (group − base) with bootstrap intervals, wins / losses of the group and the
    exact McNemar p over the episodes ``common`` to both ({episode: result} dicts)."""
    ds = np.array([float(bool(group[e].get("success"))) - float(bool(base[e].get("success"))) for e in common])
    dp = np.array([_num0(group[e].get("spl")) - _num0(base[e].get("spl")) for e in common])
    wins, losses = int((ds > 0).sum()), int((ds < 0).sum())
    return dict(n=len(common), d_sr=float(ds.mean()), d_sr_ci95=bootstrap_ci(ds), d_spl=float(dp.mean()),
                d_spl_ci95=bootstrap_ci(dp), wins=wins, losses=losses, mcnemar_p=mcnemar_exact_p(wins, losses))


def paired_differences(results: list[dict], baseline: str = "no_imagination") -> dict:
    """Every group against ``baseline`` on the episodes both ran, per suite (a paired comparison:
    the same scenes, start and target): {label: dict(suite, n, d_sr, d_sr_ci95, d_spl, d_spl_ci95,
    wins, losses, mcnemar_p, discordance, n_resolve_5pt)}. The intervals are bootstrap intervals over
    episodes of the per-episode differences, far tighter than comparing two unpaired SR intervals.
    wins = episodes the group solved and the baseline did not; losses the reverse; mcnemar_p the
    exact two-sided McNemar p on them; n_resolve_5pt the paired episodes a McNemar test would need
    to resolve a 5-point SR difference at this discordance (alpha 0.05, power 0.8; nan when fewer
    than 5 % of the episodes are discordant)."""
    results = latest_results([r for r in results if isinstance(r, dict)])
    by = defaultdict(dict)  # (suite, label) -> {episode_id: result}
    for r in results:
        by[(str(r.get("suite", "")), group_label(r))][r.get("episode_id")] = r
    out = {}
    for (suite, label), eps in sorted(by.items(), key=lambda kv: (kv[0][0], _order_key(kv[0][1]))):
        base = by.get((suite, baseline))
        if label == baseline or not base:
            continue
        common = sorted(set(eps) & set(base), key=str)
        if not common:
            continue
        d = _paired_stats(base, eps, common)
        discordance = (d["wins"] + d["losses"]) / len(common)
        out[label if not suite else f"{suite}/{label}"] = dict(
            suite=suite, group=label, **d, discordance=discordance,
            n_resolve_5pt=episodes_to_resolve(discordance, RESOLVE_DELTA_SR))
    return out


def paired_runs(a_results: list[dict], b_results: list[dict], pairs: list[tuple[str, str]]) -> list[dict]:
    """Group ``label_b`` of run B against group ``label_a`` of run A on the episodes both ran
    (matched by suite and episode_id), for each (label_a, label_b) of ``pairs`` (group labels as
    :func:`group_label` writes them): two runs of one study with a setting changed (the collision
    monitor on / off), or two groups of one run (ground-truth vs noisy labels). Each row: dict(a, b,
    n, sr_a, sr_b, wins, losses, mcnemar_p, d_sr, d_sr_ci95, d_spl, d_spl_ci95, collision_episodes_a,
    collision_episodes_b, contacts_a, contacts_b); wins = solved by B only."""
    def index(results):
        out = defaultdict(dict)
        for r in latest_results([r for r in results if isinstance(r, dict) and "episode_id" in r]):
            out[group_label(r)][(str(r.get("suite", "")), r["episode_id"])] = r
        return out
    ia, ib = index(a_results), index(b_results)
    rows = []
    for la, lb in pairs:
        a, b = ia.get(la, {}), ib.get(lb, {})
        common = sorted(set(a) & set(b), key=str)
        if not common:
            continue
        coll = {k: [int(_num0(r[e].get("collisions"))) for e in common] for k, r in (("a", a), ("b", b))}
        rows.append(dict(a=la, b=lb, sr_a=float(np.mean([bool(a[e].get("success")) for e in common])),
                         sr_b=float(np.mean([bool(b[e].get("success")) for e in common])), **_paired_stats(a, b, common),
                         collision_episodes_a=sum(c > 0 for c in coll["a"]),
                         collision_episodes_b=sum(c > 0 for c in coll["b"]),
                         contacts_a=sum(coll["a"]), contacts_b=sum(coll["b"])))
    return rows


def paired_runs_table(rows: list[dict]) -> str:
    """The rows of :func:`paired_runs` as a Markdown table."""
    body = [[r["a"] if r["a"] == r["b"] else f"{r['b']} vs {r['a']}", str(r["n"]), f"{r['sr_a']:.2f} → {r['sr_b']:.2f}",
             f"{r['wins']} / {r['losses']}", _f(r["mcnemar_p"], "{:.3f}"),
             f"{r['d_sr']:+.3f} [{r['d_sr_ci95'][0]:+.2f}, {r['d_sr_ci95'][1]:+.2f}]",
             f"{r['d_spl']:+.3f} [{r['d_spl_ci95'][0]:+.2f}, {r['d_spl_ci95'][1]:+.2f}]",
             f"{r['collision_episodes_a']} → {r['collision_episodes_b']}", f"{r['contacts_a']} → {r['contacts_b']}"]
            for r in rows]
    return _table(["group (B vs A)", "paired episodes", "SR A → B", "wins / losses (B)", "McNemar p (exact)",
                   "ΔSR [95 % CI]", "ΔSPL [95 % CI]", "collision episodes A → B", "contacts A → B"], body) if body else ""


def _num0(x) -> float:
    return float(x) if _isnum(x) else 0.0


def _n_resolve(p: dict) -> str:
    n = p.get("n_resolve_5pt", float("nan"))
    return f"{math.ceil(n)}" if _isnum(n) and math.isfinite(n) else "– (< 5 % discordant)"


def paired_table(paired: dict, suite: str | None = None, baseline: str = "no_imagination", keep=None) -> str:
    """The rows of ``paired`` (of one suite; ``keep(group label)`` filters) as a Markdown table:
    wins / losses and the exact McNemar p first (the primary columns), then the paired intervals and
    the episodes a 5-point SR difference would need at the observed discordance. Rows on fewer than
    MIN_PAIRED_N episodes carry a warning."""
    rows = [[p["group"] + (f" ⚠ n < {MIN_PAIRED_N}" if p["n"] < MIN_PAIRED_N else ""), str(p["n"]),
             f"{p['wins']} / {p['losses']}", _f(p.get("mcnemar_p"), "{:.3f}"),
             f"{p['d_sr']:+.3f} [{p['d_sr_ci95'][0]:+.2f}, {p['d_sr_ci95'][1]:+.2f}]",
             f"{p['d_spl']:+.3f} [{p['d_spl_ci95'][0]:+.2f}, {p['d_spl_ci95'][1]:+.2f}]",
             _pct(p.get("discordance")), _n_resolve(p)]
            for p in paired.values() if (suite is None or p["suite"] == suite) and (keep is None or keep(p["group"]))]
    return _table(["group", "paired episodes", "wins / losses", "McNemar p (exact)", f"ΔSR vs {baseline} [95 % CI]",
                   "ΔSPL [95 % CI]", "discordant", "episodes to resolve ±5 pt SR"], rows) if rows else ""


def resolution_line(paired: dict, suite: str | None = None) -> str:
    """One sentence on what differences these paired episodes can resolve."""
    ps = [p for p in paired.values() if suite is None or p["suite"] == suite]
    if not ps:
        return ""
    n = max(p["n"] for p in ps)
    need = [p["n_resolve_5pt"] for p in ps if _isnum(p.get("n_resolve_5pt")) and math.isfinite(p["n_resolve_5pt"])]
    disc = [p["discordance"] for p in ps]

    def span(lo, hi, fmt):
        return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}–{fmt.format(hi)}"
    line = (f"Resolution: {n} paired episodes; {span(min(disc), max(disc), '{:.0%}')} of them discordant. At that "
            f"discordance a 5-point SR difference needs ≈ {span(math.ceil(min(need)), math.ceil(max(need)), '{}')} "
            "paired episodes (exact McNemar, alpha 0.05, power 0.8)" if need else
            f"Resolution: {n} paired episodes; fewer than 5 % discordant, too few to resolve a 5-point SR difference")
    line += "." if not need or min(need) <= n else f"; these {n} cannot."
    if n < MIN_PAIRED_N:
        line += f" ⚠ n < {MIN_PAIRED_N}: treat every difference here as anecdotal."
    return line


def _with_condition(label: str, cond: str) -> str:
    base, _, rest = label.partition("[")
    parts = [c for c in rest.rstrip("]").split(",") if c and not c.startswith("instruction=")]
    parts = sorted(parts + ([cond] if cond else []))
    return f"{base}[{','.join(parts)}]" if parts else base


def instruction_paired_table(results: list[dict], suite: str | None = None) -> str:
    """Each ``[instruction=hinted]`` group paired with its ``[instruction=plain]`` sibling."""
    results = [r for r in latest_results([r for r in results if isinstance(r, dict)])
               if suite is None or str(r.get("suite", "")) == suite]
    labels = {group_label(r) for r in results}
    rows = []
    for lab in sorted(labels):
        if "instruction=hinted" not in lab:
            continue
        plain = _with_condition(lab, "instruction=plain")
        if plain not in labels:
            continue
        sub = [dict(r, variant="plain", world_model="none", condition="") if group_label(r) == plain else
               dict(r, variant="hinted", world_model="none", condition="") for r in results
               if group_label(r) in (lab, plain)]
        p = paired_differences(sub, "plain")
        for v in p.values():
            v["group"] = f"{lab} vs {plain}"
            rows.append(v)
    return paired_table({i: v for i, v in enumerate(rows)}, None, "plain") if rows else ""


def paper_table1() -> str:
    rows = [[m, "yes" if tf else "no", _f(sr), _f(spl), _f(dtg, "{:.2f}")] for m, tf, sr, spl, dtg in PAPER_TABLE1]
    return _table(["method (paper Table 1, HM3D)", "training-free", "SR", "SPL", "DTG (m)"], rows)


def _settings_line(results: list[dict]) -> str:
    seen = defaultdict(set)
    for r in results:
        for k, v in (r.get("settings") or {}).items():
            seen[k].add(json.dumps(v))
    if not seen:
        return "settings: not recorded in these results"
    parts = [f"{k}=" + "/".join(v.strip('"') for v in sorted(seen[k])) for k in sorted(seen)]
    return "settings: " + ", ".join(parts)


def provenance_line(runs: list[dict]) -> str:
    """Which code produced the results: the commits of the evaluate.py invocations (runs.jsonl)."""
    if not runs:
        return "code: not recorded (no runs.jsonl)"
    by = defaultdict(int)
    for r in runs:
        c = str(r.get("commit") or "unknown")[:10]
        by[c + (" (modified checkout)" if r.get("modified") else "")] += 1
    return "code: " + ", ".join(f"commit {c} ({n} invocation{'s' if n > 1 else ''})" for c, n in sorted(by.items()))


def completeness_table(summary: dict, manifest_episodes: int) -> str:
    """How complete each group is against the manifest's episode count (a long study resumed over
    several sittings reports what it has so far)."""
    rows = [[k, f"{s['n']} / {manifest_episodes}", _pct(s["n"] / manifest_episodes if manifest_episodes else float("nan")),
             "complete" if s["n"] >= manifest_episodes else "**partial**"] for k, s in summary.items()]
    return _table(["group", "episodes done / manifest", "done", "state"], rows)


def manifest_episode_count(out_dir: Path) -> int | None:
    """The number of episodes in OUT/manifest.json, or None (absent or unreadable: no completeness table)."""
    try:
        eps = json.loads((Path(out_dir) / "manifest.json").read_text()).get("episodes")
    except (OSError, ValueError, AttributeError):
        return None
    return len(eps) if isinstance(eps, list) else None


def render_report(results: list[dict], summary: dict | None = None, plots: list[str] = (),
                  runs: list[dict] | None = None, manifest_episodes: int | None = None) -> str:
    """report.md's text (pure). ``runs``: the lines of runs.jsonl, for the provenance line;
    ``manifest_episodes``: the manifest's episode count, for the completeness table."""
    results = latest_results(results)
    summary = summarize_results(results) if summary is None else summary
    suites = sorted({str(r.get("suite", "")) for r in results})
    multi = len(suites) > 1
    episodes = {s: len({r.get("episode_id") for r in results if str(r.get("suite", "")) == s}) for s in suites}
    lines = ["# Benchmark report", "",
             f"Built from `results.jsonl` alone ({len(results)} episode results). **Ours** are this project's "
             f"procedural suite(s) {', '.join(f'`{s}` ({episodes[s]} episodes)' for s in suites) or '(none)'} in "
             "Drake with the ground-truth segmentation setting and the offline language prior. The columns and "
             f"tables marked *paper (HM3D)* are the published numbers ({PAPER_SOURCE}): they stand beside ours "
             "for reference and are **never ranked together with ours**. An episode recorded as `error` counts "
             "as a failure. `oracle` / `noisy_oracle` are simulation-only upper bounds (they read the true scene); "
             "`layout` is a geometric layout prior, not a generative model.", "",
             _settings_line(results), ""]
    if runs is not None:
        lines += [provenance_line(runs), ""]
    if manifest_episodes and not multi:
        lines += ["## Completeness", "", completeness_table(summary, manifest_episodes), ""]
    paired = paired_differences(results)
    ns = {s["n"] for s in summary.values()}
    if len(ns) > 1:
        lines += [f"Note: the groups have different episode counts ({', '.join(str(n) for n in sorted(ns))}); "
                  "differences between groups of unequal n are not paired comparisons.", ""]
    for suite in (suites if multi else [None]):
        title = f" — suite `{suite}`" if suite else ""
        lines += [f"## Table 1 style: method × SR / SPL / DTG{title}", "", table1(summary, suite), ""]
        ft = failure_table_md(summary, suite if multi else None)
        if ft:
            lines += [f"## Failure classes{title}", "",
                      "One class per episode from its result line and trace (evaluation/failures.py: definitions "
                      "and thresholds fixed before the results; `no_trace` = a timeout of a run without traces).",
                      "", ft, ""]
        wms = sorted({s["world_model"] for s in summary.values() if s["variant"] in IMAGINATION_VARIANTS
                      and not s["condition"] and (suite is None or s["suite"] == suite)})
        for wm in wms or [None]:
            head = f"world model `{wm}`" if wm else "no imagination variant run"
            lines += [f"## Table 2 style: ablations, {head}{title}", "", table2(summary, wm or "layout", suite), ""]
            if wm:
                def ablation(label, wm=wm):
                    return label == "no_imagination" or (label.endswith(f"@{wm}") and label.split("@")[0] in TABLE2_VARIANTS)
                pt = paired_table(paired_differences(results, f"full@{wm}"), suite if multi else None, f"full@{wm}",
                                  keep=ablation)
                if pt:
                    lines += [f"### Paired against full@{wm} (same episodes){title}", "", pt, ""]
        pt = paired_table(paired, suite if multi else None)
        if pt:
            lines += [f"## Paired against no_imagination (same episodes){title}", "",
                      "Per-episode differences on the episodes both groups ran; wins / losses and the exact "
                      "McNemar p are the primary columns; an interval that excludes 0 is a difference these "
                      "episodes resolve.", "", pt, "", resolution_line(paired, suite if multi else None), ""]
        it = instruction_paired_table(results, suite if multi else None)
        if it:
            lines += [f"## Instruction conditions, paired (hinted vs plain){title}", "",
                      "The same episodes and navigator, the instruction rephrased (evaluation/instructions.py): "
                      "`plain` names the target only, `hinted` adds the landmark nearest the target.", "", it, ""]
        st = sweep_table(summary, suite)
        if st:
            lines += [f"## World-model fidelity sweep (noisy_oracle){title}", "", st, ""]
    lines += ["## Every group, every metric", "", all_groups_table(summary), "",
              "## Paper Table 1 as published (HM3D; not comparable with the tables above)", "", paper_table1(), ""]
    if plots:
        lines += ["## Plots", ""] + [f"![{Path(p).stem}](plots/{Path(p).name})" for p in plots] + [""]
    return "\n".join(lines)


# ---- plots ----------------------------------------------------------------------------------

def _figure(w=8.0, h=4.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # Agg: no display, no global backend state
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _yerr(s: dict, key: str):
    v = s.get(key)
    lo, hi = (s.get(f"{key}_ci95") or (None, None))[:2]
    if not (_isnum(v) and _isnum(lo) and _isnum(hi)):
        return (0.0, 0.0)
    return (max(0.0, v - lo), max(0.0, hi - v))


UPPER_BOUND_WORLD_MODELS = ("oracle", "noisy_oracle")  # read the true scene: simulation-only upper bounds


def is_upper_bound(label: str) -> bool:
    """A group that reads the true scene (an oracle world model): drawn and labelled as an upper bound."""
    wm = label.split("/")[-1].split("[")[0].partition("@")[2]
    return wm in UPPER_BOUND_WORLD_MODELS


def plot_sr_spl(summary: dict, path: Path) -> Path:
    """SR and SPL per group with their 95 % intervals, n on every bar; oracle groups hatched and
    named "(upper bound)"; ours only (paper numbers have their own panel elsewhere)."""
    import numpy as np

    names = list(summary)
    fig = _figure(max(6.0, 0.9 * len(names) + 2), 4.8)
    ax = fig.add_subplot(1, 1, 1)
    x = np.arange(len(names))
    for off, key, label in ((-0.2, "sr", "SR"), (0.2, "spl", "SPL")):
        vals = [summary[n][key] if _isnum(summary[n][key]) else 0.0 for n in names]
        err = np.array([_yerr(summary[n], key) for n in names]).T.reshape(2, -1)
        bars = ax.bar(x + off, vals, 0.4, yerr=err, capsize=3, label=f"{label} (95 % CI)",
                      color="C0" if key == "sr" else "C1")
        for b, n in zip(bars, names):
            if is_upper_bound(n):
                b.set_hatch("//")
                b.set_alpha(0.55)
            ax.text(b.get_x() + b.get_width() / 2, 0.01, f"n={summary[n]['n']}", ha="center", va="bottom",
                    fontsize=6, rotation=90, color="white" if b.get_height() > 0.15 else "black")
    ax.set_xticks(x)
    ax.set_xticklabels([n + (" (upper bound)" if is_upper_bound(n) else "") for n in names],
                       rotation=30, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("rate")
    ax.set_title("SR and SPL per group (ours; hatched: oracle = upper bound)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_sr_vs_fidelity(summary: dict, path: Path) -> Path | None:
    groups = [s for s in summary.values() if s["world_model_config"]]
    if not groups:
        return None
    params = sorted({p for s in groups for p in s["world_model_config"]})
    xp = "miss_rate" if "miss_rate" in params else params[0]
    rest = [p for p in params if p != xp]
    series = defaultdict(list)
    for s in groups:
        tag = s["variant"] + "".join(f", {p}={s['world_model_config'].get(p, '–'):g}" if _isnum(s['world_model_config'].get(p))
                                     else f", {p}=–" for p in rest)
        series[tag].append(s)
    fig = _figure(12.0, 4.8)
    for col, (key, name) in enumerate((("sr", "SR"), ("spl", "SPL"))):  # SPL shows what SR's ties hide
        ax = fig.add_subplot(1, 2, col + 1)
        for k, (tag, ss) in enumerate(sorted(series.items())):
            ss = sorted(ss, key=lambda s: s["world_model_config"].get(xp, 0.0))
            xs = [s["world_model_config"].get(xp, 0.0) + 0.008 * (k - (len(series) - 1) / 2) for s in ss]  # dodge
            ys = [s[key] for s in ss]
            err = [[_yerr(s, key)[0] for s in ss], [_yerr(s, key)[1] for s in ss]]
            ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=tag)
        for ref in ("oracle", "layout"):
            for s in summary.values():
                if s["world_model"] == ref and not s["condition"] and s["variant"] in {g["variant"] for g in groups}:
                    ax.axhline(s[key], ls="--", lw=1, color="gray")
                    ax.annotate(f"{s['variant']}@{ref}", (0, s[key]), xycoords=("axes fraction", "data"), fontsize=7)
        for s in summary.values():
            if s["variant"] == "no_imagination" and not s["condition"]:
                ax.axhline(s[key], ls=":", lw=1, color="black")
                ax.annotate("no_imagination", (0, s[key]), xycoords=("axes fraction", "data"), fontsize=7)
        ax.set_xlabel(f"noisy_oracle {xp}")
        ax.set_ylabel(f"{name} (95 % CI)")
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{name} vs world-model fidelity (noisy_oracle sweep)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_wait_vs_latency(summary: dict, path: Path) -> Path | None:
    groups = [(k, s) for k, s in summary.items() if _isnum(s["triggers_per_episode"]) and s["triggers_per_episode"] > 0
              and not s["world_model_config"]]
    if not groups:
        return None
    fig = _figure(10.0, 4.5)
    ax = fig.add_subplot(1, 2, 1)
    for k, s in groups:
        ax.scatter([s["latency_per_trigger_s"]], [100 * s["wait_ratio"]])
        ax.annotate(k.split("/")[-1], (s["latency_per_trigger_s"], 100 * s["wait_ratio"]), fontsize=7)
    ax.set_xlabel("latency per trigger (s)")
    ax.set_ylabel("wait ratio (%)")
    ax.set_title("ours (this project's suites)")
    bx = fig.add_subplot(1, 2, 2)
    for v, p in PAPER_TABLE2.items():
        if p[3] is not None:
            bx.scatter([p[3]], [p[4]], facecolors="none", edgecolors="C3")
            bx.annotate(v, (p[3], p[4]), fontsize=7)
    bx.set_xlabel("latency per trigger (s)")
    bx.set_ylabel("wait ratio (%)")
    bx.set_title("paper, HM3D (published Table 2)")
    fig.suptitle("Wait ratio vs imagination latency (separate panels: not comparable)")
    fig.tight_layout()
    fig.savefig(path)
    return path


# ---- the folder -----------------------------------------------------------------------------

def write_report(out_dir: Path, *, plots: bool = True, markdown: bool = True) -> list[Path]:
    """Writes summary.json and summary.md (and report.md, plots/ unless disabled) from
    OUT/results.jsonl alone; returns the paths written. Raises FileNotFoundError without results."""
    out_dir = Path(out_dir)
    path = out_dir / "results.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no results (run scripts/evaluate.py first)")
    results = with_failure_classes(latest_results(read_results(path)), out_dir)
    summary = summarize_results(results)
    written = []
    (out_dir / "summary.json").write_text(json.dumps(json_safe(summary), indent=1) + "\n")
    written.append(out_dir / "summary.json")
    (out_dir / "summary.md").write_text((markdown_table(summary) if summary else "no results") + "\n")
    written.append(out_dir / "summary.md")
    plot_paths, plot_errors = [], []
    if plots and summary:
        pdir = out_dir / "plots"
        pdir.mkdir(exist_ok=True)
        for fn, name in ((plot_sr_spl, "sr_spl.png"), (plot_sr_vs_fidelity, "sr_vs_fidelity.png"),
                         (plot_wait_vs_latency, "wait_vs_latency.png")):
            try:
                p = fn(summary, pdir / name)
            except Exception as e:  # noqa: BLE001 - a failing plot must not cost the tables
                plot_errors.append(f"{name}: {type(e).__name__}: {e}")
                p = None
            if p is not None:
                plot_paths.append(p)
            elif (pdir / name).exists():
                (pdir / name).unlink()  # a stale plot of an earlier run would mislead
        written += plot_paths
    if markdown:
        text = render_report(results, summary, [str(p) for p in plot_paths], runs=read_results(out_dir / "runs.jsonl"),
                             manifest_episodes=manifest_episode_count(out_dir))
        if plot_errors:
            text += "\nPlots that failed: " + "; ".join(plot_errors) + "\n"
        (out_dir / "report.md").write_text(text)
        written.append(out_dir / "report.md")
    return written
