"""The trajectory-conditioned world-model protocol Φ (DESIGN.md §8, paper Section 3.1 / App. C).

    Ĝ_t^(v) = Φ(I_t, D_t, q̂_t, τ̂_t^(v))

A backend receives the current observation and one camera trajectory expressed in the local
camera-centred frame Ŵ, and returns imagined Gaussians in Ŵ *at an unknown scale*. The
imagination stage (systems/imagination/pipeline.py) then aligns the scale to the observed depth
(median ratio), transforms to W, transfers semantics and fuses.

Frames: Ŵ is the current camera frame C_t in Drake's axes (x right, y down, z forward), so
``X_ŴC_k = X_WC_t⁻¹ · X_WC_k`` and Ŵ's origin is the current camera centre. (FlashWorld's
OpenGL axes are converted only at the remote-service boundary.)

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
        return out


@dataclasses.dataclass(kw_only=True)
class ImaginedScene:
    gaussians: Gaussians  # in Ŵ at an unknown scale; source = img, traj_id set, confidences in [0, 1]
    backend: str  # backend name, e.g. "layout", "oracle (simulation upper bound)"
    is_oracle: bool  # True for simulation-only upper bounds
    wall_time_s: float  # the backend's own wall time
    samples: int = 1  # ensemble members merged into this scene (the "superposition")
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
