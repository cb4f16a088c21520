"""scripts/calibrate_navigator.py: tuning is refused on evaluation seeds; the summary counts
successes, failure classes and paired wins / losses against the first config."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _module():
    spec = importlib.util.spec_from_file_location("calibrate_navigator", ROOT / "scripts" / "calibrate_navigator.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_evaluation_seeds_are_refused(tmp_path, capsys):
    mod = _module()
    assert mod.main(["--seeds", "100-101", "--configs", '{"a": {}}', "--out", str(tmp_path / "x.jsonl")]) == 2
    assert "calibration" in capsys.readouterr().err
    assert not (tmp_path / "x.jsonl").exists()


def test_summary_counts_classes_and_pairs():
    mod = _module()
    lines = [dict(name="a", seed=1, outcome="success", failure_class="success"),
             dict(name="a", seed=2, outcome="timeout", failure_class="stuck"),
             dict(name="b", seed=1, outcome="timeout", failure_class="never_moved"),
             dict(name="b", seed=2, outcome="success", failure_class="success")]
    text = mod.summarise(lines)
    assert "a: n=2 SR=1/2" in text and "'stuck': 1" in text and "'never_moved': 1" in text
    assert "b vs a: 2 paired, wins 1, losses 1" in text
    assert mod.trace_name("occlusion", "a", 5001) == "occlusion_5001__a.npz"
