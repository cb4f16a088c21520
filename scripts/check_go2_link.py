#!/usr/bin/env python
"""Exercise the hardware path against the Go2 emulator over loopback DDS: Move drives the
emulated robot, killing the emulator trips the watchdog (StopMove + state_timeout fault),
restarting it recovers. Prints one JSON line (also the per-cycle overhead medians).

    python scripts/check_go2_link.py [--domain 41] [--scenario scenes/builtin/cat_behind_sofa.yaml]
"""

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from evaluation.cli import ArgumentParser, UsageError, fail, load_scenario_arg  # noqa: E402
from run_hardware_episode import wait_for  # noqa: E402


def start_emulator(scenario: str, domain: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(ROOT / "scripts/go2_emulator.py"), "--scenario", scenario,
                             "--domain", str(domain), "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)



def main(argv=None) -> int:
    ap = ArgumentParser(prog="check_go2_link.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=41)
    ap.add_argument("--scenario", default=str(ROOT / "scenes/builtin/cat_behind_sofa.yaml"))
    args = ap.parse_args(argv)
    try:  # before DDS or the emulator (evaluation/cli.py: one line, exit 2)
        load_scenario_arg(args.scenario)
    except UsageError as e:
        return fail("check_go2_link.py", e)
    import numpy as np

    from models.go2.params import load_go2_params
    from systems.robot.go2_sdk import Go2Link, Go2SdkConfig, init_dds
    from systems.robot.realsense_source import DdsFrameFeed, arrays_to_rgbd

    init_dds(args.domain, "lo")
    emu = start_emulator(args.scenario, args.domain)
    r = {}
    try:
        link = Go2Link(Go2SdkConfig(domain_id=args.domain), load_go2_params().limits)
        feed = DdsFrameFeed()
        r["state_up"] = wait_for(lambda: link.latest_state() is not None, 60.0)
        x0 = link.latest_state().X_WB[:2, 3].copy()
        t0 = time.monotonic()
        conv = []
        while time.monotonic() - t0 < 3.0:
            link.post_command([0.3, 0.0, 0.0])
            d = feed.poll(0)
            if d is not None:
                c0 = time.perf_counter()
                arrays_to_rgbd(d, np.eye(4), 0.0)
                conv.append(time.perf_counter() - c0)
            time.sleep(0.02)
        r["moved_m"] = float(np.linalg.norm(link.latest_state().X_WB[:2, 3] - x0))
        r["frames_received"] = feed.received
        stops_before = link.stats().stops
        emu.kill()
        emu.wait()
        t_kill = time.monotonic()
        for _ in range(50):
            link.post_command([0.3, 0.0, 0.0])
            time.sleep(0.02)
        st = link.stats()
        r["state_timeout_faults"] = st.faults.get("state_timeout", 0)
        r["stopmove_after_kill"] = st.stops > stops_before
        r["stopped_reason_after_kill"] = st.stopped_reason
        emu = start_emulator(args.scenario, args.domain)
        last = link.latest_state().received

        def fresh():
            link.post_command([0.0, 0.0, 0.0])
            s = link.latest_state()
            return s.received > last and link.stats().stopped_reason == ""
        r["recovered"] = wait_for(fresh, 60.0)
        r["recover_s_after_kill"] = round(time.monotonic() - t_kill, 2)
        moves = link.stats().move_call_s
        r["move_call_median_ms"] = 1e3 * statistics.median(moves) if moves else None
        r["feed_readback_median_ms"] = 1e3 * statistics.median(feed.convert_s) if feed.convert_s else None
        r["rgbd_convert_median_ms"] = 1e3 * statistics.median(conv) if conv else None
        r["faults"] = link.stats().faults
        link.close()
        feed.close()
    finally:
        emu.kill()
    print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
