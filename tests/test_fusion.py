"""Fusion: debouncing, per-gesture thresholds, alarm events, streaming equals batch."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.alarms.fusion import Debounce, Fusion, choose_thresholds, debounce_batch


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
    from monitors.learn.train import segment_scores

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
