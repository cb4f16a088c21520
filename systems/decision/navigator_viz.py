"""Meshcat layers of the navigator: occupancy map, frontiers, candidates coloured by value, the
chosen waypoint and the planned path (and, with imagination, the FAVM and imagined futures).

A periodic publish event (no state) draws the latest outputs, half a decision period after each
decision. For the HTML replay, each drawn decision is kept under its own path and animated
visible only while it is current, because a Meshcat recording animates transforms and
properties, not geometry (see `keep_history`): in the recording, decision k's layers are hidden
from frame 0, visible from decision k's time (the selector's goal timestamp, not the later draw
time) and hidden again at the next drawn decision's time, when that one's layers appear; the last
drawn decision stays visible to the end. With ``history_every`` = n, every n-th decision is drawn
and each drawn one is current until the next drawn one. Without a recording the same calls just
set the live viewer's visibility (Meshcat ignores ``time_in_recording``).
"""

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, Rgba
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import Context, DiagramBuilder, EventStatus, LeafSystem

from systems.types import FREE, NEGATIVE, OCCUPIED, OccupancyMap

_Z_MAP = 0.01  # draw the 2D layers just above the floor


def heat_rgb(v: np.ndarray) -> np.ndarray:
    """Maps [0, 1] to a blue → yellow → red heat colour (3, N) in [0, 1]."""
    v = np.clip(np.asarray(v, float), 0, 1)
    r = np.clip(2 * v, 0, 1)
    g = np.clip(2 * v, 0, 1) * np.clip(2 - 2 * v, 0, 1) + (v < 0.5) * 0.2
    b = np.clip(1 - 2 * v, 0, 1)
    return np.stack([r, g, b])


def _cloud(xyz: np.ndarray, rgb: np.ndarray) -> PointCloud:
    pc = PointCloud(xyz.shape[1], Fields(BaseField.kXYZs | BaseField.kRGBs))
    pc.mutable_xyzs()[:] = xyz
    pc.mutable_rgbs()[:] = np.clip(rgb * 255, 0, 255).astype(np.uint8)
    return pc


def occupancy_points(occ: OccupancyMap, stride: int = 2, window=None):
    """Cell centres (3, N) and colours of the known cells (free grey, occupied black, pit red)."""
    cells = occ.cells[::stride, ::stride]
    rows, cols = np.nonzero(cells > 0)
    if window is not None:
        (x0, y0), (x1, y1) = window
        xy = occ.cell_to_world(rows * stride, cols * stride)
        ok = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        rows, cols = rows[ok], cols[ok]
    xy = occ.cell_to_world(rows * stride, cols * stride)
    code = cells[rows, cols]
    rgb = np.zeros((3, len(code)))
    rgb[:, code == FREE] = 0.75
    rgb[:, code == OCCUPIED] = 0.1
    rgb[:, code == NEGATIVE] = np.array([[0.9], [0.1], [0.1]])
    xyz = np.vstack([xy.T, np.full(len(code), _Z_MAP)])
    return xyz, rgb


@dataclasses.dataclass(kw_only=True)
class NavigatorVizConfig:
    period: float = 0.5  # s, one draw per decision
    prefix: str = "navigator"
    occupancy_stride: int = 2  # draw every n-th cell
    keep_history: bool = True  # keep each decision's layers for the HTML replay (bigger files)
    history_every: int = 2  # with keep_history, keep every n-th decision's layers


