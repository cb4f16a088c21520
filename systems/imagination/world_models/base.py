"""The trajectory-conditioned world-model protocol Φ (DESIGN.md §8, paper Section 3.1 / App. C).

    Ĝ_t^(v) = Φ(I_t, D_t, q̂_t, τ̂_t^(v))

A backend receives the current observation and one camera trajectory expressed in the local
camera-centred frame Ŵ, and returns imagined Gaussians in Ŵ *at an unknown scale*. The
imagination stage (systems/imagination/pipeline.py) then aligns the scale to the observed depth
(median ratio), transforms to W, transfers semantics and fuses.

Frames: Ŵ is the current camera frame C_t in Drake's axes (x right, y down, z forward), so
``X_ŴC_k = X_WC_t⁻¹ · X_WC_k`` and Ŵ's origin is the current camera centre. (FlashWorld's
OpenGL axes are converted only at the remote-service boundary.)

Protocol growth (issue 16, made explicitly; every new field is optional, so the older backends
and their outcomes are unchanged):

- ``ImaginationRequest.observed_map``: an :class:`ObservedMap`, the navigator's OWN top-down map
  around the robot (occupancy / free / unknown from its OccupancyMap, voted categories and
  heights from its observed Gaussians G_obs), in an egocentric gravity-aligned frame E whose
  origin is the camera centre's foot on the floor (W's z = 0) and whose x axis is the camera's
  viewing direction projected on the floor. It is built by
  ``systems/imagination/observed_map.build_observed_map`` only for a backend that asks for it
  (``observed_map_spec`` attribute, e.g. ``learned``) and only when the caller passes the
  occupancy map (AsyncImagination does); never from the scenario. ``X_WE`` relates it to W; a
  backend that honours the "gravity only" rule uses ``X_WC⁻¹ · X_WE`` (which depends on the camera
  height and gravity direction alone, not on the robot's position or yaw). The ``remote`` backend
  explicitly ignores it: FlashWorld's request format has no slot for a map (tested).
- ``ImaginedScene`` Gaussians may carry the backend's own per-primitive labels and confidences;
  semantic transfer keeps them wherever no labelled view casts a depth-consistent vote (it always
  did: "no vote → backend label"; ``own_labels`` records that the labels are meaningful, and the
  pipeline counts ``num_own_labels_kept``).
- ``ImaginedScene.is_metric`` (and a backend's ``is_metric`` attribute): the scene is at metric
  scale in Ŵ. Scale alignment then *checks* the scale instead of applying it: the median ratio is
  still estimated where there is overlap and recorded (``FutureRecord.scale``,
  ``scale_deviates`` when |log s| > log(1 + ``ImaginationConfig.metric_scale_tolerance``)), but the
  future is transformed at s = 1 with c_align = 1, and a failed estimate (no overlap) does not
  reject it.

Naming rule: anything that is not a real generative world model says so. ``is_oracle`` marks
simulation-only upper bounds; every result that an oracle touches carries that flag.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Protocol, runtime_checkable

import numpy as np

from systems.gaussians import Gaussians


class WorldModelError(RuntimeError):
    """A backend failed (raised, timed out, or returned garbage). Carries a short reason."""


@dataclasses.dataclass(kw_only=True)
class ObservedMap:
    """The navigator's own top-down map around the robot (module doc), cells of ``resolution``.

    Frame E: origin at the camera centre's foot on the floor, x = the camera's viewing direction
    projected on the floor, y = left, z = up.  ``cells[i, j]`` covers E-x in
    ``x_min + [j, j+1) * resolution`` and E-y in ``y_min + [i, i+1) * resolution`` (rows follow y,
    columns follow x, as OccupancyMap does).  Every array is (H, W).
    """

    resolution: float  # m per cell
    x_min: float  # m, E-x of the crop's first column's edge
    y_min: float  # m, E-y of the crop's first row's edge
    X_WE: np.ndarray  # (4, 4) pose of E in W
    known: np.ndarray  # bool, the cell was observed (explored)
    free: np.ndarray  # bool, observed free floor
    occupied: np.ndarray  # bool, observed obstacle
    hazard: np.ndarray  # bool, observed negative obstacle (pit / drop)
    category: np.ndarray  # int32 category id voted by the observed Gaussians in the cell (0 = none)
    height: np.ndarray  # float32 m, highest observed Gaussian in the cell above the floor (0 = none)

    @property
    def shape(self) -> tuple:
        return self.known.shape

    def problems(self) -> list[str]:
        out = []
        shape = np.shape(self.known)
        if len(shape) != 2 or 0 in shape:
            return [f"observed map must be a non-empty (H, W) grid, got {shape}"]
        for name in ("free", "occupied", "hazard", "category", "height"):
            if np.shape(getattr(self, name)) != shape:
                out.append(f"observed map {name} shape {np.shape(getattr(self, name))} != {shape}")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            out.append("observed map resolution must be > 0")
        if np.shape(self.X_WE) != (4, 4) or not np.all(np.isfinite(self.X_WE)):
            out.append("observed map X_WE must be a finite 4x4 pose")
        return out


@dataclasses.dataclass(kw_only=True)
class ImaginationRequest:
    rgb: np.ndarray  # (H, W, 3) uint8, current colour image
    depth: np.ndarray  # (H, W) float32 metres, 0 = invalid
    labels: np.ndarray | None  # (H, W) int32 category ids, or None
    K: np.ndarray  # (3, 3) intrinsics of rgb/depth
    X_WC: np.ndarray  # (4, 4) current camera pose in W. Real backends may use only its rotation's
    #                   gravity direction (an IMU gives it); oracles use all of it.
    kind: str  # trajectory kind "L" | "R" | "U" | ...
    X_WhatC: np.ndarray  # (N_pose, 4, 4) trajectory camera poses in Ŵ (Drake camera axes)
    traj_id: int = 0  # index of this trajectory in the ensemble (written into traj_id)
    seed: int = 0  # randomness of stochastic backends
    text_prompt: str = ""  # e.g. the instruction; FlashWorld accepts a text prompt
    observed_map: ObservedMap | None = None  # the navigator's own map around the robot (module doc); None = not given

    def problems(self) -> list[str]:
        out = []
        if self.depth.ndim != 2 or self.depth.size == 0:
            out.append(f"depth must be a non-empty (H, W) array, got shape {self.depth.shape}")
        elif self.rgb.shape[:2] != self.depth.shape:
            out.append(f"rgb shape {self.rgb.shape} does not match depth {self.depth.shape}")
        elif not np.any(np.isfinite(self.depth) & (self.depth > 0)):
            out.append("depth has no valid pixel")
        if self.labels is not None and self.labels.shape != self.depth.shape:
            out.append(f"labels shape {self.labels.shape} does not match depth {self.depth.shape}")
        if self.K.shape != (3, 3) or not np.all(np.isfinite(self.K)) or abs(np.linalg.det(self.K)) < 1e-9:
            out.append("K must be a finite, invertible 3x3 matrix")
        if self.X_WC.shape != (4, 4) or not np.all(np.isfinite(self.X_WC)):
            out.append("X_WC must be a finite 4x4 pose")
        if self.X_WhatC.ndim != 3 or self.X_WhatC.shape[1:] != (4, 4) or len(self.X_WhatC) == 0:
            out.append(f"trajectory must be (N_pose >= 1, 4, 4), got shape {self.X_WhatC.shape}")
        elif not np.all(np.isfinite(self.X_WhatC)):
            out.append("trajectory poses must be finite")
        if self.observed_map is not None:
            out.extend(self.observed_map.problems())
        return out


@dataclasses.dataclass(kw_only=True)
class ImaginedScene:
    gaussians: Gaussians  # in Ŵ at an unknown scale; source = img, traj_id set, confidences in [0, 1]
    backend: str  # backend name, e.g. "layout", "oracle (simulation upper bound)"
    is_oracle: bool  # True for simulation-only upper bounds
    wall_time_s: float  # the backend's own wall time
    samples: int = 1  # ensemble members merged into this scene (the "superposition")
    is_metric: bool = False  # metric scale in Ŵ: alignment checks the scale instead of applying it (module doc)
    own_labels: bool = False  # the Gaussians' labels are the backend's own predictions (kept where no view votes)
    info: dict = dataclasses.field(default_factory=dict)


@runtime_checkable
class WorldModel(Protocol):
    name: str  # short id used in configs and results
    is_oracle: bool

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        ...


def X_WhatC_from_world(X_WC: np.ndarray, poses_W: np.ndarray) -> np.ndarray:
    """Expresses world camera poses X_WC_k in Ŵ = the current camera frame: X_WC⁻¹ · X_WC_k."""
    X_CW = np.linalg.inv(X_WC)
    return np.einsum("ij,njk->nik", X_CW, np.asarray(poses_W, float))


class NoImagination:
    """The paper's "No Imagination" row: returns nothing, instantly."""

    name = "none"
    is_oracle = False

    def imagine(self, request: ImaginationRequest) -> ImaginedScene:
        t0 = time.perf_counter()
        return ImaginedScene(gaussians=Gaussians(), backend="none", is_oracle=False,
                             wall_time_s=time.perf_counter() - t0, samples=0)
