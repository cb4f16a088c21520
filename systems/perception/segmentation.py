"""Semantic segmentation behind one interface: ``segment(frame) -> SegmentationResult``.

- ``GroundTruthSegmenter`` passes the sensor's label image through (the ObjectNav "GT
  segmentation" setting; in simulation the renderer's labels).
- ``NoisySegmenter`` corrupts those labels with a simple, documented model of an open-vocabulary
  segmenter's failures (misses that grow with distance and shrink with pixel area, confusions
  between similar categories, spurious blobs). It is a *simulated* segmenter and says so in
  ``describe()``, which results record.

Segmenters are pure functions of (frame, their config): the noisy one draws its random numbers
from a generator seeded by (seed, frame timestamp), so a run is reproducible and a segmenter
object can be shared by several Contexts without hidden state.
"""

import dataclasses
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from scenes import categories
from systems.types import RgbdFrame


@dataclasses.dataclass(kw_only=True)
class SegmentationResult:
    """Per-pixel labels and their confidence, aligned with the frame's depth image."""

    labels: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.int32))  # (H, W) int32, 0 = unknown
    confidence: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0), np.float32))  # (H, W) float32 in [0, 1]


@runtime_checkable
class Segmenter(Protocol):
    def segment(self, frame: RgbdFrame) -> SegmentationResult: ...

    def describe(self) -> dict: ...


def _frame_shape(frame: RgbdFrame) -> tuple[int, int]:
    d = np.asarray(frame.depth)
    return tuple(d.shape) if d.ndim == 2 else (0, 0)


class GroundTruthSegmenter:
    """Passes the frame's label image through with confidence 1 (0 where the label is 0).

    A label image whose shape differs from the depth image is returned as is; the Mapper
    detects the mismatch and counts a ``label_shape_mismatch`` fault.
    """

    def segment(self, frame: RgbdFrame) -> SegmentationResult:
        labels = np.asarray(frame.labels)
        if labels.ndim != 2:
            return SegmentationResult(labels=np.zeros((0, 0), np.int32),
                                      confidence=np.zeros((0, 0), np.float32))
        labels = labels.astype(np.int32, copy=False)
        return SegmentationResult(labels=labels, confidence=(labels != 0).astype(np.float32))

    def describe(self) -> dict:
        return {"segmenter": "ground_truth"}


def default_confusions() -> dict[str, list[str]]:
    """Categories a segmenter plausibly mistakes for one another (symmetric where it makes sense)."""
    return {
        "chair": ["sofa"],
        "sofa": ["chair", "bed"],
        "bed": ["sofa"],
        "table": ["desk", "counter"],
        "desk": ["table"],
        "counter": ["table", "cabinet"],
        "cabinet": ["shelf", "wardrobe", "nightstand"],
        "shelf": ["cabinet", "wardrobe"],
        "wardrobe": ["cabinet", "shelf", "refrigerator"],
        "nightstand": ["cabinet"],
        "refrigerator": ["wardrobe"],
        "tv_monitor": ["divider", "cabinet"],
        "divider": ["tv_monitor", "wall"],
        "trash_can": ["plant", "backpack"],
        "backpack": ["trash_can", "cat"],
        "cat": ["backpack"],
        "plant": ["trash_can"],
        "sink": ["toilet", "counter"],
        "toilet": ["sink", "bathtub"],
        "bathtub": ["toilet"],
    }


@dataclasses.dataclass(kw_only=True)
class NoisySegmenterConfig:
    # Miss model: a connected component (one category, 8-connected) is dropped to label 0 with
    # p = p_range(mean depth) + p_small(area), clipped to [0, 1].
    miss_prob_near: float = 0.05  # miss probability at or below miss_range_near
    miss_prob_far: float = 0.45  # miss probability at or beyond miss_range_far (linear between)
    miss_range_near: float = 1.0  # m
    miss_range_far: float = 5.0  # m
    small_area_px: int = 600  # components smaller than this (full-resolution pixels) are missed more
    miss_prob_small: float = 0.4  # extra miss probability for a 1-pixel component, falling linearly to 0 at small_area_px
    # Confusion model: a kept component is relabelled as one of its similar categories.
    confusion_prob: float = 0.08  # probability per kept component with an entry in `confusions`
    confusions: dict[str, list[str]] = dataclasses.field(default_factory=default_confusions)  # name -> similar names (yaml_load_typed merges into this table unless retain_map_defaults=False)
    # Spurious blobs (hallucinated detections) painted onto surfaces with valid depth.
    spurious_rate: float = 0.3  # expected blobs per frame (Poisson)
    spurious_radius_min_px: int = 6  # blob radius range (full-resolution pixels)
    spurious_radius_max_px: int = 24
    spurious_categories: list[str] = dataclasses.field(default_factory=list)  # names; empty = all goal categories
    # Which category kinds are corrupted; other labels (floor, wall, ...) pass through.
    noisy_kinds: list[str] = dataclasses.field(default_factory=lambda: ["object"])  # categories.yaml kinds
    # Confidence reported per component (uniform draws, then scaled down with range).
    confidence_true_min: float = 0.6  # correctly labelled components
    confidence_true_max: float = 0.95
    confidence_wrong_min: float = 0.3  # confused components and spurious blobs
    confidence_wrong_max: float = 0.65
    confidence_range_falloff: float = 0.05  # confidence *= 1 - falloff * mean depth (m), floored at 0.1


