"""Issue 17 item 2: value map, FAVM and selection are decision-clock state.

Each is computed once per decision, in its own update event at its documented offset after the
tick; output ports only read the state, so the Meshcat visualiser's publish (at +0.25 s) and the
trace recorder never recompute anything."""

import dataclasses
import math
from pathlib import Path

import pytest

import systems.decision.navigator_system as ns
from evaluation.episode import EpisodeConfig, run_episode
from scenes.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenes/builtin/cat_behind_sofa.yaml"
P = ns.NavigatorParams()


def _tick_offset(t: float) -> float:
    return t - P.decision_period * math.floor(t / P.decision_period + 1e-9)


def test_value_map_and_favm_are_computed_once_per_decision_at_their_offsets(monkeypatch, tmp_path):
    vm_times, favm_times, favm_inputs, steps = [], [], [], []
    compute_value_map, favm_for_decision = ns.compute_value_map, ns.favm_for_decision
    navigator_step = ns.navigator_step

    def counted_vm(**kw):
        vm_times.append(kw["now"])
        return compute_value_map(**kw)

    def counted_favm(vm, future, g_obs, target_id, now, params):
        favm_times.append(now)
        favm_inputs.append(vm)
        return favm_for_decision(vm, future, g_obs, target_id, now, params)

    def counted_step(st, *, vm, favm, **kw):
        steps.append((kw["time"], vm, favm))
        return navigator_step(st, vm=vm, favm=favm, **kw)

    monkeypatch.setattr(ns, "compute_value_map", counted_vm)
    monkeypatch.setattr(ns, "favm_for_decision", counted_favm)
    monkeypatch.setattr(ns, "navigator_step", counted_step)
    # With the Meshcat visualiser (publishes at +0.25 s) and the per-decision trace both reading ports.
    r = run_episode(load_scenario(SCENARIO), EpisodeConfig(variant="full", max_steps=12, width=160, height=120,
                                                           trace=True), record=str(tmp_path / "replay.html"))
    assert r["outcome"] != "error", r
    n = r["steps"]
    assert len(vm_times) == len(favm_times) == len(steps) == n
    for t in vm_times:
        assert _tick_offset(t) == pytest.approx(P.value_map_offset_s, abs=1e-9)
    for t in favm_times:
        assert _tick_offset(t) == pytest.approx(P.favm_offset_s, abs=1e-9)
    for k, (t, vm, favm) in enumerate(steps):
        assert _tick_offset(t) == pytest.approx(P.decision_offset_s, abs=1e-9)
        # The selector decides on this very tick's value map (the FAVM's input too) and FAVM.
        assert vm.time == pytest.approx(vm_times[k]) and favm_inputs[k] is vm
        assert favm is not None


def test_the_decision_event_order_is_checked():
    ns.check_event_order(P)
    for bad in (dict(value_map_offset_s=0.0), dict(favm_offset_s=0.0002), dict(decision_offset_s=0.0004),
                dict(decision_offset_s=0.6)):
        with pytest.raises(ValueError, match="decision event order"):
            ns.WaypointSelectorSystem(dataclasses.replace(P, **bad))


def test_decision_results_are_shared_not_copied_by_drake_clones():
    import copy

    out = ns.ValueMapOutput(reason="x")
    held = ns.DecisionResult(out)
    assert copy.deepcopy(held).value is out
