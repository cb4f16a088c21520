"""Per-variant summaries of episode results (built from results.jsonl alone)."""

import math
from collections import defaultdict

import numpy as np


def _num(x, default=float("nan")):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return default
    return v


def bootstrap_ci(values, n_boot: int = 2000, alpha: float = 0.05, seed: int = 0):
    v = np.asarray(values, float)
    if len(v) == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), (n_boot, len(v)))].mean(1)
    return (float(np.quantile(means, alpha / 2)), float(np.quantile(means, 1 - alpha / 2)))


def mcnemar_exact_p(wins: int, losses: int) -> float:
    """Two-sided exact McNemar p for paired binary outcomes: under H0 (no difference) each of the
    ``wins + losses`` discordant episodes is a fair coin, so p = P(Binomial(n, 1/2) as or more
    lopsided than observed), doubled, capped at 1. No discordant episode: p = 1."""
    wins, losses = int(wins), int(losses)
    if wins < 0 or losses < 0:
        raise ValueError(f"wins and losses must be >= 0, got {wins}, {losses}")
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return float(min(1.0, 2.0 * tail))


# z quantiles for the sample-size line (two-sided alpha 0.05, power 0.80).
Z_ALPHA_2 = 1.959964
Z_POWER_80 = 0.841621


def episodes_to_resolve(discordance: float, delta: float = 0.05, z_alpha: float = Z_ALPHA_2,
                        z_beta: float = Z_POWER_80) -> float:
    """Paired episodes a McNemar test needs to resolve an SR difference ``delta`` with two-sided
    alpha 0.05 and power 0.80 when a fraction ``discordance`` of episodes is discordant (Connor 1987):
    n = (z_a sqrt(p_d) + z_b sqrt(p_d - delta^2))^2 / delta^2. A difference of ``delta`` needs at
    least that many discordant pairs (p_d >= delta); below it the formula is undefined and the
    result is nan."""
    pd, d = float(discordance), abs(float(delta))
    if not (d > 0.0) or not math.isfinite(pd) or pd < d or pd > 1.0:
        return float("nan")
    return float((z_alpha * math.sqrt(pd) + z_beta * math.sqrt(max(pd - d * d, 0.0))) ** 2 / (d * d))


def summarize(results: list[dict]) -> dict:
    """{group: {sr, spl, dtg_m, ... , n}} with group = "variant" or "variant@world_model"."""
    groups = defaultdict(list)
    for r in results:
        wm = r.get("world_model", "none")
        name = r.get("variant", "?") if wm in ("none", None, "") else f"{r.get('variant')}@{wm}"
        groups[name].append(r)
    out = {}
    for name, rs in sorted(groups.items()):
        succ = [1.0 if r.get("success") else 0.0 for r in rs]
        spl = [_num(r.get("spl"), 0.0) for r in rs]
        dtg = [_num(r.get("dtg_m")) for r in rs]
        dtg = [d for d in dtg if math.isfinite(d)]
        trig = [_num(r.get("triggers"), 0.0) for r in rs]
        lat = [_num(r.get("latency_per_trigger_s"), 0.0) for r in rs if _num(r.get("triggers"), 0.0) > 0]
        outcomes = defaultdict(int)
        failures = defaultdict(int)
        for r in rs:
            outcomes[r.get("outcome", "?")] += 1
            if r.get("failure_class"):
                failures[r["failure_class"]] += 1
        out[name] = dict(
            n=len(rs), sr=float(np.mean(succ)), sr_ci95=bootstrap_ci(succ), spl=float(np.mean(spl)),
            spl_ci95=bootstrap_ci(spl), dtg_m=float(np.mean(dtg)) if dtg else float("nan"),
            collisions=float(np.mean([_num(r.get("collisions"), 0.0) for r in rs])),
            hazard_rate=float(np.mean([1.0 if r.get("outcome") == "hazard" else 0.0 for r in rs])),
            triggers_per_episode=float(np.mean(trig)),
            latency_per_trigger_s=float(np.mean(lat)) if lat else 0.0,
            wait_ratio=float(np.mean([_num(r.get("wait_ratio"), 0.0) for r in rs])),
            waypoint_change_rate=float(np.mean([_num(r.get("waypoint_change_rate"), 0.0) for r in rs])),
            wall_time_s=float(np.mean([_num(r.get("wall_time_s"), 0.0) for r in rs])),
            outcomes=dict(outcomes), failure_classes=dict(failures))
    return out


def markdown_table(summary: dict) -> str:
    lines = ["| variant | n | SR [95% CI] | SPL [95% CI] | DTG (m) | collisions/ep | hazard rate | outcomes |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in summary.items():
        lines.append(
            f"| {name} | {s['n']} | {s['sr']:.3f} [{s['sr_ci95'][0]:.2f}, {s['sr_ci95'][1]:.2f}] | "
            f"{s['spl']:.3f} [{s['spl_ci95'][0]:.2f}, {s['spl_ci95'][1]:.2f}] | {s['dtg_m']:.2f} | "
            f"{s['collisions']:.2f} | {s['hazard_rate']:.2f} | "
            + ", ".join(f"{k} {v}" for k, v in sorted(s['outcomes'].items())) + " |")
    return "\n".join(lines)
