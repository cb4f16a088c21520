#!/usr/bin/env python
"""An end-to-end episode over the real transport: navigator + hardware station <-> DDS <-> Go2 emulator.

    python scripts/run_hardware_episode.py [--scenario scenes/builtin/cat_behind_sofa.yaml] \
        [--variant no_imagination | --variant full --world-model layout] [--domain 42] \
        [--compare-sim] [--kill-at 6 --restart-after 1] [--record-data out/run.rec] [--out out/hw.json]

Starts scripts/go2_emulator.py as a subprocess (loopback DDS, domain ``--domain``), builds the
navigator (diagrams/navigator.AddNavigator / ConnectNavigator, the same sub-diagram as in
simulation) on ``MakeNavigationStation(scenario, hardware=True)`` and runs the Simulator at
real-time rate 1, one decision step (0.5 s) at a time, until the navigator's STOP, a hazard,
or ``--max-steps``. It ends in StopMove (CloseHardwareStation) and SIGTERM to the emulator.

Metrics: the hardware station has no gt_* ports, so the ground truth comes from the emulator:
``--gt-out`` of scripts/go2_emulator.py (JSON lines, one per 0.1 s of emulator time: xy, yaw,
collision / hazard counts; flushed line by line, so it survives a SIGKILL). This script feeds
that trajectory to evaluation/metrics.episode_metrics exactly as evaluation/episode.run_episode
feeds its gt_X_WB samples (0.1 s), so SPL / DTG / path length are comparable. ``--compare-sim``
also runs run_episode on the same scenario / variant and prints both.

Watchdog acceptance: ``--kill-at S`` SIGKILLs the emulator S seconds (episode time) into the
episode and ``--restart-after S`` starts a new one S seconds later that resumes at the last
ground-truth pose (``--resume-from``). The result's "watchdog" block gives the wall-clock
times from the kill to the Go2 link's state_timeout fault and its StopMove, to the in-diagram
SafetyFilter's sensor_timeout, and from the restart to fresh state, to the first frame and to
the first Move after it.

Segmenter (issue 18): ``--segmenter remote`` puts the hardware station's segmentation stage on
the remote segmenter: with ``--segmenter-url`` a running scripts/serve_segmenter.py, else an
in-process service on 127.0.0.1 with the simulated ground-truth backend (the emulator's labels
sent along, ``send_labels``: simulation only). The result gains "segmentation" (the stage's
status: completed, failed, timeouts, latency) and the mapper's faults show whether any frame
reached the mapper without a label image of its depth's shape (``mapper.label_shape_mismatch``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402

from evaluation.cli import (ArgumentParser, UsageError, check_collision_monitor, fail, load_scenario_arg,  # noqa: E402
                            parse_resolution)
from evaluation.runner import json_safe  # noqa: E402

STEP_S = 0.5  # one decision step
PATH_SAMPLE_S = 0.1  # sub-step (the emulator's ground truth is sampled at this period too)
DEFAULT_SCENARIO = str(ROOT / "scenes/builtin/cat_behind_sofa.yaml")


def start_emulator(scenario: str, domain: int, gt_path: str, resolution: str, log_path: str,
                   lidar: bool = False) -> subprocess.Popen:
    log = open(log_path, "a")
    return subprocess.Popen([sys.executable, str(ROOT / "scripts/go2_emulator.py"), "--scenario", scenario,
                             "--domain", str(domain), "--resolution", resolution, "--gt-out", gt_path,
                             "--resume-from", gt_path] + (["--lidar"] if lidar else []),
                            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


class LinkMonitor(threading.Thread):
    """Polls the Go2 link (and the frame feed) every 5 ms on the wall clock and timestamps the
    transitions the watchdog report needs."""

    def __init__(self, link, feed):
        super().__init__(daemon=True, name="link_monitor")
        self.link, self.feed = link, feed
        self.events: list[tuple[float, str]] = []
        self._stop = threading.Event()

    def run(self):
        prev_reason, prev_stops, prev_moves, prev_frames = None, None, None, None
        prev_state = None
        while not self._stop.is_set():
            st = self.link.stats()
            s = self.link.latest_state()
            now = time.monotonic()
            if st.stopped_reason != prev_reason:
                self.events.append((now, f"reason:{st.stopped_reason}"))
            if prev_stops is not None and st.stops > prev_stops:
                self.events.append((now, "stopmove"))
            if prev_moves is not None and st.moves > prev_moves:
                self.events.append((now, "move"))
            recv = getattr(self.feed, "received", 0)
            if prev_frames is not None and recv > prev_frames:
                self.events.append((now, "frame"))
            if s is not None and (prev_state is None or s.received != prev_state):
                self.events.append((now, "state"))
            prev_reason, prev_stops, prev_moves, prev_frames = st.stopped_reason, st.stops, st.moves, recv
            prev_state = s.received if s is not None else None
            time.sleep(0.005)

    def first(self, kind: str, after: float, *, prefix: bool = False) -> float | None:
        for t, k in self.events:
            if t >= after and (k.startswith(kind) if prefix else k == kind):
                return t
        return None

    def stop(self):
        self._stop.set()


def wait_for(pred, timeout: float) -> bool:
    """Polls ``pred`` every 50 ms until it holds (True) or ``timeout`` seconds pass (False)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return False


