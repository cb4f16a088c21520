"""Tests of systems/perception/segmentation.py (ground-truth pass-through and the simulated noisy segmenter)."""

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from scenes import categories
from systems.perception.mapper_config import MapperConfig
from systems.perception.mapping import empty_mapper_state, integrate_frame
from systems.perception.segmentation import (GroundTruthSegmenter, NoisySegmenter, NoisySegmenterConfig, Segmenter,
                                             SegmentationResult, make_segmenter)
from systems.perception.voxel_map import gaussians_from_voxels
from systems.types import RgbdFrame

CHAIR, SOFA, CAT = (categories.id_of(n) for n in ("chair", "sofa", "cat"))
K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])


def tiles_frame(depth_m: float, size: int, t: float = 0.0, category: int = CHAIR, gap: int = 4):
    """240 x 320 frame: a wall background with a grid of size x size squares of one category."""
    labels = np.full((240, 320), categories.WALL, np.int32)
    labels[200:] = categories.FLOOR
    n = 0
    for r in range(gap, 200 - size, size + gap):
        for c in range(gap, 320 - size, size + gap):
            labels[r:r + size, c:c + size] = category
            n += 1
    depth = np.full((240, 320), depth_m, np.float32)
    return RgbdFrame(depth=depth, labels=labels, K=K, X_WC=np.eye(4), timestamp=t), n


def count_components(labels: np.ndarray, category: int) -> int:
    import cv2
    return cv2.connectedComponents((labels == category).astype(np.uint8), connectivity=8)[0] - 1


def quiet(**kw) -> NoisySegmenterConfig:
    """No noise unless asked."""
    base = dict(miss_prob_near=0.0, miss_prob_far=0.0, miss_prob_small=0.0, confusion_prob=0.0, spurious_rate=0.0)
    base.update(kw)
    return NoisySegmenterConfig(**base)


def test_ground_truth_segmenter_passes_labels_through():
    frame, _ = tiles_frame(2.0, 20)
    frame.labels[0, 0] = 0
    dut = GroundTruthSegmenter()
    assert isinstance(dut, Segmenter)
    res = dut.segment(frame)
    assert isinstance(res, SegmentationResult)
    np.testing.assert_array_equal(res.labels, frame.labels)
    assert res.confidence.dtype == np.float32 and res.confidence[0, 0] == 0 and np.all(res.confidence.ravel()[1:] == 1)
    assert dut.describe() == {"segmenter": "ground_truth"}
    assert make_segmenter("ground_truth").describe() == {"segmenter": "ground_truth"}


def test_noisy_segmenter_is_deterministic_per_seed_and_timestamp():
    frame, _ = tiles_frame(3.0, 20, t=1.0)
    a = NoisySegmenter(seed=4).segment(frame)
    b = NoisySegmenter(seed=4).segment(frame)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    frame2, _ = tiles_frame(3.0, 20, t=1.2)
    c = NoisySegmenter(seed=4).segment(frame2)
    d = NoisySegmenter(seed=5).segment(frame)
    assert not np.array_equal(a.labels, c.labels) and not np.array_equal(a.labels, d.labels)
    desc = NoisySegmenter(quiet(), seed=4).describe()
    assert desc["segmenter"] == "noisy_simulated" and desc["seed"] == 4 and desc["miss_prob_far"] == 0.0
    assert make_segmenter("noisy", seed=2).describe()["seed"] == 2
    with pytest.raises(ValueError):
        make_segmenter("glee")


def test_quiet_noisy_segmenter_keeps_labels_and_reports_confidence():
    frame, _ = tiles_frame(2.0, 20)
    res = NoisySegmenter(quiet(), seed=0).segment(frame)
    np.testing.assert_array_equal(res.labels, frame.labels)
    chair = frame.labels == CHAIR
    assert np.all((res.confidence[chair] >= 0.6 * 0.9 - 1e-6) & (res.confidence[chair] <= 0.95))
    assert np.all(res.confidence[frame.labels == categories.WALL] == 1.0)  # structure passes through


def _miss_rate(config, depth_m, size, frames=15):
    dut = NoisySegmenter(config, seed=7)
    missed = total = 0
    for k in range(frames):
        frame, n = tiles_frame(depth_m, size, t=0.2 * k)
        res = dut.segment(frame)
        kept = count_components(res.labels, CHAIR)
        missed += n - kept
        total += n
    return missed / total


def test_misses_grow_with_distance():
    cfg = quiet(miss_prob_near=0.05, miss_prob_far=0.45)
    near = _miss_rate(cfg, 1.0, 20)
    far = _miss_rate(cfg, 4.6, 20)
    assert near < 0.12 and far > 0.3 and far > 3 * near