class NavigatorVisualizer(LeafSystem):
    """Input ports: occupancy, frontiers, value_map, goal, planner_status, favm (optional),
    imagined_future (optional). Draws to Meshcat in a periodic publish event."""

    def __init__(self, meshcat: Meshcat, config: NavigatorVizConfig = NavigatorVizConfig()):
        super().__init__()
        self._meshcat = meshcat
        self._cfg = config
        self._occ = self.DeclareAbstractInputPort("occupancy", AbstractValue.Make(OccupancyMap()))
        self._frontiers = self.DeclareAbstractInputPort("frontiers", AbstractValue.Make([]))
        from systems.control.local_planner import PlannerStatus
        from systems.control.planner_config import NavigationGoal
        from systems.decision.navigator_system import FavmOutput, ValueMapOutput
        from systems.types import ImaginedFuture
        self._vm = self.DeclareAbstractInputPort("value_map", AbstractValue.Make(ValueMapOutput()))
        self._goal = self.DeclareAbstractInputPort("goal", AbstractValue.Make(NavigationGoal()))
        self._planner = self.DeclareAbstractInputPort("planner_status", AbstractValue.Make(PlannerStatus()))
        self._favm = self.DeclareAbstractInputPort("favm", AbstractValue.Make(FavmOutput()))
        self._future = self.DeclareAbstractInputPort("imagined_future", AbstractValue.Make(ImaginedFuture()))
        self.DeclarePeriodicPublishEvent(config.period, config.period / 2, self._draw)
        # Display bookkeeping only (which drawn layer is visible, since when); it never affects the
        # simulation, so it is not system state.
        self._count = 0
        self._last = None
        self._last_time = -math.inf

    def _layer_time(self, context: Context) -> float:
        """The time of the decision being drawn: the goal's timestamp (the selector's decision
        time), or the draw time when that is missing or not newer than the last drawn layer's."""
        now = context.get_time()
        t = float(getattr(self._goal.Eval(context), "timestamp", math.nan))
        return t if math.isfinite(t) and self._last_time < t <= now else now

    def _set_visible_only(self, name: str, t: float) -> None:
        """In the recording: ``name`` hidden from frame 0, visible from ``t``; the previous layer
        hidden from ``t``."""
        m, p = self._meshcat, self._cfg.prefix
        if self._cfg.keep_history:
            if t > 0:
                m.SetProperty(f"{p}/{name}", "visible", False, 0.0)
            m.SetProperty(f"{p}/{name}", "visible", True, t)
            if self._last is not None and self._last != name:
                m.SetProperty(f"{p}/{self._last}", "visible", False, t)
            self._last = name
            self._last_time = t

    def _draw(self, context: Context) -> EventStatus:
        m, cfg = self._meshcat, self._cfg
        k = self._count
        self._count += 1
        if cfg.keep_history:
            if k % cfg.history_every:
                return EventStatus.DidNothing()
            base = f"{cfg.prefix}/d{k:05d}"
        else:
            base = f"{cfg.prefix}/current"
        vm = self._vm.Eval(context)
        window = None
        if vm.value_map is not None:
            c = vm.robot_xy
            window = ((c[0] - 12, c[1] - 12), (c[0] + 12, c[1] + 12))
        occ = self._occ.Eval(context)
        if occ.cells.size:
            xyz, rgb = occupancy_points(occ, cfg.occupancy_stride, window)
            if xyz.shape[1]:
                m.SetObject(f"{base}/occupancy", _cloud(xyz, rgb), point_size=0.09)
        fr = self._frontiers.Eval(context)
        if fr:
            pts = np.concatenate([occ.cell_to_world(f.cells[:, 0], f.cells[:, 1]) for f in fr if len(f.cells)])
            xyz = np.vstack([pts.T, np.full(len(pts), 2 * _Z_MAP)])
            m.SetObject(f"{base}/frontiers", _cloud(xyz, np.tile([[0.1], [0.8], [1.0]], (1, len(pts)))),
                        point_size=0.07)
        if vm.value_map is not None and len(vm.value_map.candidates.xy):
            xy = vm.value_map.candidates.xy
            favm = self._favm.Eval(context) if self._favm.HasValue(context) else None
            score = vm.value_map.m_bar
            if favm is not None and favm.result is not None and favm.result.terms.m_fa.shape == score.shape:
                m_fa = favm.result.terms.m_fa
                xyzf = np.vstack([xy.T, np.full(len(xy), 0.35)])
                m.SetObject(f"{base}/favm", _cloud(xyzf, heat_rgb(m_fa)), point_size=0.18)
            xyz = np.vstack([xy.T, np.full(len(xy), 0.05)])
            m.SetObject(f"{base}/candidates", _cloud(xyz, heat_rgb(score)), point_size=0.2)
        goal = self._goal.Eval(context)
        if goal.xy is not None and np.all(np.isfinite(goal.xy)):
            from pydrake.geometry import Sphere
            from pydrake.math import RigidTransform
            m.SetObject(f"{base}/waypoint", Sphere(0.15), Rgba(1.0, 0.1, 0.8, 0.9))
            m.SetTransform(f"{base}/waypoint", RigidTransform([goal.xy[0], goal.xy[1], 0.15]))
        ps = self._planner.Eval(context)
        path = getattr(ps, "path", None)
        if path is not None and len(path) >= 2:
            v = np.vstack([np.asarray(path, float).T, np.full(len(path), 0.06)])
            m.SetLine(f"{base}/path", v, 3.0, Rgba(1.0, 0.1, 0.8, 1.0))
        fut = self._future.Eval(context) if self._future.HasValue(context) else None
        if fut is not None and fut.valid:
            g = fut.gaussians
            sel = np.arange(len(g))[:: max(1, len(g) // 20000)]
            palette = np.array([[0.95, 0.3, 0.2], [0.2, 0.5, 0.95], [0.3, 0.85, 0.3], [0.8, 0.5, 0.9], [0.9, 0.8, 0.2]])
            rgb = palette[np.asarray(g.traj_id[sel], int) % len(palette)].T
            m.SetObject(f"{base}/imagined", _cloud(np.asarray(g.means[sel], float).T, rgb), point_size=0.04)
        self._set_visible_only(base.split("/")[-1], self._layer_time(context))
        return EventStatus.Succeeded()


def AddNavigatorVisualizer(builder: DiagramBuilder, meshcat: Meshcat, nav: dict,
                           config: NavigatorVizConfig = NavigatorVizConfig()) -> NavigatorVisualizer:
    viz = builder.AddNamedSystem("navigator_viz", NavigatorVisualizer(meshcat, config))
    builder.Connect(nav["mapper"].GetOutputPort("occupancy"), viz.GetInputPort("occupancy"))
    builder.Connect(nav["mapper"].GetOutputPort("frontiers"), viz.GetInputPort("frontiers"))
    builder.Connect(nav["value_map"].GetOutputPort("value_map"), viz.GetInputPort("value_map"))
    builder.Connect(nav["selector"].GetOutputPort("goal"), viz.GetInputPort("goal"))
    builder.Connect(nav["planner"].GetOutputPort("planner_status"), viz.GetInputPort("planner_status"))
    if "favm" in nav:
        builder.Connect(nav["favm"].GetOutputPort("favm"), viz.GetInputPort("favm"))
    if "imagination" in nav:
        builder.Connect(nav["imagination"].GetOutputPort("imagined_future"), viz.GetInputPort("imagined_future"))
    return viz