def remote_segmenter_spec(url: str):
    """(SegmenterSpec for the remote segmenter, the in-process server or None). Without ``url``: a
    service on 127.0.0.1 serving the simulated ground-truth segmenter (labels sent along)."""
    from systems.perception.instances import RasterizeConfig
    from systems.perception.remote_segmenter import (RemoteSegmenterConfig, SimulatedInstanceBackend,
                                                     create_app)
    from systems.perception.segmentation import GroundTruthSegmenter
    from systems.perception.segmenters import SegmenterSpec
    from systems.remote_http import ServerThread

    server = None
    if not url:
        server = ServerThread(create_app(SimulatedInstanceBackend(GroundTruthSegmenter()))).__enter__()
        url = server.base_url
    remote = RemoteSegmenterConfig(base_url=url, send_labels=server is not None,
                                   rasterize=RasterizeConfig(min_score=0.0))
    return SegmenterSpec(kind="remote", remote=remote), server


def run_hardware_episode(args) -> dict:
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from diagrams.hardware_station import CloseHardwareStation, HardwareStationConfig, hardware_navigator_config
    from diagrams.navigator import AddNavigator, ConnectNavigator, make_task
    from diagrams.station import MakeNavigationStation
    from evaluation.episode import _add_navigator_stats, navigator_config_for_variant
    from evaluation.metrics import episode_metrics
    from scenes.ground_truth import GroundTruth
    from go2_emulator import gt_totals, read_gt_log
    from scenes.grid import build_nav_grid
    from scenes.scenario import load_scenario
    from models.go2.params import load_go2_params
    from systems.robot.go2_sdk import Go2SdkConfig, init_dds
    from systems.robot.go2_lidar import Go2LidarConfig

    wall0 = time.perf_counter()
    scenario = load_scenario(args.scenario)
    go2 = load_go2_params()
    gt = GroundTruth.build(scenario, build_nav_grid(scenario))
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="hw_episode_"))
    work.mkdir(parents=True, exist_ok=True)
    gt_path = str(work / "emulator_gt.jsonl")
    emu_log = str(work / "emulator.log")
    for p in (gt_path, emu_log):
        Path(p).unlink(missing_ok=True)
    out = dict(scenario=scenario.name, variant=args.variant, transport=f"dds domain {args.domain} on lo",
               outcome="error", message="", gt_log=gt_path, emulator_log=emu_log)

    init_dds(args.domain, "lo")
    emu = start_emulator(args.scenario, args.domain, gt_path, args.resolution, emu_log,
                             lidar=getattr(args, "lidar", False))
    station = recorder = seg_server = None
    try:
        cfg = HardwareStationConfig(go2=Go2SdkConfig(domain_id=args.domain),
                                    lidar=Go2LidarConfig(enabled=getattr(args, "lidar", False)))
        if getattr(args, "segmenter", "none") == "remote":
            cfg.segmenter, seg_server = remote_segmenter_spec(getattr(args, "segmenter_url", ""))
        builder = DiagramBuilder()
        station = builder.AddNamedSystem("station", MakeNavigationStation(scenario, hardware=True, config=cfg))
        # Imagination in the hardware station's non-blocking mode (threaded: the job runs off the loop).
        nav_cfg = hardware_navigator_config(navigator_config_for_variant(
            args.variant, args.seed, world_model=args.world_model, latency=args.latency, wait=True))
        if getattr(args, "collision_monitor", ""):  # the same place as in simulation: after the command mux
            from evaluation.episode import collision_monitor_config_of
            nav_cfg = dataclasses.replace(nav_cfg, collision_monitor=collision_monitor_config_of(args.collision_monitor))
        task = make_task(scenario.target, scenario.instruction)
        nav = AddNavigator(builder, task, nav_cfg, go2, None, name="nav", scenario=scenario)
        ConnectNavigator(builder, nav, rgbd=station.GetOutputPort("rgbd"), X_WB=station.GetOutputPort("X_WB"),
                         base_velocity=station.GetOutputPort("base_velocity"),
                         velocity_command=station.GetInputPort("velocity_command"),
                         safety=False,  # the hardware station has its SafetyFilter inside
                         lidar_scan=station.GetOutputPort("lidar_scan") if station.HasOutputPort("lidar_scan") else None)
        if args.record_data:
            from systems.robot.recording import AddEpisodeRecorder
            recorder = AddEpisodeRecorder(
                builder, args.record_data, rgbd=station.GetOutputPort("rgbd"), X_WB=station.GetOutputPort("X_WB"),
                base_velocity=station.GetOutputPort("base_velocity"),
                velocity_command=nav["mux"].GetOutputPort("velocity_command"),
                metadata=dict(scenario=scenario.name, scenario_file=str(args.scenario), target=scenario.target,
                              instruction=scenario.instruction, variant=args.variant, world_model=args.world_model,
                              seed=args.seed, latency=args.latency, wait=True,
                              segmenter="remote" if args.segmenter == "remote" else "ground_truth",
                              resolution=args.resolution, station="hardware (DDS emulator)"))
        diagram = builder.Build()
        link = station.GetSubsystemByName("go2").link
        feed = station.GetSubsystemByName("camera").camera
        safety = station.GetSubsystemByName("safety")
        t_wait = time.monotonic()
        up = wait_for(lambda: link.latest_state() is not None and getattr(feed, "received", 1) > 0, args.startup_timeout)
        out["emulator_startup_s"] = round(time.monotonic() - t_wait, 2)
        if not up:
            raise RuntimeError(f"emulator not up after {args.startup_timeout} s (see {emu_log})")
        monitor = LinkMonitor(link, feed)
        monitor.start()
        faults0 = dict(link.stats().faults)  # start-up onsets (before the emulator was up) are not episode faults

        context = diagram.CreateDefaultContext()
        simulator = Simulator(diagram, context)
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        sel, sel_ctx = nav["selector"], nav["selector"].GetMyContextFromRoot(context)
        safety_ctx = safety.GetMyContextFromRoot(context)
        odom_xy = [link.latest_state().X_WB[:2, 3].copy()]
        stopped = hazard = False
        steps = 0
        t_kill = t_restart = None
        safety_trip_wall = safety_trip_sim = None
        lag = []
        t_run0 = time.monotonic()
        sub = int(round(STEP_S / PATH_SAMPLE_S))
        while steps < args.max_steps:
            for k in range(sub):
                t_next = steps * STEP_S + (k + 1) * PATH_SAMPLE_S
                simulator.AdvanceTo(t_next)
                lag.append((time.monotonic() - t_run0) - t_next)
                odom_xy.append(station.GetOutputPort("X_WB").Eval(
                    station.GetMyContextFromRoot(context)).translation()[:2].copy())
                if args.kill_at is not None and t_kill is None and t_next >= args.kill_at:
                    emu.kill()
                    emu.wait()
                    t_kill = time.monotonic()
                    out["killed_at_sim_s"] = round(t_next, 2)
                if t_kill is not None and t_restart is None and args.restart_after is not None \
                        and time.monotonic() - t_kill >= args.restart_after:
                    emu = start_emulator(args.scenario, args.domain, gt_path, args.resolution, emu_log,
                             lidar=getattr(args, "lidar", False))
                    t_restart = time.monotonic()
                    out["restarted_at_sim_s"] = round(context.get_time(), 2)
                if t_kill is not None and safety_trip_wall is None:
                    ss = safety.GetOutputPort("safety_status").Eval(safety_ctx)
                    if ss.stopped:
                        safety_trip_wall, safety_trip_sim = time.monotonic(), context.get_time()
                        out["safety_reason_after_kill"] = ss.reason
            steps += 1
            log = read_gt_log(gt_path)
            if log["samples"] and log["samples"][-1]["in_hazard"]:
                hazard = True
                break
            status = sel.GetOutputPort("navigator_status").Eval(sel_ctx)
            if status.stop:
                stopped = True
                break
        out["sim_time_s"] = context.get_time()
        out["realtime_lag_s"] = dict(median=float(np.median(lag)), max=float(np.max(lag))) if lag else {}
        monitor.stop()
        # End in StopMove, then let the emulator write its final ground truth.
        go2_status = station.GetSubsystemByName("go2").GetOutputPort("go2_status").Eval(
            station.GetSubsystemByName("go2").GetMyContextFromRoot(context))
        safety_status = safety.GetOutputPort("safety_status").Eval(safety_ctx)
        seg_status = None
        if station.HasSubsystemNamed("segmentation"):
            stage = station.GetSubsystemByName("segmentation")
            seg_status = stage.GetOutputPort("segmentation_status").Eval(stage.GetMyContextFromRoot(context))
        if station.HasSubsystemNamed("lidar"):  # the L1's clouds over DDS (--lidar)
            ls = station.GetSubsystemByName("lidar").link.stats()
            out["lidar"] = dict(messages=ls.messages, refused=ls.refused, last_error=ls.last_error)
        CloseHardwareStation(station)
        station = None
        time.sleep(0.3)  # a few more state samples: the robot at rest after StopMove
        emu.send_signal(signal.SIGTERM)
        emu.wait(timeout=20)
        log = read_gt_log(gt_path)
        xy = [np.array(scenario.start.xy, float)] + [np.array(s["xy"], float) for s in log["samples"]]
        tot = gt_totals(log)
        m = episode_metrics(gt, xy_history=np.array(xy), stopped=stopped, ended_in_hazard=hazard or tot["in_hazard"],
                            error=False, steps=steps, sim_time_s=out["sim_time_s"], collisions=tot["collisions"],
                            hazard_entries=tot["hazard_entries"])
        out.update(dataclasses.asdict(m))
        out["final_xy"] = [float(v) for v in xy[-1]]
        out["odom_final_xy"] = [float(v) for v in odom_xy[-1]]
        out["odom_vs_gt_final_m"] = float(np.linalg.norm(np.asarray(odom_xy[-1]) - xy[-1]))
        out["emulator_segments"] = len(log["segments"])
        _add_navigator_stats(out, nav, context)
        if seg_status is not None:
            out["segmentation"] = dict(segmenter=seg_status.segmenter, submitted=seg_status.submitted,
                                       completed=seg_status.completed, failed=seg_status.failed,
                                       timeouts=seg_status.timeouts, stale_outputs=seg_status.stale_outputs,
                                       latency_median_s=float(np.median(seg_status.latencies_s))
                                       if seg_status.latencies_s else None,
                                       latency_max_s=seg_status.latency_max_s, faults=dict(seg_status.faults),
                                       last_error=seg_status.last_error)
        if recorder is not None:
            recorder.close({k: out.get(k) for k in ("outcome", "steps", "decisions", "spl", "sim_time_s")})
            out["recording"] = recorder.summary()
        out["station_faults"] = dict(
            {f"safety.{k}": int(v) for k, v in safety_status.faults.items() if v},
            **{f"go2.{k}": int(v) - faults0.get(k, 0) for k, v in go2_status.faults.items()
               if int(v) - faults0.get(k, 0)})
        out["stopmove_calls"] = int(link.stats().stops)
        out["move_calls"] = int(link.stats().moves)
        if t_kill is not None:
            wd = dict(kill_wall=t_kill)
            t_reason = monitor.first("reason:state_timeout", t_kill)
            t_stop = monitor.first("stopmove", t_kill)
            wd["detect_state_timeout_s"] = None if t_reason is None else round(t_reason - t_kill, 3)
            wd["stopmove_after_kill_s"] = None if t_stop is None else round(t_stop - t_kill, 3)
            wd["safety_filter_stop_s"] = None if safety_trip_wall is None else round(safety_trip_wall - t_kill, 3)
            wd["safety_filter_reason"] = out.pop("safety_reason_after_kill", "")
            if t_restart is not None:
                wd["restart_after_kill_s"] = round(t_restart - t_kill, 3)
                t_state = monitor.first("state", t_restart)
                t_frame = monitor.first("frame", t_restart)
                t_clear = monitor.first("reason:", t_restart)  # exactly "reason:" = the link is clear
                t_move = monitor.first("move", t_clear) if t_clear is not None else None
                for key, t in (("state_after_restart_s", t_state), ("frame_after_restart_s", t_frame),
                               ("link_clear_after_restart_s", t_clear), ("move_after_restart_s", t_move)):
                    wd[key] = None if t is None else round(t - t_restart, 3)
                wd["recovered"] = t_state is not None and t_clear is not None and t_frame is not None
            wd.pop("kill_wall")
            out["watchdog"] = wd
        out["message"] = ""
    except Exception as e:  # noqa: BLE001 - a failure is a result
        out.update(outcome="error", message=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8))
    finally:
        if recorder is not None and not recorder.writer.closed:
            recorder.close({"outcome": "error"})
        if station is not None:
            try:
                CloseHardwareStation(station)
            except Exception:  # noqa: BLE001
                pass
        if seg_server is not None:
            seg_server.__exit__(None, None, None)
        if emu.poll() is None:
            emu.send_signal(signal.SIGTERM)
            try:
                emu.wait(timeout=20)
            except subprocess.TimeoutExpired:
                emu.kill()
    out["wall_time_s"] = time.perf_counter() - wall0
    return out


