"""Fault injection between the station and the navigator (tests and robustness runs).

Spec strings ``KIND@T0[-T1]`` (seconds of sim time; without T1 the fault lasts one sensor
period): ``nan_depth`` (all depth NaN), ``empty_depth`` (a 0x0 frame), ``invalid_depth`` (all 0),
``partial_nan`` (a quarter of the pixels NaN), ``pose_jump`` (X_WB offset by 3 m while active),
``nan_pose`` (X_WB NaN while active).

The injectors are pure functions of (input, time): they hold no state.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, LeafSystem

from systems.types import RgbdFrame

FRAME_FAULTS = ("nan_depth", "empty_depth", "invalid_depth", "partial_nan")
POSE_FAULTS = ("pose_jump", "nan_pose")


@dataclasses.dataclass(frozen=True, kw_only=True)
class FaultWindow:
    kind: str
    t0: float
    t1: float


def parse_fault(spec: str, default_duration: float = 0.2) -> FaultWindow:
    try:
        kind, times = spec.split("@")
        if "-" in times:
            a, b = times.split("-")
            t0, t1 = float(a), float(b)
        else:
            t0 = float(times)
            t1 = t0 + default_duration
    except ValueError:
        raise ValueError(f"fault spec {spec!r}: expected KIND@T0[-T1]") from None
    if kind not in FRAME_FAULTS + POSE_FAULTS:
        raise ValueError(f"fault spec {spec!r}: unknown kind; known: {', '.join(FRAME_FAULTS + POSE_FAULTS)}")
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0):
        raise ValueError(f"fault spec {spec!r}: need finite T0 <= T1")
    return FaultWindow(kind=kind, t0=t0, t1=t1)


def corrupt_frame(frame: RgbdFrame, kind: str) -> RgbdFrame:
    if not frame.valid:
        return frame
    if kind == "pose_jump":
        X_WC = np.array(frame.X_WC, float, copy=True)
        X_WC[0, 3] += 3.0
        return dataclasses.replace(frame, X_WC=X_WC)
    if kind == "empty_depth":
        return dataclasses.replace(frame, depth=np.zeros((0, 0), np.float32), rgb=np.zeros((0, 0, 3), np.uint8),
                                   labels=np.zeros((0, 0), np.int32))
    depth = np.array(frame.depth, np.float32, copy=True)
    if kind == "nan_depth":
        depth[:] = np.nan
    elif kind == "invalid_depth":
        depth[:] = 0.0
    elif kind == "partial_nan":
        depth[::2, ::2] = np.nan
    return dataclasses.replace(frame, depth=depth)


class RgbdFaultInjector(LeafSystem):
    """Input: rgbd. Output: rgbd, corrupted inside the fault windows (by the frame's timestamp)."""

    def __init__(self, windows: list[FaultWindow]):
        super().__init__()
        # A pose jump also moves the frame's camera pose (the mapper reads X_WC from the frame).
        self._windows = [w for w in windows if w.kind in FRAME_FAULTS + ("pose_jump",)]
        self._in = self.DeclareAbstractInputPort("rgbd_in", AbstractValue.Make(RgbdFrame()))
        self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc)

    def _calc(self, context: Context, output) -> None:
        frame = self._in.Eval(context)
        for w in self._windows:
            if w.t0 <= frame.timestamp < w.t1:
                frame = corrupt_frame(frame, w.kind)
        output.set_value(frame)


class PoseFaultInjector(LeafSystem):
    """Input: X_WB. Output: X_WB, jumped or NaN inside the fault windows (by sim time)."""

    def __init__(self, windows: list[FaultWindow]):
        super().__init__()
        self._windows = [w for w in windows if w.kind in POSE_FAULTS]
        self._in = self.DeclareAbstractInputPort("X_WB_in", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractOutputPort("X_WB", lambda: AbstractValue.Make(RigidTransform()), self._calc)

    def _calc(self, context: Context, output) -> None:
        X = self._in.Eval(context)
        t = context.get_time()
        for w in self._windows:
            if w.t0 <= t < w.t1:
                if w.kind == "pose_jump":
                    X = RigidTransform(X.rotation(), X.translation() + np.array([3.0, 0.0, 0.0]))
                else:  # RigidTransform accepts a non-finite translation
                    X = RigidTransform(X.rotation(), np.full(3, np.nan))
        output.set_value(X)
