"""Local planner tracking and motion checks: ruckig (jerk-limited) braking and tracking commands,
the Go2 limit clamp and the forward-simulated footprint test of the safety filter (steps 4 and 5
of ``systems.control.local_planner``'s tick).
"""


import math

import numpy as np
import ruckig

from models.go2.params import Go2Params
from systems.control.grid_search import MapView, box_footprint_ok, footprint_ok
from systems.control.planner_config import LocalPlannerConfig


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ruckig_sample(inp: ruckig.InputParameter, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
    otg = ruckig.Ruckig(3)
    traj = ruckig.Trajectory(3)
    try:
        result = otg.calculate(inp, traj)
    except (RuntimeError, ruckig.RuckigError):  # invalid input or no solution
        return None
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        return None
    _, vel, acc = traj.at_time(dt)[:3]
    vel, acc = np.array(vel, float), np.array(acc, float)
    if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(acc))):
        return None
    return vel, acc


def _set_limits(inp, params: Go2Params, vmax, vmin):
    lim = params.limits
    inp.max_velocity = list(vmax)
    inp.min_velocity = list(vmin)
    inp.max_acceleration = [lim.ax_max, lim.ay_max, lim.alpha_max]
    inp.max_jerk = [lim.jerk_max] * 3


def _clip_acc(a: np.ndarray, params: Go2Params) -> list:
    """Non-finite entries 0, each clipped to its limit; plain floats (min(max(x, lo), hi) is what
    np.clip gives for floats, signed zeros included)."""
    lim = params.limits
    return [min(max(x if math.isfinite(x) else 0.0, -m), m)
            for x, m in zip(np.asarray(a, float).reshape(3).tolist(), (lim.ax_max, lim.ay_max, lim.alpha_max))]


