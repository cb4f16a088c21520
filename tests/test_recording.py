"""Recording and replay (issue 7, item 5): format round trip, a recorded simulation episode
replayed through the navigator gives the same commands, truncated / corrupt files are refused."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from systems.robot.recording import FIELDS, RecordingError, RecordingWriter, read_recording
from systems.types import RgbdFrame

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))


def _frame(i, labels=True):
    rng = np.random.default_rng(i)
    return RgbdFrame(rgb=rng.integers(0, 255, (6, 8, 3), dtype=np.uint8),
                     depth=rng.random((6, 8)).astype(np.float32),
                     labels=rng.integers(0, 9, (6, 8)).astype(np.int32) if labels else np.zeros((0, 0), np.int32),
                     K=np.array([[5.0, 0, 4], [0, 5.0, 3], [0, 0, 1]]), X_WC=np.eye(4) * (1 + i) / (1 + i),
                     timestamp=0.2 * i, source="sim_vtk")


def _write(path, n_steps=12):
    dut = RecordingWriter(path, dict(variant="no_imagination", note="test"), frames_per_chunk=2)
    frames = []
    for k in range(n_steps):
        f = _frame(k // 2, labels=(k // 2) != 3)  # a new frame every 2nd step; frame 3 without labels
        if k % 2 == 0:
            frames.append(f)
        X = np.eye(4)
        X[0, 3] = 0.1 * k
        dut.add(0.1 * k, f, X, [0.1 * k, 0, 0], [0.2, 0.0, 0.01 * k])
    dut.close({"outcome": "timeout"})
    return frames


def test_format_round_trips_and_describes_itself(tmp_path):
    path = tmp_path / "a.rec"
    frames = _write(path)
    header = json.loads((path / "header.json").read_text())
    assert header["format"] == "schrodinger_nav.recording" and header["version"] == 1
    assert set(header["fields"]) == set(FIELDS) and header["fields"]["depth"]["units"] == "m"
    assert header["metadata"]["variant"] == "no_imagination"
    rec = read_recording(path)
    assert rec.complete and rec.n_frames == 6 and len(rec.chunks) == 4  # chunked: 2 frames each + the last sample
    assert rec.index["summary"]["outcome"] == "timeout"
    np.testing.assert_array_equal(rec.samples["sample_t"], 0.1 * np.arange(12))
    np.testing.assert_array_equal(rec.samples["frame_index"], np.arange(12) // 2)
    np.testing.assert_array_equal(rec.samples["velocity_command"][:, 2], 0.01 * np.arange(12))
    assert rec.samples["X_WB"][5][0, 3] == 0.5
    for i, f in enumerate(frames):
        g = rec.frame(i)
        for k in ("rgb", "depth", "K", "X_WC"):
            np.testing.assert_array_equal(getattr(g, k), getattr(f, k))
        np.testing.assert_array_equal(g.labels, f.labels)  # frame 3: 0x0 (no labels) round-trips
        assert g.timestamp == f.timestamp and g.source == "sim_vtk"
    assert rec.frame(3).labels.shape == (0, 0)


def test_truncated_or_corrupt_recordings_are_refused(tmp_path):
    good = tmp_path / "good.rec"
    _write(good)
    # A chunk cut short (disk full / copied half-way).
    bad = tmp_path / "trunc.rec"
    shutil.copytree(good, bad)
    c = bad / "chunk_000001.npz"
    c.write_bytes(c.read_bytes()[:-100])
    with pytest.raises(RecordingError, match="chunk_000001.npz.*truncated"):
        read_recording(bad)
    # Same size, flipped bytes.
    bad2 = tmp_path / "flip.rec"
    shutil.copytree(good, bad2)
    c = bad2 / "chunk_000000.npz"
    b = bytearray(c.read_bytes())
    b[len(b) // 2] ^= 0xFF
    c.write_bytes(bytes(b))
    with pytest.raises(RecordingError, match="sha256"):
        read_recording(bad2)
    # The writer never closed (killed): no index.json.
    bad3 = tmp_path / "open.rec"
    shutil.copytree(good, bad3)
    (bad3 / "index.json").unlink()
    (bad3 / "chunk_000002.npz").write_bytes(b"PK\x03\x04torn")  # the torn last chunk
    with pytest.raises(RecordingError, match="not closed"):
        read_recording(bad3)
    part = read_recording(bad3, allow_incomplete=True)
    assert not part.complete and part.n_frames == 4 and len(part.samples["sample_t"]) == 7
    # Not a recording at all.
    (tmp_path / "x").mkdir()
    with pytest.raises(RecordingError, match="header.json"):
        read_recording(tmp_path / "x")
    hdr = json.loads((good / "header.json").read_text())
    hdr["version"] = 99
    (bad / "header.json").write_text(json.dumps(hdr))
    with pytest.raises(RecordingError, match="version 99"):
        read_recording(bad)
    # The replay CLI says so and exits 2.
    out = subprocess.run([sys.executable, str(ROOT / "scripts/replay.py"), str(bad2)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "sha256" in out.stderr


def test_recorded_sim_episode_replays_to_the_same_commands(tmp_path):
    import simulate
    from replay import replay
    path = tmp_path / "ep.rec"
    res = tmp_path / "r.json"
    assert simulate.main(["--scenario", str(ROOT / "scenes/builtin/cat_behind_sofa.yaml"), "--max-steps", "10",
                          "--record-data", str(path), "--out", str(res)]) == 0
    result = json.loads(res.read_text())
    assert result["recording"]["frames"] >= 25 and result["steps"] == 10
    rec = read_recording(path)
    assert rec.metadata["target"] == "cat" and rec.metadata["variant"] == "no_imagination"
    assert np.abs(rec.samples["velocity_command"]).max() > 0.1  # the navigator did command motion
    r = replay(path)
    assert r["replayed_steps"] > 90 and r["matched_samples"] == r["replayed_steps"]
    assert r["max_command_diff"] == 0.0 and r["diverging_samples"] == 0
    assert r["replay_decisions"] == result["decisions"] == r["recorded_decisions"]
