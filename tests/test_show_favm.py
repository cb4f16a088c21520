"""scripts/show_favm.py: the FAVM construction figure and its JSON summary (fast: small renders)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenes" / "builtin" / "cat_behind_sofa.yaml"


@pytest.fixture(scope="module")
def show_favm():
    spec = importlib.util.spec_from_file_location("show_favm", REPO / "scripts" / "show_favm.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def oracle_run(show_favm, tmp_path_factory):
    out = tmp_path_factory.mktemp("favm")
    png, js = out / "favm.png", out / "favm.json"
    rc = show_favm.main(["--scenario", str(SCENARIO), "--world-model", "oracle", "--out", str(png),
                         "--json", str(js), "--width", "320"])
    return rc, png, js


def test_oracle_figure_and_json(oracle_run):
    import matplotlib.image as mpimg

    rc, png, js = oracle_run
    assert rc == 0
    assert png.stat().st_size > 100_000
    img = mpimg.imread(png)
    assert img.shape[0] > 1000 and img.shape[1] > 1000
    assert float(np.std(img[..., :3])) > 0.05  # not a blank canvas
    doc = json.loads(js.read_text())
    for key in ("candidates", "argmax_obs", "argmax_aff", "changed", "per_trajectory", "world_model", "is_oracle"):
        assert key in doc
    assert doc["world_model"] == "oracle" and doc["is_oracle"] is True
    assert isinstance(doc["candidates"], int) and doc["candidates"] > 0
    for key in ("argmax_obs", "argmax_aff"):
        assert len(doc[key]) == 2 and all(np.isfinite(doc[key]))
    assert isinstance(doc["changed"], bool)
    assert doc["changed"] == (doc["argmax_obs"] != doc["argmax_aff"])
    # GT clearance (the default): the builtin scene gives all three reveal directions.
    assert set(doc["per_trajectory"]) == {"L", "R", "U"}
    for terms in doc["per_trajectory"].values():
        assert set(terms) >= {"S_max", "E_max", "R_max"}
        assert all(np.isfinite(terms[k]) and terms[k] >= 0 for k in ("S_max", "E_max", "R_max"))
    # The oracle's L future reveals the cat behind the sofa: only it carries target cues.
    assert doc["per_trajectory"]["L"]["S_max"] > 0


def test_title_names_the_oracle_and_beta_one_keeps_the_observation_argmax(show_favm):
    d = show_favm.build_decision(str(SCENARIO), "oracle", beta=1.0, width=320)
    assert "ORACLE" in show_favm.make_title(d) and "UPPER BOUND" in show_favm.make_title(d)
    doc = show_favm.summary(d)
    assert doc["changed"] is False and doc["argmax_obs"] == doc["argmax_aff"]
    # m_aff is a convex combination of two maps normalised to [0, 1].
    assert np.all(d["m_aff"] >= -1e-9) and np.all(d["m_aff"] <= 1 + 1e-9)
    assert np.allclose(d["m_aff"], d["m_bar"])
