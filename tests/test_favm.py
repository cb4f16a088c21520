"""FAVM terms against hand-computed values on a few primitives (Appendix D)."""

import math

import numpy as np
import pytest

from scenes import categories
from systems.decision.favm import (FavmParams, FusedPrimitives, classify, compute_favm, segment_distance)
from systems.types import FREE, OccupancyMap

CAT = categories.id_of("cat")
EXACT = FavmParams(bin_fraction=0.0)


def _prims(rows):
    """rows: (x, y, z, label, conf, source, traj)."""
    a = np.array(rows, float).reshape(-1, 7)
    return FusedPrimitives(means=a[:, :3], labels=a[:, 3].astype(int), confidences=a[:, 4],
                           source=a[:, 5].astype(int), traj_id=a[:, 6].astype(int))


def _g(d2, r):
    return math.exp(-d2 / (2 * r * r))


def test_semantic_term_discounts_imagined_targets():
    prims = _prims([(2, 0, 0.2, CAT, 0.9, 0, -1),  # observed cat
                    (0, 2, 0.2, CAT, 0.8, 1, 0)])  # imagined cat
    cand = np.array([[2.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
    res = compute_favm(cand, (0, 0), prims, CAT, None, EXACT, use_E=False, use_R=False)
    S = res.terms.S_raw
    expect0 = 0.9 + 0.5 * 0.8 * _g(8, 1.0)
    expect1 = 0.9 * _g(8, 1.0) + 0.5 * 0.8
    expect2 = 0.9 * _g(4, 1.0) + 0.5 * 0.8 * _g(4, 1.0)
    assert S == pytest.approx([expect0, expect1, expect2], rel=1e-12)
    lo, hi = min(S), max(S)
    assert res.terms.S == pytest.approx((S - lo) / (hi - lo + 1e-6))
    assert res.num_target_hyp == 1


def test_reveal_term_counts_imagined_unexplored_navigable_space_within_r_vis():
    occ = OccupancyMap(origin=(-5.0, -5.0), resolution=0.5, cells=np.zeros((20, 20), np.uint8),
                       explored=np.zeros((20, 20), bool))
    r, c = occ.world_to_cell(np.array([1.0, 0.0]))
    occ.cells[r, c] = FREE  # (1, 0) is already observed free
    prims = _prims([(1.0, 0.0, 0.0, categories.FLOOR, 1.0, 1, 0),  # imagined floor, already covered
                    (3.0, 0.0, 0.0, categories.FLOOR, 0.6, 1, 0),  # imagined floor, new
                    (3.0, 0.0, 0.0, categories.FLOOR, 1.0, 0, -1),  # observed floor: never F_new
                    (3.0, 0.0, 0.3, categories.UNKNOWN, 1.0, 1, 0)])  # imagined obstacle: not navigable
    cand = np.array([[0.0, 0.0], [-0.5, 0.0], [3.0, 0.0]])
    res = compute_favm(cand, (0, 0), prims, CAT, occ, EXACT, use_S=False, use_R=False)
    E = res.terms.E_raw
    assert res.num_f_new == 1
    assert E[0] == pytest.approx(0.6 * _g(9, 1.5))
    assert E[1] == 0.0  # 3.5 m > r_vis = 3 m: the indicator cuts it
    assert E[2] == pytest.approx(0.6)


def test_risk_term_uses_distance_to_the_path_segment():
    prims = _prims([(1.0, 0.3, 0.2, categories.UNKNOWN, 0.8, 1, 0),  # imagined obstacle near the path
                    (5.0, 5.0, -0.5, categories.PIT, 0.2, 1, 1)])  # imagined pit, low confidence
    cand = np.array([[2.0, 0.0], [0.0, 2.0]])
    sets = classify(prims, CAT, None, EXACT)
    assert sets.hazard_img.tolist() == [True, True]
    assert sets.uncertain_img.tolist() == [False, True]
    res = compute_favm(cand, (0, 0), prims, CAT, None, EXACT, use_S=False, use_E=False)
    d_a = segment_distance(prims.means[:, :2], np.zeros(2), cand)
    assert d_a[0, 0] == pytest.approx(0.3)  # (1, 0.3) projects inside segment (0,0)->(2,0)
    assert d_a[1, 0] == pytest.approx(1.0)  # foot of the perpendicular on (0,0)->(0,2) is (0, 0.3)
    R = res.terms.R_raw
    pit_to_seg0 = math.hypot(3.0, 5.0)  # nearest point of (0,0)->(2,0) to (5,5) is (2,0)
    pit_to_seg1 = math.hypot(5.0, 3.0)  # nearest point of (0,0)->(0,2) to (5,5) is (0,2)
    r = 0.5
    expect0 = 0.8 * _g(0.09, r) + 0.2 * _g(pit_to_seg0 ** 2, r) + 0.5 * 0.8 * _g(pit_to_seg0 ** 2, r)
    expect1 = (0.8 * _g(d_a[1, 0] ** 2, r) + 0.2 * _g(pit_to_seg1 ** 2, r)
               + 0.5 * 0.8 * _g(pit_to_seg1 ** 2, r))
    assert R == pytest.approx([expect0, expect1], rel=1e-6)  # the path kernel runs in float32
    # m_FA = N(α_S S + α_E E − α_R R): with only R active the riskier candidate scores lowest.
    assert res.terms.m_fa[0] == 0.0 and res.terms.m_fa[1] > 0.99


def test_segment_distance_hand_values():
    q = np.array([[1.0, 1.0], [-1.0, 0.0], [3.0, 0.0]])
    d = segment_distance(q, np.zeros(2), np.array([[2.0, 0.0], [0.0, 0.0]]))
    assert d[0].tolist() == pytest.approx([1.0, 1.0, 1.0])
    assert d[1].tolist() == pytest.approx([math.sqrt(2), 1.0, 3.0])  # degenerate segment = point


def test_degenerate_normalisation_gives_zero_not_nan():
    prims = _prims([(0, 0, 0.2, CAT, 1.0, 0, -1)])
    cand = np.array([[5.0, 5.0], [5.0, -5.0]])  # symmetric: every term is equal on both
    res = compute_favm(cand, (0, 0), prims, CAT, None, EXACT)
    for x in (res.terms.S, res.terms.E, res.terms.R, res.terms.m_fa):
        assert np.all(np.isfinite(x)) and np.all(x == 0.0)
    empty = compute_favm(cand, (0, 0), _prims([]), CAT, None, EXACT)
    assert np.all(empty.terms.m_fa == 0.0)
    with pytest.raises(ValueError):
        compute_favm(cand, (0, 0), _prims([(np.nan, 0, 0, CAT, 1, 1, 0)]), CAT, None, EXACT)


def test_binning_approximates_exact_sums_and_per_trajectory_contributions():
    rng = np.random.default_rng(0)
    n = 400
    rows = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n), rng.choice([0.0, 0.2, -0.5], n),
                            rng.choice([CAT, categories.FLOOR, 0], n), rng.uniform(0, 1, n),
                            rng.integers(0, 2, n), rng.integers(0, 3, n)])
    rows[rows[:, 5] == 0, 6] = -1
    prims = _prims(rows)
    cand = rng.uniform(-4, 4, (50, 2))
    exact = compute_favm(cand, (0, 0), prims, CAT, None, EXACT, per_trajectory=True)
    binned = compute_favm(cand, (0, 0), prims, CAT, None, FavmParams(bin_fraction=0.4))
    for a, b in ((exact.terms.S_raw, binned.terms.S_raw), (exact.terms.E_raw, binned.terms.E_raw),
                 (exact.terms.R_raw, binned.terms.R_raw)):
        assert np.allclose(a, b, rtol=0.03, atol=0.03 * a.max())
    assert set(exact.per_trajectory) == {0, 1, 2}
    for terms in exact.per_trajectory.values():
        assert terms.m_fa.shape == (50,) and np.all(np.isfinite(terms.m_fa))