class NoisySegmenter:
    """Simulated imperfect segmenter on top of the ground-truth labels (see the module doc)."""

    def __init__(self, config: NoisySegmenterConfig | None = None, seed: int = 0):
        self._config = config if config is not None else NoisySegmenterConfig()
        self._seed = int(seed)
        c = self._config
        self._noisy_ids = frozenset(k.id for k in categories.all_categories() if k.kind in set(c.noisy_kinds))
        self._confusions = {categories.by_name(a).id: np.array([categories.by_name(b).id for b in bs], np.int32)
                            for a, bs in c.confusions.items() if bs}
        names = c.spurious_categories or categories.goal_names()
        self._spurious_ids = np.array([categories.by_name(n).id for n in names], np.int32)

    @property
    def config(self) -> NoisySegmenterConfig:
        return self._config

    def describe(self) -> dict:
        return {"segmenter": "noisy_simulated", "seed": self._seed, **dataclasses.asdict(self._config)}

    def _rng(self, frame: RgbdFrame) -> np.random.Generator:
        t = frame.timestamp if np.isfinite(frame.timestamp) and frame.timestamp >= 0 else 0.0
        return np.random.default_rng([self._seed & 0xFFFFFFFF, int(round(t * 1e6)) & 0xFFFFFFFFFFFF])

    def _confidence(self, rng, lo, hi, depth_m):
        c = self._config
        conf = rng.uniform(lo, hi) * max(0.1, 1.0 - c.confidence_range_falloff * depth_m)
        return float(np.clip(conf, 0.0, 1.0))

    def segment(self, frame: RgbdFrame) -> SegmentationResult:
        c = self._config
        gt = GroundTruthSegmenter().segment(frame)
        labels_in = gt.labels
        shape = _frame_shape(frame)
        if labels_in.shape != shape or labels_in.size == 0:
            return gt
        rng = self._rng(frame)
        depth = np.asarray(frame.depth, np.float32)
        valid = np.isfinite(depth) & (depth > 0)
        depth0 = np.where(valid, depth, 0.0)
        labels = labels_in.copy()
        conf = gt.confidence.copy()
        present = [int(k) for k in np.unique(labels_in) if int(k) in self._noisy_ids]
        for cat in present:
            mask = (labels_in == cat).astype(np.uint8)
            n, comp, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            if n <= 1:
                continue
            comp_flat = comp.ravel()
            dsum = np.bincount(comp_flat, weights=depth0.ravel(), minlength=n)
            dcnt = np.bincount(comp_flat, weights=valid.ravel().astype(np.float64), minlength=n)
            lut_label = np.full(n, cat, np.int32)
            lut_conf = np.zeros(n, np.float32)
            alts = self._confusions.get(cat)
            for k in range(1, n):
                area = int(stats[k, cv2.CC_STAT_AREA])
                d = dsum[k] / dcnt[k] if dcnt[k] > 0 else c.miss_range_far
                frac = np.clip((d - c.miss_range_near) / max(c.miss_range_far - c.miss_range_near, 1e-6), 0, 1)
                p_miss = c.miss_prob_near + frac * (c.miss_prob_far - c.miss_prob_near)
                p_miss += c.miss_prob_small * max(0.0, 1.0 - area / max(c.small_area_px, 1))
                if rng.random() < min(1.0, p_miss):
                    lut_label[k] = 0
                    lut_conf[k] = 0.0
                elif alts is not None and rng.random() < c.confusion_prob:
                    lut_label[k] = int(alts[rng.integers(len(alts))])
                    lut_conf[k] = self._confidence(rng, c.confidence_wrong_min, c.confidence_wrong_max, d)
                else:
                    lut_conf[k] = self._confidence(rng, c.confidence_true_min, c.confidence_true_max, d)
            sel = mask.astype(bool)
            labels[sel] = lut_label[comp[sel]]
            conf[sel] = lut_conf[comp[sel]]
        n_blobs = int(rng.poisson(c.spurious_rate)) if c.spurious_rate > 0 else 0
        vy, vx = np.nonzero(valid)
        for _ in range(n_blobs):
            if vy.size == 0 or self._spurious_ids.size == 0:
                break
            i = int(rng.integers(vy.size))
            r = int(rng.integers(c.spurious_radius_min_px, max(c.spurious_radius_min_px, c.spurious_radius_max_px) + 1))
            blob = np.zeros(shape, np.uint8)
            axes = (max(1, r), max(1, int(r * rng.uniform(0.5, 1.0))))
            cv2.ellipse(blob, (int(vx[i]), int(vy[i])), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
            sel = (blob > 0) & valid
            labels[sel] = int(self._spurious_ids[rng.integers(self._spurious_ids.size)])
            conf[sel] = self._confidence(rng, c.confidence_wrong_min, c.confidence_wrong_max,
                                         float(depth0[vy[i], vx[i]]))
        return SegmentationResult(labels=labels, confidence=conf.astype(np.float32))


def make_segmenter(kind: str = "ground_truth", *, config: NoisySegmenterConfig | None = None,
                   seed: int = 0) -> Segmenter:
    """Factory by name: "ground_truth" | "noisy"."""
    if kind in ("ground_truth", "gt"):
        return GroundTruthSegmenter()
    if kind in ("noisy", "noisy_simulated"):
        return NoisySegmenter(config, seed)
    raise ValueError(f"unknown segmenter {kind!r}; known: ground_truth, noisy")
