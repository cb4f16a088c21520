"""End-to-end hardware path (issue 7): the navigator on the hardware station over loopback DDS
against the Go2 emulator; killing the emulator mid-episode trips the watchdog (StopMove, faults
reported by the station), restarting it recovers and the episode carries on."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DIAGNOSTICS = ("outcome", "message", "steps", "path_length_m", "dtg_m", "faults", "first_target_sighting_step")


def _real_time_episode(tmp_path, args: list[str], attempts: int = 2) -> tuple[dict, list[dict]]:
    """run_hardware_episode.py with ``args``: (result of the last attempt, diagnostics of every
    attempt). The emulator episode runs in wall-clock time, so its path depends on scheduling:
    on a loaded 2-core CI machine one of ~20 runs has timed out (a run that takes 54-68 of its
    120 steps alone). A non-success is retried once, in a fresh work dir; both attempts are in
    the failure message. Anything but the outcome (exit code, faults, counts) is not retried.
    The budget is 240 steps, not the script's 120: starved of CPU the station's frames and scans go
    stale and the collision monitor slows the robot, as it should (a 120-step timeout 2.2 m short
    with 27 stale frames and 94 slow ticks); a run that succeeds ends at its STOP either way."""
    tried = []
    for k in range(attempts):
        work = tmp_path / f"attempt{k}"
        work.mkdir()
        out_json = work / "r.json"
        out = subprocess.run([sys.executable, str(ROOT / "scripts/run_hardware_episode.py"), *args,
                              "--max-steps", "240", "--work-dir", str(work), "--out", str(out_json)],
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
        r = json.loads(out_json.read_text())["hardware"]
        tried.append({k2: r.get(k2) for k2 in DIAGNOSTICS})
        if r["outcome"] == "success":
            break
    return r, tried


def test_kill_and_restart_emulator_mid_episode(tmp_path):
    pytest.importorskip("unitree_sdk2py")
    pytest.importorskip("cyclonedds")
    pytest.importorskip("pyrealsense2")
    domain = 200 + os.getpid() % 30  # clear of tests/test_hardware_station.py's 40..189
    out_json = tmp_path / "r.json"
    out = subprocess.run([sys.executable, str(ROOT / "scripts/run_hardware_episode.py"), "--domain", str(domain),
                          "--max-steps", "24", "--kill-at", "3", "--restart-after", "0.5",
                          "--work-dir", str(tmp_path), "--out", str(out_json)],
                         cwd=ROOT, capture_output=True, text=True, timeout=150)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    r = json.loads(out_json.read_text())["hardware"]
    assert r["outcome"] in ("success", "timeout", "false_stop"), r.get("message")
    wd = r["watchdog"]
    # Detected by the Go2 link's state watchdog (0.3 s) and stopped; the in-diagram SafetyFilter
    # stops the command too once the camera frames are 0.5 s old.
    assert wd["detect_state_timeout_s"] is not None and wd["detect_state_timeout_s"] < 0.6
    assert wd["stopmove_after_kill_s"] is not None and wd["stopmove_after_kill_s"] < 0.8
    assert wd["safety_filter_stop_s"] is not None and wd["safety_filter_reason"] == "sensor_timeout"
    assert r["station_faults"].get("go2.state_timeout", 0) >= 1
    assert r["station_faults"].get("safety.sensor_timeout", 0) >= 1
    # The restarted emulator (resuming at the last pose) is picked up and the robot moves again.
    assert wd["recovered"] and wd["move_after_restart_s"] is not None
    assert r["emulator_segments"] == 2 and r["decisions"] == r["steps"]
    # The restarted emulator resumed where the killed one left off (its last ground-truth sample).
    sys.path.insert(0, str(ROOT / "scripts"))
    from go2_emulator import read_gt_log
    log = read_gt_log(tmp_path / "emulator_gt.jsonl")
    seg = log["segments"]
    last_old = [s for s in log["samples"] if s["segment"] == seg[0]][-1]
    first_new = [s for s in log["samples"] if s["segment"] == seg[1]][0]
    assert abs(first_new["xy"][0] - last_old["xy"][0]) + abs(first_new["xy"][1] - last_old["xy"][1]) < 1e-6


def test_emulated_episode_with_the_remote_segmenter(tmp_path):
    """Issue 18 acceptance: the DDS emulator episode with the remote segmenter (the simulated
    ground-truth backend behind the service) succeeds on cat_behind_sofa, every frame's labels
    come through the service, and the mapper reports no label_shape_mismatch (~35 s, real time)."""
    pytest.importorskip("unitree_sdk2py")
    pytest.importorskip("cyclonedds")
    pytest.importorskip("pyrealsense2")
    pytest.importorskip("fastapi")
    domain = 190 + os.getpid() % 10  # clear of the test above (200..229) and of test_hardware_station.py (40..189); DDS ids stop at 232
    r, tried = _real_time_episode(tmp_path, ["--domain", str(domain), "--segmenter", "remote"])
    assert r["outcome"] == "success", (tried, r.get("segmentation"))
    seg = r["segmentation"]
    assert seg["segmenter"] == "remote" and seg["completed"] >= 20 and seg["failed"] == 0 and seg["timeouts"] == 0
    assert r["faults"].get("mapper.label_shape_mismatch", 0) == 0 and r["faults"].get("mapper.segmenter_error", 0) == 0


def test_emulated_episode_with_the_l1_lidar_feeding_the_collision_monitor(tmp_path):
    """Issue 17: the emulator publishes the simulated L1's cloud (PointCloud2, odometry frame) over
    DDS; the hardware station decodes it and the collision monitor takes the scans in (~35 s)."""
    pytest.importorskip("unitree_sdk2py")
    pytest.importorskip("cyclonedds")
    pytest.importorskip("pyrealsense2")
    domain = 230 + os.getpid() % 3  # clear of the tests above (190..229) and test_hardware_station.py (40..189)
    r, tried = _real_time_episode(tmp_path, ["--domain", str(domain), "--lidar", "--collision-monitor", "on"])
    assert r["outcome"] == "success", (tried, r.get("collision_monitor"))
    assert r["lidar"]["messages"] >= 50 and r["lidar"]["refused"] == 0
    cm = r["collision_monitor"]
    assert cm["lidar"] is True and cm["scans"] >= 50 and cm["fault_kinds"].get("stale_scan", 0) <= 1