def test_a_stale_future_is_one_fault_kind_counted_per_decision():
    """issue 13 item 6: the age stays in the reason, the result-line key is the kind alone."""
    from systems.decision.navigator_system import (FAVM_FAULTS, FavmSystemParams, ValueMapOutput,
                                                   count_favm_fault, favm_for_decision)
    from systems.decision.value_map import Candidates, ObservationValueMap
    from systems.gaussians import make_gaussians
    from systems.types import ImaginedFuture

    xy = np.array([[1.0, 0.0], [0.0, 1.0]])
    z = np.zeros(2)
    vm = ValueMapOutput(value_map=ObservationValueMap(
        candidates=Candidates(xy=xy, is_frontier=np.zeros(2, bool), distance=np.ones(2)),
        m_act=z, m_sem=z, m_traj=z, m_heu=z, m_bar=z, heuristic_direction=np.array([1.0, 0.0]),
        heuristic_source="heading"), robot_xy=np.zeros(2))
    future = ImaginedFuture(gaussians=make_gaussians(np.array([[1.0, 0.0, 0.0]])), created_time=0.0)
    params = FavmSystemParams(max_age_s=30.0)
    faults = {}
    ages = (30.5, 31.0, 45.25)
    for now in ages:
        out = favm_for_decision(vm, future, None, 7, now, params)
        assert out.result is None and out.fault == "future_too_old" and f"{now:.1f} s" in out.reason
        faults = count_favm_fault(faults, out)
    assert faults == {"future_too_old": len(ages)} and set(faults) <= set(FAVM_FAULTS)
    # a benign state (no future yet) is not a fault
    assert count_favm_fault(faults, favm_for_decision(vm, ImaginedFuture(), None, 7, 1.0, params)) == faults
