"""Meshcat recording -> self-contained HTML that loads and draws in headless Chromium."""

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from diagrams.meshcat_viz import MakeLocalMeshcat, frustum_segments

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")


def test_frustum_segments_reach_the_image_corners():
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    start, end = frustum_segments(K, 64, 48, 2.0)
    assert start.shape == end.shape == (3, 8)
    np.testing.assert_allclose(start[:, :4], 0.0)
    np.testing.assert_allclose(end[:, 0], [-0.64, -0.48, 2.0])
    np.testing.assert_allclose(end[:, 2], [0.64, 0.48, 2.0])


def test_meshcat_is_bound_to_localhost():
    dut = MakeLocalMeshcat()
    assert dut.web_url().startswith("http://localhost:")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay")
    html, result = out / "episode.html", out / "result.json"
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "simulate.py"), "--scenario",
         str(REPO / "scenes" / "builtin" / "cat_behind_sofa.yaml"), "--policy", "scripted",
         "--resolution", "64x48", "--max-steps", "40", "--record", str(html), "--out", str(result)],
        capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return html, json.loads(result.read_text())


def test_scripted_episode_result(recorded):
    _, result = recorded
    for key in ("scenario", "variant", "outcome", "success", "spl", "dtg_m", "path_length_m", "steps",
                "sim_time_s", "wall_time_s", "collisions", "hazard_entries"):
        assert key in result
    assert result["scenario"] == "cat_behind_sofa" and result["variant"] == "scripted"
    assert result["outcome"] == "success" and result["spl"] > 0.8  # the ground-truth demo path


def test_recorded_html_is_self_contained(recorded):
    html, _ = recorded
    text = html.read_text()
    assert len(text) > 100_000
    assert "animation" in text.lower()
    assert "http://" not in text.split("<script", 1)[0]  # nothing to fetch before the viewer


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed")
def test_recorded_html_renders_in_headless_chromium(recorded, tmp_path):
    import cv2  # noqa: PLC0415

    html, _ = recorded
    shot = tmp_path / "shot.png"
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run(
            [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={profile}", f"--screenshot={shot}",
             "--window-size=800,600", "--virtual-time-budget=5000", html.as_uri()],
            capture_output=True, timeout=120)
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (600, 800)
    # A blank page (or an empty Meshcat background) is nearly uniform; the scene is not.
    assert float(image.reshape(-1, 3).astype(float).std(axis=0).mean()) > 15.0
    # The category colours are there: the sofa's purple (0.55, 0.25, 0.45), lit.
    b, g, r = (image[..., i].astype(int) for i in range(3))
    purple = (r > g + 40) & (b > g + 20)
    assert purple.mean() > 0.005
