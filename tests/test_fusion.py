"""Fusion: debouncing, per-gesture thresholds, alarm events, streaming equals batch."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.alarms.fusion import Debounce, Fusion, choose_thresholds, debounce_batch
from monitors.alarms.policy import AlarmPolicy
from monitors.evaluation.evaluate import event_spans
from monitors.evaluation.safety_metrics import RunView, run_result


def test_debounce_k_of_n():
    d = Debounce(2, 3)
    raw = [1, 0, 0, 1, 1, 0, 1, 0, 0, 0]
    # windows of 3: [1] [1,0] [1,0,0] [0,0,1] [0,1,1] [1,1,0] [1,0,1] [0,1,0] [1,0,0] [0,0,0]
    expect = [0, 0, 0, 0, 1, 1, 1, 0, 0, 0]
    assert [int(d.step(bool(r))) for r in raw] == expect
    assert debounce_batch(np.array(raw, bool), 2, 3).astype(int).tolist() == expect
    with pytest.raises(ValueError, match="1 <= k <= n"):
        Debounce(4, 3)


def test_single_sample_spike_is_debounced_but_a_fault_is_not():
    f = Fusion("envelope", envelope_debounce=(3, 5))
    t = np.arange(20) * 1e-3
    viol = [None] * 20
    viol[4] = "jump"  # one-sample glitch
    for i in range(10, 16):
        viol[i] = "grasper above bound"
    run = f.run(t, np.array(["G5"] * 20), np.zeros(20), viol, np.ones(20, bool))
    flags, events = run.alarm, run.events
    assert not flags[:10].any()
    assert flags[12:16].all()
    assert len(events) == 1 and events[0].source == "envelope"
    assert events[0].start == pytest.approx(t[12]) and events[0].reason.startswith("grasper")


def test_learned_alarm_uses_the_current_gestures_threshold():
    f = Fusion("learned", thresholds={"G5": 0.8, "G2": 0.3}, learned_debounce=(1, 1))
    g = np.array(["G2"] * 5 + ["G5"] * 5)
    p = np.full(10, 0.5)
    run = f.run(np.arange(10.0), g, p, [None] * 10, np.ones(10, bool))
    assert run.alarm.tolist() == [True] * 5 + [False] * 5
    assert run.events[0].gesture == "G2" and run.events[0].end == 5.0
    assert "threshold 0.30 in G2" in run.events[0].reason


def test_choose_thresholds_maximises_f1_or_reaches_tpr():
    p = np.array([0.1, 0.2, 0.3, 0.6, 0.7, 0.9, 0.4, 0.8])
    y = np.array([0, 0, 0, 1, 1, 1, 0, 0], bool)
    g = np.array(["G5"] * 6 + ["G2"] * 2)
    thr = choose_thresholds(p, y, g)
    # candidates are midpoints of neighbouring scores: 0.05 0.15 0.25 0.45 0.65 0.8
    assert thr == {"G5": pytest.approx(0.45)}  # G2 has no errors: default kept
    thr = choose_thresholds(p, y, g, mode="tpr", target_tpr=0.6)
    assert thr["G5"] == pytest.approx(0.65)  # 2 of 3 erroneous samples reach 0.65
    with pytest.raises(ValueError, match="unknown setup"):
        Fusion("magic")


def test_segment_scores_are_the_best_debounced_window_per_segment():
    from monitors.learn.operating_points import segment_scores

    p = np.array([0.9, 0.1, 0.2, 0.8, 0.7, 0.1, 0.6])
    y = np.array([0, 0, 0, 1, 1, 1, 0], bool)
    g = np.array(["G5", "G5", "G5", "G5", "G5", "G5", "G11"])
    s, lab, gest = segment_scores(p, y, g, k=2, n=3)
    # segments: ticks 0-2 (G5 normal), 3-5 (G5 erroneous), 6 (G11 normal)
    # 2nd largest of the windows ending at 0..2: -, 0.1, 0.2 -> 0.2
    # windows ending at 3..5 (they reach back into the previous segment): [0.1 0.2 0.8] -> 0.2,
    # [0.2 0.8 0.7] -> 0.7, [0.8 0.7 0.1] -> 0.7 -> 0.7;  tick 6: [0.7 0.1 0.6] -> 0.6
    np.testing.assert_allclose(s, [0.2, 0.7, 0.6])
    assert lab.tolist() == [False, True, False] and gest.tolist() == ["G5", "G5", "G11"]


def _policy_fusion(setup: str) -> Fusion:
    policy = AlarmPolicy(fa_per_min=0.2, off_ratio=0.8, min_duration_s=0.1)
    policy.thresholds_ = {"G5": 0.5, "*": 0.5}
    return Fusion(setup, policy=policy)


def _learned_then_envelope() -> tuple[np.ndarray, ...]:
    """10 s of G5 at 100 Hz: p_unsafe above the level from 1 s on (a learned alarm raised
    before the fault, still open), the fault at 3 s, an envelope rule violated 3.2-3.6 s."""
    t = np.arange(1000) * 0.01
    p = np.where(t >= 1.0, 0.9, 0.1)
    viol = [("jump" if 3.2 <= x < 3.6 else None) for x in t]
    fault = t >= 3.0
    return t, np.array(["G5"] * len(t)), p, viol, fault


def test_an_open_learned_alarm_does_not_swallow_a_later_envelope_violation():
    t, g, p, viol, fault = _learned_then_envelope()
    hybrid = _policy_fusion("hybrid").run(t, g, p, viol, np.ones(len(t), bool))
    assert [(a.source, a.start) for a in hybrid.events] == [
        ("learned", pytest.approx(1.1)),
        ("envelope", pytest.approx(3.3)),
    ]
    assert hybrid.events[1].reason == "jump" and hybrid.events[1].end == pytest.approx(3.6)
    # the stream gives the same events and flags
    st = _policy_fusion("hybrid").stream()
    flags = [st.step(x, "G5", s, v, True) for x, s, v in zip(t, p, viol, strict=True)]
    assert np.array_equal(flags, hybrid.alarm)
    assert [(a.source, a.start, a.end) for a in st.events] == [
        (a.source, a.start, a.end) for a in hybrid.events
    ]
    # so the hybrid detects the run as the envelope alone does, at the same time
    erroneous = (t >= 3.0) & (t < 6.0)
    results = {}
    for setup in ("envelope", "hybrid"):
        run = _policy_fusion(setup).run(t, g, p, viol, np.ones(len(t), bool))
        view = RunView(t, run.alarm, erroneous, fault, erroneous,
                       spans=event_spans(t, run.events))  # fmt: skip
        results[setup] = run_result(view)
    assert results["envelope"].detected and results["hybrid"].detected
    assert results["hybrid"].first_alarm == results["envelope"].first_alarm
    assert results["hybrid"].detected_by == {"envelope"}
    assert results["hybrid"].alarms_before_fault == 1  # the learned one still counts
    # read from the fused flag alone, the same run was not a detection
    flag_only = RunView(t, hybrid.alarm, erroneous, fault, erroneous)
    assert not run_result(flag_only).detected
