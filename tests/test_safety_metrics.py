"""Safety metrics on hand-computed runs: detection, lead, latency, false alarms, bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from monitors.evaluation.safety_metrics import (
    SAFETY_KEYS,
    RunView,
    causal_bound,
    early_pct_all_gestures,
    poisson_upper,
    run_result,
    safety_summary,
    weighted_f1,
)

T = np.arange(100) * 0.1  # 10 s at 10 Hz


def _flag(*spans: tuple[int, int]) -> np.ndarray:
    f = np.zeros(len(T), bool)
    for a, b in spans:
        f[a:b] = True
    return f


def erroneous_run(alarm, score=None) -> RunView:
    """Erroneous gesture samples 40..79, fault from 55, error at 6.5 s (sample 65)."""
    err = _flag((40, 80))
    onset = np.where(err, 6.5, np.nan)
    return RunView(T, alarm, err, _flag((55, 70)), _flag((55, 80)), onset, score)


def clean_run(alarm) -> RunView:
    z = np.zeros(len(T), bool)
    return RunView(T, alarm, z, z, z)


def benign_run(alarm) -> RunView:
    z = np.zeros(len(T), bool)
    return RunView(T, alarm, z, _flag((30, 50)), z)


def test_detection_lead_latency_of_one_run():
    r = run_result(erroneous_run(_flag((60, 75))))
    assert r.detected and r.fault_onset == pytest.approx(5.5)
    assert r.lead == pytest.approx(0.5) and r.latency == pytest.approx(0.5)
    # an alarm in the fault-free prefix that stays on is a false alarm, not a detection
    r = run_result(erroneous_run(_flag((42, 90))))
    assert not r.detected and r.alarms_before_fault == 1
    # raised after the error but inside its gesture: detected late (negative lead)
    r = run_result(erroneous_run(_flag((70, 72))))
    assert r.detected and r.lead == pytest.approx(-0.5)
    # after the error's gesture ended: missed
    assert not run_result(erroneous_run(_flag((85, 90)))).detected
    # an earlier, separate fault raised the alarm and it is still on when the causal one
    # starts: detected, with negative latency; counted from the first fault, not a false alarm
    two = erroneous_run(_flag((32, 60)))
    two = RunView(two.t, two.alarm, two.erroneous, _flag((30, 35), (55, 70)), two.unsafe)
    r = run_result(two)
    assert r.detected and r.alarms_before_fault == 0
    assert r.latency == pytest.approx(3.2 - 5.5) and r.fault_onset == pytest.approx(3.0)


def test_summary_hand_computed():
    runs = [
        erroneous_run(_flag((60, 75))),  # early, lead 0.5 s, latency 0.5 s
        erroneous_run(_flag((70, 72))),  # late, lead -0.5 s, latency 1.5 s
        erroneous_run(_flag((10, 12), (58, 60))),  # false alarm before the fault, then early
        erroneous_run(np.zeros(100, bool)),  # missed
        clean_run(_flag((5, 8), (50, 51))),  # 2 false alarms in 10 s
        clean_run(np.zeros(100, bool)),
        benign_run(_flag((35, 40))),  # alarm during a harmless fault
        benign_run(np.zeros(100, bool)),
    ]
    s = safety_summary(runs)
    assert tuple(s) == SAFETY_KEYS
    assert s["run_detection_rate"] == pytest.approx(3 / 4)
    assert s["early_rate"] == pytest.approx(2 / 4)  # denominator: all erroneous runs
    assert s["lead_ms_median"] == pytest.approx(500.0)  # leads 0.5, -0.5, 0.7 s
    assert s["latency_ms_median"] == pytest.approx(500.0)  # 0.5, 1.5, 0.3 s
    minutes = 2 * 10 / 60
    assert s["false_alarms_per_min"] == pytest.approx(2 / minutes)
    assert s["false_alarms_per_min_ub95"] == pytest.approx(chi2.ppf(0.95, 6) / 2 / minutes)
    assert s["alarms_before_fault_rate"] == pytest.approx(1 / 6)  # 6 faulty runs
    assert s["benign_fault_alarm_rate"] == pytest.approx(1 / 2)
    assert s["auc_trial_mean"] is None  # no scores given


def test_undefined_numbers_are_none_never_nan():
    s = safety_summary([clean_run(np.zeros(100, bool))])
    assert s["false_alarms_per_min"] == 0.0
    assert s["false_alarms_per_min_ub95"] == pytest.approx(-math.log(0.05) / (10 / 60))
    for key in ("run_detection_rate", "early_rate", "lead_ms_median", "latency_ms_median"):
        assert s[key] is None
    assert all(v is None or math.isfinite(v) for v in s.values())
    assert all(v is None for v in safety_summary([]).values())


def test_poisson_upper_bound_is_exact():
    assert poisson_upper(0, 1.0) == pytest.approx(2.995732, abs=1e-5)  # -ln 0.05
    assert poisson_upper(3, 2.0) == pytest.approx(7.753657 / 2, abs=1e-5)
    assert poisson_upper(1, 0.0) is None


def test_weighted_f1_and_trial_means():
    y = np.array([0, 0, 0, 1, 1, 1, 1, 1], bool)
    p = np.array([0, 1, 0, 0, 1, 1, 1, 1], bool)
    # class 0: tp 2, fp 1, fn 1 -> 4/6; class 1: tp 4, fp 1, fn 1 -> 8/10; weights 3/8, 5/8
    assert weighted_f1(y, p) == pytest.approx(3 / 8 * 4 / 6 + 5 / 8 * 8 / 10)
    assert weighted_f1(np.zeros(4, bool), np.zeros(4, bool)) == 1.0
    score_good = np.where(_flag((40, 80)), 0.9, 0.1)
    score_half = np.where(_flag((60, 100)), 0.9, 0.1)
    runs = [erroneous_run(_flag((40, 80)), score_good), erroneous_run(_flag(), score_half)]
    s = safety_summary(runs + [clean_run(np.zeros(100, bool))])
    assert s["f1_weighted_trial"] == pytest.approx(
        (1.0 + weighted_f1(runs[1].erroneous, _flag()) + 1.0) / 3
    )
    # AUC per trial: 1.0, and (40 pos: 20 at 0.9, 20 at 0.1; 60 neg: 20 at 0.9, 40 at 0.1)
    half = (20 * 40 + 0.5 * 20 * 20 + 0.5 * 20 * 40) / (40 * 60)
    assert s["auc_trial_mean"] == pytest.approx((1.0 + half) / 2)  # the clean run has no AUC


def test_method_early_counts_prefix_alarms_and_all_gestures():
    runs = [erroneous_run(_flag((42, 44))), erroneous_run(np.zeros(100, bool))]
    assert early_pct_all_gestures(runs) == pytest.approx(50.0)  # prefix alarm is "early"
    assert safety_summary(runs)["early_rate"] == 0.0  # ... but not in the safety view


def test_causal_bound():
    runs = [erroneous_run(np.zeros(100, bool)), clean_run(np.zeros(100, bool))]
    b = causal_bound(runs)
    assert b["tpr_bound"] == pytest.approx(25 / 40) == b["tpr_unsafe"]
    assert b["f1_bound"] == pytest.approx(2 * 0.625 / 1.625)
    oracle = weighted_f1(_flag((40, 80)), _flag((55, 80)))
    assert b["f1_weighted_trial_oracle"] == pytest.approx((oracle + 1.0) / 2)
    # an earlier, benign fault inside the erroneous gesture: reachable from there on, but
    # unsafe only from the causal one
    r = runs[0]
    early = RunView(r.t, r.alarm, r.erroneous, _flag((45, 48), (55, 70)), r.unsafe)
    b = causal_bound([early])
    assert b["tpr_bound"] == pytest.approx(35 / 40) and b["tpr_unsafe"] == pytest.approx(25 / 40)
