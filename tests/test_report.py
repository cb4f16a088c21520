"""evaluation/report.py: summary.json, report.md and plots from a results.jsonl fixture (no simulation)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.report import (PAPER_TABLE2, group_label, paired_differences, render_report, summarize_results, table1, table2,
                               write_report)
from evaluation.summary import episodes_to_resolve, mcnemar_exact_p

ROOT = Path(__file__).resolve().parent.parent
N_EP = 10


def _line(variant, ep, success, *, wm="none", cond="", wm_cfg=None, latency="measured", **kw):
    key = f"occlusion/occlusion_{ep:04d}/{variant}/{wm}" + (f"[{cond}]" if cond else "")
    r = dict(suite="occlusion", episode_id=f"occlusion_{ep:04d}", variant=variant, world_model=wm, key=key,
             condition=cond, outcome="success" if success else "timeout", success=success,
             spl=0.5 if success else 0.0, dtg_m=0.0 if success else 2.0, collisions=1, hazard_entries=0,
             triggers=0, latency_per_trigger_s=0.0, wait_ratio=0.0, waypoint_change_rate=0.0, wall_time_s=10.0,
             settings=dict(max_steps=300, width=320, height=240, seed=0, color_scale=0.5,
                           color_mode="shaded_labels", latency=latency))
    if wm_cfg:
        r["world_model_config"] = wm_cfg
    r.update(kw)
    return r


def fixture_results() -> list[dict]:
    """Episode-major lines as the runner writes them: SR no_imagination 0.4, frontier 0.3,
    full@layout 0.7, n1@layout 0.5, beta02@layout 0.2, a 2x2 noisy_oracle sweep, a fixed-latency run;
    random, n5, beta08 and the FAVM-term ablations are not run."""
    out = []
    imag = dict(triggers=4, latency_per_trigger_s=0.5, wait_ratio=0.04, waypoint_change_rate=0.7)
    for ep in range(N_EP):
        out.append(_line("no_imagination", ep, ep < 4))
        out.append(_line("frontier", ep, ep < 3))
        out.append(_line("full", ep, ep < 7, wm="layout", **imag))
        out.append(_line("n1", ep, ep < 5, wm="layout", **imag))
        out.append(_line("beta02", ep, ep < 2, wm="layout", **imag))
        for miss in (0.0, 0.6):
            for hall in (0.0, 1.0):
                cfg = dict(hallucination_rate=hall, miss_rate=miss)
                cond = f"hallucination_rate={hall:g},miss_rate={miss:g}"
                ok = ep < round(8 - 5 * miss - 2 * hall)
                out.append(_line("full", ep, ok, wm="noisy_oracle", cond=cond, wm_cfg=cfg, **imag))
        out.append(_line("full", ep, ep < 6, wm="layout", cond="latency=fixed:3", latency="fixed:3",
                         triggers=4, latency_per_trigger_s=9.0, wait_ratio=0.2, waypoint_change_rate=0.5))
    # An episode recorded as error (worker crash: no metrics) replaces nothing and counts as a failure.
    out[0] = dict(out[0], outcome="error", success=False, spl=0.0, dtg_m=None, message="worker exited with code -9")
    return out


@pytest.fixture
def results_dir(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    lines = [json.dumps(r) for r in fixture_results()]
    (d / "results.jsonl").write_text("\n".join(lines) + "\n" + '{"suite": "occlusion", "epis')  # torn last line
    return d


def test_summary_is_computed_from_the_result_lines(results_dir):
    paths = write_report(results_dir)
    assert {p.name for p in paths} >= {"summary.json", "summary.md", "report.md", "sr_spl.png",
                                       "sr_vs_fidelity.png", "wait_vs_latency.png"}
    s = json.loads((results_dir / "summary.json").read_text())
    assert s["no_imagination"]["n"] == N_EP and s["no_imagination"]["sr"] == pytest.approx(0.3)  # ep 0 is an error
    assert s["no_imagination"]["n_error"] == 1 and s["no_imagination"]["outcomes"]["error"] == 1
    assert s["frontier"]["sr"] == pytest.approx(0.3)
    full = s["full@layout"]
    assert full["sr"] == pytest.approx(0.7) and full["spl"] == pytest.approx(0.35)
    assert full["dtg_m"] == pytest.approx(0.6) and full["triggers_per_episode"] == pytest.approx(4.0)
    assert full["wait_ratio"] == pytest.approx(0.04) and full["waypoint_change_rate"] == pytest.approx(0.7)
    lo, hi = full["sr_ci95"]
    assert 0.3 < lo < 0.7 < hi <= 1.0
    for k in ("sr", "spl", "dtg_m", "collisions", "hazard_rate", "triggers_per_episode", "latency_per_trigger_s",
              "wait_ratio", "waypoint_change_rate", "n", "sr_ci95", "spl_ci95"):
        assert k in full
    sweep = s["full@noisy_oracle[hallucination_rate=1,miss_rate=0.6]"]
    assert sweep["world_model_config"] == {"hallucination_rate": 1.0, "miss_rate": 0.6}
    assert sweep["sr"] == pytest.approx(0.3)
    assert s["full@layout[latency=fixed:3]"]["latency"] == "fixed:3"
    assert "random" not in s


def test_tables_show_missing_variants_and_keep_the_paper_apart(results_dir):
    write_report(results_dir)
    md = (results_dir / "report.md").read_text()
    summary = summarize_results(json.loads(line) for line in [])  # empty input is fine
    assert summary == {}
    t1 = md.split("## Table 1 style")[1].split("##")[0]
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[1:-1]] for r in t1.splitlines() if r.startswith("| ")}
    assert rows["random"][2] == "not run"
    assert rows["full@layout"][2].startswith("0.700 [") and rows["full@layout"][6] == "0.652"  # ours | paper
    assert rows["no_imagination"][6] == "0.553" and rows["frontier"][6] == "–"
    header = t1.splitlines()[2]
    assert "paper SR" in header and "‖ paper row (HM3D)" in header
    t2 = md.split("## Table 2 style: ablations, world model `layout`")[1].split("##")[0]
    rows2 = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[1:-1]] for r in t2.splitlines() if r.startswith("| ")}
    for v in ("n5", "beta08", "no_E", "no_S", "no_R"):
        assert rows2[f"{v}@layout"][2] == "not run", v
        assert rows2[f"{v}@layout"][8] == f"{PAPER_TABLE2[v][1]:.3f}"  # the paper's number stays in its column
    assert rows2["n1@layout"][2].startswith("0.500") and rows2["beta02@layout"][2].startswith("0.200")
    assert rows2["full@layout"][5] == "4.0 %" and rows2["full@layout"][6] == "70.0 %"
    assert "not comparable" in md and "never ranked together with ours" in md
    assert "World-model fidelity sweep" in md and "## Paper Table 1 as published" in md
    assert "| Schrödinger's Navigator (Ours) | yes | 0.652 | 0.311 | 2.23 |" in md
    # The fixed-latency run is its own group, not mixed into Table 2.
    assert "full@layout[latency=fixed:3]" in md.split("## Every group")[1]
    assert "latency=fixed:3" not in t2


def test_report_is_deterministic_and_needs_only_results_jsonl(results_dir, tmp_path):
    write_report(results_dir)
    first = (results_dir / "report.md").read_text(), (results_dir / "summary.json").read_text()
    other = tmp_path / "copy"
    other.mkdir()
    (other / "results.jsonl").write_text((results_dir / "results.jsonl").read_text())
    write_report(other)
    assert ((other / "report.md").read_text(), (other / "summary.json").read_text()) == first


def test_group_labels_and_duplicate_keys():
    r = _line("full", 0, True, wm="layout")
    assert group_label(r) == "full@layout"
    assert group_label(_line("no_imagination", 0, True)) == "no_imagination"
    assert group_label(dict(r, condition="latency=fixed:3")) == "full@layout[latency=fixed:3]"
    # A retried episode (same key written twice) counts once, with its latest result.
    s = summarize_results([dict(r, success=False, outcome="error"), r])
    assert s["full@layout"]["n"] == 1 and s["full@layout"]["sr"] == 1.0


def test_several_suites_are_kept_apart():
    rs = [_line("no_imagination", 0, True), dict(_line("no_imagination", 0, False), suite="objectnav",
                                                 key="objectnav/apartment_0000/no_imagination/none")]
    s = summarize_results(rs)
    assert set(s) == {"objectnav/no_imagination", "occlusion/no_imagination"}
    md = render_report(rs)
    assert "suite `objectnav`" in md and "suite `occlusion`" in md
    assert "not run" in table1(s, "objectnav") and "not run" in table2(s, "layout", "occlusion")


def test_paired_differences_use_the_common_episodes():
    base = [_line("no_imagination", e, ok) for e, ok in enumerate([True, False, False, True] * 2)]
    full = [_line("full", e, ok, wm="layout") for e, ok in zip([0, 1, 2, 3, 8], [True, True, False, False, True])]
    p = paired_differences(base + full)["occlusion/full@layout"]
    assert p["n"] == 4  # episode 8 has no baseline
    assert p["d_sr"] == 0.0 and p["wins"] == 1 and p["losses"] == 1
    assert p["d_spl"] == pytest.approx(0.0) and p["d_sr_ci95"][0] < 0 < p["d_sr_ci95"][1]
    # Always better on every common episode: the interval is one-sided.
    better = [_line("full", e, True, wm="oracle") for e in range(8)]
    q = paired_differences(base + better)["occlusion/full@oracle"]
    assert q["d_sr"] == 0.5 and q["losses"] == 0 and q["d_sr_ci95"][0] > 0
    md = render_report(base + full + better)
    assert "Paired against no_imagination" in md and "Paired against full@layout" in md
    assert "| full@oracle ⚠ n < 30 | 8 | 4 / 0 | 0.125 | +0.500" in md
    assert q["mcnemar_p"] == pytest.approx(0.125) and q["discordance"] == 0.5
    assert "⚠ n < 30" in md and "Resolution: 8 paired episodes" in md


def test_mcnemar_exact_p_hand_computed():
    # n = 6 discordant, 5 / 1: P(X <= 1) = (1 + 6) / 64, two-sided 14 / 64.
    assert mcnemar_exact_p(5, 1) == pytest.approx(14 / 64)
    assert mcnemar_exact_p(1, 5) == pytest.approx(14 / 64)
    assert mcnemar_exact_p(3, 3) == 1.0 and mcnemar_exact_p(0, 0) == 1.0
    assert mcnemar_exact_p(10, 0) == pytest.approx(2 / 1024)
    with pytest.raises(ValueError):
        mcnemar_exact_p(-1, 2)


def test_episodes_to_resolve_hand_computed():
    # Connor (1987): p_d = 0.12, delta = 0.05 -> (1.96 sqrt(.12) + 0.8416 sqrt(.1175))^2 / .0025.
    want = (1.959964 * 0.12 ** 0.5 + 0.841621 * 0.1175 ** 0.5) ** 2 / 0.0025
    assert episodes_to_resolve(0.12) == pytest.approx(want) and 370 < want < 380
    assert episodes_to_resolve(0.3) > episodes_to_resolve(0.12)  # more discordance, more noise
    assert math.isnan(episodes_to_resolve(0.03)) and math.isnan(episodes_to_resolve(float("nan")))


def test_provenance_line_names_the_commits():
    rs = [_line("no_imagination", 0, True)]
    runs = [dict(commit="a" * 40, modified=False), dict(commit="a" * 40, modified=False),
            dict(commit="b" * 40, modified=True)]
    md = render_report(rs, runs=runs)
    assert "code: commit aaaaaaaaaa (2 invocations), commit bbbbbbbbbb (modified checkout) (1 invocation)" in md
    assert "code: not recorded (no runs.jsonl)" in render_report(rs, runs=[])
    assert "code:" not in render_report(rs)


def test_report_script(results_dir, tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "scripts/report.py"), str(results_dir)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (results_dir / "report.md").exists() and "Table 1 style" in p.stdout
    p = subprocess.run([sys.executable, str(ROOT / "scripts/report.py"), str(tmp_path / "nothing")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "results.jsonl" in p.stderr


def test_trace_fields_do_not_change_the_report(results_dir, tmp_path):
    """Lines with a per-episode trace (issue 13 item 7) and old lines without one report alike."""
    from evaluation.trace import result_trace_path

    write_report(results_dir)
    plain = (results_dir / "report.md").read_text(), (results_dir / "summary.json").read_text()
    traced = tmp_path / "traced"
    traced.mkdir()
    lines = [dict(r, trace=f"traces/{i}.npz") if i % 2 else r for i, r in enumerate(fixture_results())]
    lines[3] = dict(lines[3], trace_error="cannot write traces/3.npz: disk full")
    (traced / "results.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    write_report(traced)
    assert ((traced / "report.md").read_text(), (traced / "summary.json").read_text()) == plain
    assert result_trace_path(lines[1], traced) == traced / "traces/1.npz"
    assert result_trace_path(lines[0], traced) is None


def test_report_says_how_complete_each_group_is(tmp_path):
    lines = [_line("no_imagination", e, True) for e in range(4)] + [_line("frontier", e, False) for e in range(2)]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    (tmp_path / "manifest.json").write_text(json.dumps(dict(format=2, suite="occlusion", episodes=[{}] * 4)))
    write_report(tmp_path, plots=False)
    md = (tmp_path / "report.md").read_text()
    assert "| frontier | 2 / 4 | 50.0 % | **partial** |" in md
    assert "| no_imagination | 4 / 4 | 100.0 % | complete |" in md
    (tmp_path / "manifest.json").write_text("{not json")  # unreadable manifest: no table, no crash
    write_report(tmp_path, plots=False)
    assert "Completeness" not in (tmp_path / "report.md").read_text()


def test_oracle_groups_are_upper_bounds():
    from evaluation.report import is_upper_bound

    assert is_upper_bound("full@oracle") and is_upper_bound("occlusion/n1@noisy_oracle[miss_rate=0.3]")
    assert not is_upper_bound("full@layout") and not is_upper_bound("no_imagination") and not is_upper_bound("frontier")


def test_hinted_is_paired_with_plain():
    plain = [_line("no_imagination", e, ok, cond="instruction=plain") for e, ok in enumerate([True, False, False, True])]
    hinted = [_line("no_imagination", e, ok, cond="instruction=hinted") for e, ok in enumerate([True, True, True, True])]
    md = render_report(plain + hinted)
    assert "Instruction conditions, paired" in md
    assert "no_imagination[instruction=hinted] vs no_imagination[instruction=plain] ⚠ n < 30 | 4 | 2 / 0 | 0.500 | +0.500" in md


def test_paired_runs_match_episodes_across_two_runs_and_count_contacts():
    from evaluation.report import paired_runs, paired_runs_table

    off = [_line("no_imagination", e, ok, collisions=c) for e, (ok, c) in enumerate([(True, 2), (True, 0), (False, 1),
                                                                                       (True, 0)])]
    on = [_line("no_imagination", e, ok, collisions=0) for e, ok in enumerate([True, False, True, True, True])]
    noisy = [_line("no_imagination", e, False, cond="segmenter=noisy") for e in range(4)]
    (row,) = paired_runs(off, on, [("no_imagination", "no_imagination")])
    assert row["n"] == 4 and row["wins"] == 1 and row["losses"] == 1  # episode 4 has no partner
    assert row["sr_a"] == 0.75 and row["sr_b"] == 0.75 and row["d_sr"] == 0.0
    assert (row["collision_episodes_a"], row["collision_episodes_b"], row["contacts_a"], row["contacts_b"]) == (2, 0, 3, 0)
    (row,) = paired_runs(off, off + noisy, [("no_imagination", "no_imagination[segmenter=noisy]")])
    assert row["losses"] == 3 and row["wins"] == 0 and row["mcnemar_p"] == pytest.approx(0.25)
    assert "| no_imagination[segmenter=noisy] vs no_imagination | 4 | 0.75 → 0.00 | 0 / 3 | 0.250" in paired_runs_table([row])
    assert paired_runs(off, on, [("full@layout", "full@layout")]) == []


def test_compare_runs_pair_splits_at_the_equals_sign_outside_brackets(tmp_path, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("compare_runs", Path(__file__).resolve().parent.parent / "scripts/compare_runs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.split_pair("no_imagination=no_imagination[segmenter=noisy]") == (
        "no_imagination", "no_imagination[segmenter=noisy]")
    assert mod.split_pair("a[segmenter=noisy]=b") == ("a[segmenter=noisy]", "b")
    for bad in ("a=b=c", "=b", "a=", "ab"):
        with pytest.raises(mod.UsageError):
            mod.split_pair(bad)
    f = tmp_path / "results.jsonl"
    f.write_text("\n".join(json.dumps(r) for r in [_line("no_imagination", e, e % 2 == 0) for e in range(4)] +
                           [_line("no_imagination", e, True, cond="segmenter=noisy") for e in range(4)]))
    assert mod.main([str(tmp_path), str(f), "--pair", "no_imagination=no_imagination[segmenter=noisy]"]) == 0
    assert "| 4 | 0.50 → 1.00 | 2 / 0 |" in capsys.readouterr().out
    assert mod.main([str(tmp_path), str(f), "--groups", "bogus"]) == 2
