"""Gaussian primitives as a struct of arrays (DESIGN.md section 4; paper Appendix C).

Each primitive is the paper's g_i = [x, y, z, r, g, b, rad, opa, label] plus a confidence and
its provenance (source obs | img, and the imagined trajectory it came from, -1 if observed).
The Mapper produces observed primitives (G_obs); the imagination stage produces imagined ones
(G_img) and fuses both, so the helpers here (construction with dtype coercion, concat, select,
validation) are shared by both.

Arrays handed out on ports may be read-only views of a system's state: copy before mutating.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

SOURCE_OBS = 0  # observed: back-projected from a real depth frame
SOURCE_IMG = 1  # imagined: produced by a world model along a virtual trajectory

# Field name -> (dtype, trailing shape). The leading dimension N is shared by all fields.
_FIELDS = {
    "means": (np.float64, (3,)),
    "colors": (np.float32, (3,)),
    "radii": (np.float32, ()),
    "opacities": (np.float32, ()),
    "labels": (np.int32, ()),
    "confidences": (np.float32, ()),
    "source": (np.uint8, ()),
    "traj_id": (np.int16, ()),
}


def _empty(name: str) -> np.ndarray:
    dtype, tail = _FIELDS[name]
    return np.zeros((0,) + tail, dtype)


@dataclasses.dataclass(kw_only=True)
class Gaussians:
    """N Gaussian primitives in the world frame W (struct of arrays)."""

    means: np.ndarray = dataclasses.field(default_factory=lambda: _empty("means"))  # (N, 3) float64, p_W of the centre, m
    colors: np.ndarray = dataclasses.field(default_factory=lambda: _empty("colors"))  # (N, 3) float32 RGB in [0, 1]
    radii: np.ndarray = dataclasses.field(default_factory=lambda: _empty("radii"))  # (N,) float32 isotropic size, m
    opacities: np.ndarray = dataclasses.field(default_factory=lambda: _empty("opacities"))  # (N,) float32 in [0, 1]
    labels: np.ndarray = dataclasses.field(default_factory=lambda: _empty("labels"))  # (N,) int32 category ids, 0 = unknown
    confidences: np.ndarray = dataclasses.field(default_factory=lambda: _empty("confidences"))  # (N,) float32 in [0, 1]
    source: np.ndarray = dataclasses.field(default_factory=lambda: _empty("source"))  # (N,) uint8 SOURCE_OBS | SOURCE_IMG
    traj_id: np.ndarray = dataclasses.field(default_factory=lambda: _empty("traj_id"))  # (N,) int16, -1 = observed

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def size(self) -> int:
        return len(self)


def make_gaussians(means, *, colors=None, radii=None, opacities=None, labels=None, confidences=None,
                   source=SOURCE_OBS, traj_id=-1, validate: bool = True) -> Gaussians:
    """Builds Gaussians from arrays, coercing dtypes and broadcasting scalars / defaults.

    Defaults: grey colour, radius 0.025 m, opacity 1, label 0, confidence 1. ``source`` and
    ``traj_id`` may be scalars (broadcast to all N) or (N,) arrays. Raises ValueError on a shape
    mismatch or a non-finite value when ``validate``.
    """
    means = np.asarray(means, np.float64).reshape(-1, 3) if np.size(means) else _empty("means")
    n = means.shape[0]

    def field(x, name, default):
        dtype, tail = _FIELDS[name]
        if x is None:
            x = default
        arr = np.asarray(x, dtype)
        if arr.ndim == 0 or (tail and arr.shape == tail):
            arr = np.broadcast_to(arr, (n,) + tail).copy()
        return arr

    g = Gaussians(means=means,
                  colors=field(colors, "colors", 0.5),
                  radii=field(radii, "radii", 0.025),
                  opacities=field(opacities, "opacities", 1.0),
                  labels=field(labels, "labels", 0),
                  confidences=field(confidences, "confidences", 1.0),
                  source=field(source, "source", SOURCE_OBS),
                  traj_id=field(traj_id, "traj_id", -1))
    if validate:
        validate_gaussians(g)
    return g


def gaussians_problems(g: Gaussians) -> list[str]:
    """Lists what is wrong with ``g`` (empty list = valid). Never raises."""
    problems = []
    if not isinstance(g, Gaussians):
        return [f"not a Gaussians: {type(g).__name__}"]
    n = None
    for name, (dtype, tail) in _FIELDS.items():
        a = getattr(g, name)
        if not isinstance(a, np.ndarray):
            problems.append(f"{name}: not a numpy array ({type(a).__name__})")
            continue
        if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
            problems.append(f"{name}: shape {a.shape}, expected (N{''.join(', ' + str(t) for t in tail)})")
            continue
        if n is None:
            n = a.shape[0]
        elif a.shape[0] != n:
            problems.append(f"{name}: length {a.shape[0]} != {n} (means)")
        if a.dtype.kind == "f" and a.size and not np.all(np.isfinite(a)):
            problems.append(f"{name}: {int(np.sum(~np.isfinite(a)))} non-finite values")
    if problems:
        return problems
    if len(g):
        if np.any((g.colors < 0) | (g.colors > 1)):
            problems.append("colors: values outside [0, 1]")
        if np.any(g.radii < 0):
            problems.append("radii: negative values")
        for name in ("opacities", "confidences"):
            a = getattr(g, name)
            if np.any((a < 0) | (a > 1)):
                problems.append(f"{name}: values outside [0, 1]")
        if np.any((g.source != SOURCE_OBS) & (g.source != SOURCE_IMG)):
            problems.append("source: values other than SOURCE_OBS (0) / SOURCE_IMG (1)")
    return problems


def validate_gaussians(g: Gaussians) -> Gaussians:
    """Returns ``g`` if it is well formed; raises ValueError naming every problem otherwise."""
    problems = gaussians_problems(g)
    if problems:
        raise ValueError("invalid Gaussians: " + "; ".join(problems))
    return g


def concat_gaussians(parts: Sequence[Gaussians]) -> Gaussians:
    """Concatenates primitives (a new, writable copy). An empty sequence gives empty Gaussians."""
    parts = [p for p in parts if p is not None]
    if not parts:
        return Gaussians()
    return Gaussians(**{name: np.concatenate([np.asarray(getattr(p, name), _FIELDS[name][0]) for p in parts])
                        for name in _FIELDS})


def select_gaussians(g: Gaussians, which) -> Gaussians:
    """The subset given by a boolean mask (N,) or an index array (a new, writable copy)."""
    which = np.asarray(which)
    if which.dtype == bool and which.shape != (len(g),):
        raise ValueError(f"mask shape {which.shape} != ({len(g)},)")
    return Gaussians(**{name: np.array(getattr(g, name)[which]) for name in _FIELDS})


def field_names() -> tuple[str, ...]:
    return tuple(_FIELDS)