def brake_command(ref_v: np.ndarray, ref_a: np.ndarray, config: LocalPlannerConfig,
                  params: Go2Params) -> tuple[np.ndarray, np.ndarray]:
    """Jerk-limited deceleration to zero body velocity: (velocity, acceleration) one tick ahead."""
    lim = params.limits
    inp = ruckig.InputParameter(3)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position = [0.0, 0.0, 0.0]
    inp.current_velocity = list(ref_v)
    inp.current_acceleration = _clip_acc(ref_a, params)
    inp.target_velocity = [0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    _set_limits(inp, params, [lim.vx_max, lim.vy_max, lim.wz_max],
                [lim.vx_min, -lim.vy_max, -lim.wz_max])
    out = _ruckig_sample(inp, config.control_period)
    if out is None:
        return np.zeros(3), np.zeros(3)
    v, a = out
    if np.abs(v).max() < 1e-6:
        v, a = np.zeros(3), np.zeros(3)
    return v, a


def track_command(target_B: np.ndarray, yaw_error: float, speed_cap: float, ref_v: np.ndarray,
                  ref_a: np.ndarray, config: LocalPlannerConfig,
                  params: Go2Params) -> tuple[np.ndarray, np.ndarray] | None:
    """One ruckig step towards a point in the body frame frozen at this tick.

    DOFs (x_B, y_B, yaw) start at 0 with the reference velocity/acceleration; targets are
    ``target_B`` (shrunk while the heading error is large) and ``yaw_error``, at rest. x and y are
    time-synchronised (straight line from rest), yaw is independent. Per-axis velocity limits
    split ``min(navigation_speed, speed_cap)`` along the target direction so that the planar
    speed stays within it. Returns (velocity, acceleration) one control period ahead, or None.
    """
    lim = params.limits
    e_max = math.radians(config.turn_in_place_angle_deg)
    c = (math.cos(yaw_error) - math.cos(e_max)) / (1.0 - math.cos(e_max))
    shrink = min(max(c, 0.0), 1.0)  # = float(np.clip(c, 0.0, 1.0))
    target = np.asarray(target_B, float) * shrink
    dist = float(np.hypot(*target))
    u = target / dist if dist > 1e-9 else np.array([1.0, 0.0])
    floor = config.velocity_limit_floor
    v = max(min(params.navigation_speed, lim.vx_max, speed_cap), 0.0)
    vy_lim = min(max(float(v * abs(u[1])), floor), lim.vy_max)  # = float(np.clip(...))
    # While a larger current |vy| brakes down to vy_lim, vx leaves room for it under the cap.
    vy_room = max(vy_lim, min(abs(float(ref_v[1])), lim.vy_max))
    vx_lim = math.sqrt(max(v * v - vy_room * vy_room, floor * floor))
    vx_back = max(min(config.max_reverse_speed, -lim.vx_min), floor)
    inp = ruckig.InputParameter(3)
    inp.current_position = [0.0, 0.0, 0.0]
    inp.current_velocity = list(ref_v)
    inp.current_acceleration = _clip_acc(ref_a, params)
    inp.target_position = [float(target[0]), float(target[1]), float(yaw_error)]
    inp.target_velocity = [0.0, 0.0, 0.0]
    inp.target_acceleration = [0.0, 0.0, 0.0]
    _set_limits(inp, params, [vx_lim, vy_lim, lim.wz_max], [-vx_back, -vy_lim, -lim.wz_max])
    inp.per_dof_synchronization = [ruckig.Synchronization.Time, ruckig.Synchronization.Time,
                                   ruckig.Synchronization.No]
    return _ruckig_sample(inp, config.control_period)


def rollout_body_twist(pose_xy_yaw, twist: np.ndarray, times: np.ndarray) -> np.ndarray:
    """World xy of the base after holding the body twist (vx, vy, wz) for each time (exact arcs)."""
    x, y, yaw = (float(v) for v in pose_xy_yaw)
    vx, vy, wz = (float(v) for v in twist)
    t = np.asarray(times, float)
    if abs(wz) < 1e-9:
        S, C = np.cos(yaw) * t, np.sin(yaw) * t
    else:
        S = (np.sin(yaw + wz * t) - math.sin(yaw)) / wz  # integral of cos(yaw + wz s)
        C = -(np.cos(yaw + wz * t) - math.cos(yaw)) / wz  # integral of sin(yaw + wz s)
    return np.stack([x + vx * S - vy * C, y + vx * C + vy * S], axis=-1)


def clamp_command(v: np.ndarray, params: Go2Params) -> np.ndarray:
    """Go2 limits, the navigation speed cap (|v_xy| and vx) and finite entries."""
    a = np.asarray(v, float)
    if a.shape == (3,):
        # Plain floats, the same values as params.limits.clamp(a): a non-finite entry is 0, then
        # min(max(x, lo), hi) (what np.clip gives for a float, signed zeros included).
        lim = params.limits
        x, y, w = (c if math.isfinite(c) else 0.0 for c in a.tolist())
        v = np.array([min(max(x, lim.vx_min), lim.vx_max), min(max(y, -lim.vy_max), lim.vy_max),
                      min(max(w, -lim.wz_max), lim.wz_max)])
    else:
        v = params.limits.clamp(a)
    cap = params.navigation_speed
    v[0] = min(v[0], cap)
    speed = math.hypot(v[0], v[1])
    if speed > cap:
        v[:2] *= cap / speed
    return v


def rollout_poses(pose_xy_yaw, twist: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(K, 3) world (x, y, yaw) of the base after holding the body twist for each time."""
    xy = rollout_body_twist(pose_xy_yaw, twist, times)
    yaw = float(pose_xy_yaw[2]) + float(twist[2]) * np.asarray(times, float)
    return np.column_stack([xy, yaw])


def _box_samples(pose_xy_yaw, twist: np.ndarray, horizon: float, spacing: float, corner: float):
    """Times sampling a twist held for ``horizon`` so that no point of the box (at most ``corner``
    from B) moves more than ``spacing`` between samples; returns (poses, per-sample travel)."""
    twist = np.asarray(twist, float)
    travel = (math.hypot(twist[0], twist[1]) + corner * abs(twist[2])) * horizon
    n = min(max(int(math.ceil(travel / spacing)), 1), 400)
    return rollout_poses(pose_xy_yaw, twist, np.linspace(0.0, horizon, n + 1)), travel / n


def motion_is_safe(view: MapView, pose_xy_yaw, twist: np.ndarray, horizon: float,
                   radius: float, box: tuple[float, float, float] | None = None) -> bool:
    """True unless holding ``twist`` for ``horizon`` s makes the footprint enter a hazard cell
    (OCCUPIED, NEGATIVE, outside the map). The motion is integrated exactly (arcs) and sampled
    every resolution / 4 of travel.

    ``box`` = (half_length, half_width, margin): the oriented 0.70 x 0.31 m box itself
    (``box_footprint_ok``), turns included, so the robot may pass gaps narrower than its turning
    disc lengthwise but never turn into a wall. None: the disc of ``radius``, the footprint's
    circumscribed radius (``Go2Params.planning_radius``), which holds the box at every yaw, so a
    turn in place sweeps nothing outside it."""
    twist = np.asarray(twist, float)
    if box is not None:
        hl, hw, margin = box
        poses, step = _box_samples(pose_xy_yaw, twist, horizon, 0.25 * view.resolution, math.hypot(hl, hw))
        if step == 0.0:
            return True  # not moving
        return bool(box_footprint_ok(view, poses, hl, hw, margin + 0.5 * step).all())
    dist = math.hypot(twist[0], twist[1]) * horizon
    if dist < 1e-9:
        return True  # rotating in place: the box stays inside its circumscribed disc
    n = min(max(int(math.ceil(dist / (0.25 * view.resolution))), 2), 400)
    pts = rollout_body_twist(pose_xy_yaw, twist, np.linspace(0.0, horizon, n + 1))
    return bool(footprint_ok(view, pts, radius, 0.5 * dist / n).all())


def free_arc_length(view: MapView, pose_xy_yaw, twist: np.ndarray, max_len: float,
                    radius: float, box: tuple[float, float, float] | None = None) -> float:
    """Arc length the footprint can travel along the curve of a constant body ``twist`` before
    ``motion_is_safe``'s rule (disc of ``radius``, or the oriented ``box``) fails; ``max_len`` if
    it never does."""
    twist = np.asarray(twist, float)
    speed = math.hypot(twist[0], twist[1])
    if speed < 1e-9 or max_len <= 0:
        return max_len
    spacing = 0.5 * view.resolution
    n = max(int(math.ceil(max_len / spacing)), 1)
    s = np.linspace(0.0, max_len, n + 1)
    if box is not None:
        hl, hw, margin = box
        poses = rollout_poses(pose_xy_yaw, twist / speed, s)
        turn = math.hypot(hl, hw) * abs(twist[2]) / speed * max_len
        ok = box_footprint_ok(view, poses, hl, hw, margin + 0.5 * (max_len + turn) / n)
    else:
        ok = footprint_ok(view, rollout_body_twist(pose_xy_yaw, twist / speed, s), radius,
                          0.5 * max_len / n)
    if ok.all():
        return max_len
    return float(max(s[int(np.argmin(ok))] - spacing, 0.0))