def compare_lines(hw: dict, sim: dict) -> str:
    keys = ("outcome", "spl", "dtg_m", "path_length_m", "shortest_path_m", "steps", "sim_time_s", "collisions",
            "decisions", "final_xy", "wall_time_s")

    def f(v):
        if isinstance(v, float):
            return f"{v:.3f}"
        if isinstance(v, list):
            return "[" + ", ".join(f"{x:.2f}" for x in v) + "]"
        return str(v)
    rows = [f"{'':18s} {'DDS + emulator':>20s} {'simulation':>20s}"]
    rows += [f"{k:18s} {f(hw.get(k)):>20s} {f(sim.get(k)):>20s}" for k in keys]
    return "\n".join(rows)



def main(argv=None) -> int:
    from evaluation.episode import NAVIGATOR_VARIANTS, WORLD_MODELS
    ap = ArgumentParser(prog="run_hardware_episode.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO)
    ap.add_argument("--variant", default="no_imagination", choices=list(NAVIGATOR_VARIANTS))
    ap.add_argument("--world-model", default="layout", choices=list(WORLD_MODELS))
    ap.add_argument("--latency", default="measured",
                    help="imagination latency of --compare-sim's simulation run (measured | fixed:SECONDS); the "
                         "hardware station's imagination is non-blocking (threaded): its latency is the job's wall time")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--domain", type=int, default=42, help="DDS domain id (the real Go2 uses 0)")
    ap.add_argument("--resolution", default="320x240", help="emulated camera WxH (run_episode's default)")
    ap.add_argument("--max-steps", type=int, default=120, help="decision steps (0.5 s each; default 60 s)")
    ap.add_argument("--startup-timeout", type=float, default=90.0, help="s to wait for the emulator")
    ap.add_argument("--kill-at", type=float, default=None, help="SIGKILL the emulator at this episode time (s)")
    ap.add_argument("--restart-after", type=float, default=None, help="restart it this many wall s after the kill")
    ap.add_argument("--compare-sim", action="store_true", help="also run the pure-simulation episode")
    ap.add_argument("--record-data", default="", metavar="FILE", help="record frames, poses, commands (systems/robot/recording.py)")
    ap.add_argument("--work-dir", default="", help="emulator ground truth + log here (default: a temp dir)")
    ap.add_argument("--out", default="", metavar="RESULT.json")
    ap.add_argument("--lidar", action="store_true", help="the L1 LiDAR: the emulator publishes its cloud, the "
                    "station subscribes (systems/robot/go2_lidar.py) and the collision monitor uses it")
    ap.add_argument("--collision-monitor", default="", metavar="on|off|FILE.yaml",
                    help="the collision monitor after the navigator's command (systems/control/collision_monitor.py; "
                         "default off); before the station's SafetyFilter")
    ap.add_argument("--segmenter", default="none", choices=["none", "remote"],
                    help="none: the emulator's labels as they come; remote: the remote segmenter (issue 18)")
    ap.add_argument("--segmenter-url", default="", help="--segmenter remote: a running serve_segmenter.py "
                    "(default: an in-process simulated ground-truth service on 127.0.0.1)")
    args = ap.parse_args(argv)
    if args.max_steps <= 0:
        ap.error(f"--max-steps must be > 0 (got {args.max_steps})")
    try:  # before the emulator starts (evaluation/cli.py: one line, exit 2)
        load_scenario_arg(args.scenario)
        parse_resolution(args.resolution)
        check_collision_monitor(args.collision_monitor)
        from evaluation.episode import parse_latency
        try:
            parse_latency(args.latency)
        except ValueError as e:
            raise UsageError(f"--latency: {e}") from None
    except UsageError as e:
        return fail("run_hardware_episode.py", e)

    from evaluation.episode import summary_line
    result = {"hardware": run_hardware_episode(args)}
    hw = result["hardware"]
    print("DDS:  " + summary_line(hw), flush=True)
    if "watchdog" in hw:
        print("watchdog: " + json.dumps(hw["watchdog"]), flush=True)
    if args.compare_sim:
        from evaluation.episode import EpisodeConfig, run_episode
        from scenes.scenario import load_scenario
        w, h = parse_resolution(args.resolution)
        sim = run_episode(load_scenario(args.scenario), EpisodeConfig(
            variant=args.variant, max_steps=args.max_steps, seed=args.seed, world_model=args.world_model,
            latency=args.latency, width=w, height=h))
        result["sim"] = sim
        print("sim:  " + summary_line(sim), flush=True)
        print(compare_lines(hw, sim), flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(json_safe(result), indent=2) + "\n")
    return 0 if hw["outcome"] != "error" else 1


if __name__ == "__main__":
    sys.exit(main())