def test_small_components_are_missed_more():
    cfg = quiet(miss_prob_near=0.05, miss_prob_small=0.4, small_area_px=600)
    small = _miss_rate(cfg, 1.0, 3, frames=3)  # 9 px: p = 0.05 + 0.4 * (1 - 9 / 600)
    large = _miss_rate(cfg, 1.0, 30)  # 900 px: p = 0.05
    assert small > 0.3 and large < 0.15


def test_confusions_stay_within_the_table():
    frame, n = tiles_frame(2.0, 20)
    res = NoisySegmenter(quiet(confusion_prob=1.0), seed=1).segment(frame)
    chair = frame.labels == CHAIR
    assert np.all(res.labels[chair] == SOFA)  # chair's only similar category
    assert np.all((res.confidence[chair] >= 0.3 * 0.9 - 1e-6) & (res.confidence[chair] <= 0.65))
    np.testing.assert_array_equal(res.labels[~chair], frame.labels[~chair])  # floor and wall untouched


def test_spurious_blobs_land_on_valid_depth_with_low_confidence():
    frame, _ = tiles_frame(2.0, 20)
    frame.depth[:, :160] = 0.0  # left half: no return
    res = NoisySegmenter(quiet(spurious_rate=6.0, spurious_categories=["cat"]), seed=3).segment(frame)
    cat = res.labels == CAT
    assert cat.any() and not cat[:, :160].any()
    assert np.all((res.confidence[cat] >= 0.3 * 0.9 - 1e-6) & (res.confidence[cat] <= 0.65))
    none = NoisySegmenter(quiet(), seed=3).segment(frame)
    assert not np.any(none.labels == CAT)


def test_noisy_segmenter_tolerates_odd_frames():
    dut = NoisySegmenter(seed=0)
    empty = dut.segment(RgbdFrame())
    assert empty.labels.size == 0
    frame, _ = tiles_frame(2.0, 20)
    frame.depth[:] = np.nan
    res = dut.segment(frame)  # no valid depth: misses still drawn, no blobs, no crash
    assert res.labels.shape == frame.labels.shape


def test_config_loads_from_yaml_and_rejects_typos():
    cfg = yaml_load_typed(schema=NoisySegmenterConfig,
                          data="{miss_prob_far: 0.3, spurious_categories: [cat], confusions: {chair: [sofa]}}")
    assert cfg.miss_prob_far == 0.3 and cfg.spurious_categories == ["cat"] and cfg.confusions["chair"] == ["sofa"]
    with pytest.raises(RuntimeError):
        yaml_load_typed(schema=NoisySegmenterConfig, data="{miss_prob_farr: 0.3}")
    mcfg = yaml_load_typed(schema=MapperConfig, data="{pixel_stride: 3, grid_center: [1.0, 2.0], target_category: cat}")
    assert mcfg.pixel_stride == 3 and mcfg.grid_center == [1.0, 2.0]
    with pytest.raises(RuntimeError):
        yaml_load_typed(schema=MapperConfig, data="{pixel_strid: 3}")


def test_mapper_with_the_noisy_segmenter_still_maps_the_floor():
    frame, _ = tiles_frame(2.0, 20)
    # A camera 0.45 m up looking down at 45 degrees onto a floor: labels all floor.
    s = np.sqrt(0.5)
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.array([[0, -s, s], [-1, 0, 0], [0, -s, -s]])
    X_WC[:3, 3] = [0, 0, 0.45]
    v = np.arange(240) + 0.5
    dy = (v - 120) / 200.0  # y_C per unit depth
    # Ray z in world per unit depth: -s * dy - s; the floor is 0.45 below.
    depth = np.tile((0.45 / (s * (1 + dy)))[:, None], (1, 320)).astype(np.float32)
    frame = RgbdFrame(depth=depth, labels=np.full((240, 320), categories.FLOOR, np.int32), K=K, X_WC=X_WC,
                      timestamp=0.0)
    cfg = MapperConfig(pixel_stride=4, grid_size_x=10.0, grid_size_y=10.0)
    state = integrate_frame(empty_mapper_state(cfg), frame, cfg, segmenter=NoisySegmenter(seed=0))
    g = gaussians_from_voxels(state.voxels)
    assert len(g) > 100 and np.mean(g.labels == categories.FLOOR) > 0.99 and np.all(np.abs(g.means[:, 2]) < 0.02)
    assert state.stats.floor_fit_fallbacks == 0 and sum(state.stats.faults.values()) == 0
