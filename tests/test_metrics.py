"""Hand-computed cases for monitors.evaluation.metrics (every expected number is worked out in a
comment)."""

import math

import numpy as np
import pytest

from monitors.evaluation import metrics as m


def L(s: str) -> np.ndarray:
    """Labels from a space-separated string; '_' stands for an unlabelled frame ("")."""
    return np.array(["" if x == "_" else x for x in s.split()])


T10 = 0.1 * np.arange(10)  # 10 frames at 10 Hz: t[i] = 0.1 i


# ---------------------------------------------------------------- segments


def test_segments_runs_end_exclusive_and_ignore():
    y = L("G1 G1 G2 _ G2")
    assert m.segments(y) == [("G1", 0, 2), ("G2", 2, 3), ("", 3, 4), ("G2", 4, 5)]
    assert m.segments(y, ignore=("",)) == [("G1", 0, 2), ("G2", 2, 3), ("G2", 4, 5)]
    assert m.segments(np.array([], str)) == []


def test_erroneous_segments_split_at_gesture_change():
    err = np.array([0, 1, 1, 1, 0, 1], bool)
    g = L("G1 G1 G2 G2 G2 G3")
    assert m.erroneous_segments(err) == [(1, 4), (5, 6)]
    # the run 1..3 crosses G1 -> G2 at frame 2, so it is two erroneous gestures
    assert m.erroneous_segments(err, g) == [(1, 2), (2, 4), (5, 6)]
    assert m.erroneous_segments(np.zeros(3, bool)) == []
    assert m.erroneous_segments(np.array([], bool)) == []


# ---------------------------------------------------------------- gestures


def test_frame_accuracy_pools_labelled_frames():
    true = [L("G1 G1 G2 _"), L("G3 G3")]
    pred = [L("G1 G2 G2 G2"), L("G3 _")]
    # trial 1: 3 labelled frames, 2 right; trial 2: 2 frames, 1 right ("" is wrong)
    # pooled 3/5 = 0.6 (a per-trial mean would give (2/3 + 1/2)/2 = 0.583)
    assert m.frame_accuracy(true, pred) == pytest.approx(0.6)
    assert math.isnan(m.frame_accuracy(L("_ _"), L("G1 G1")))
    assert math.isnan(m.frame_accuracy([], []))
    # a single ndarray is one trial
    assert m.frame_accuracy(L("G1 G2"), L("G1 G1")) == m.frame_accuracy([L("G1 G2")], [L("G1 G1")])


def test_length_mismatch_raises():
    with pytest.raises(ValueError, match="trial 0"):
        m.frame_accuracy([L("G1 G1")], [L("G1")])
    with pytest.raises(ValueError, match="2 true trials"):
        m.frame_accuracy([L("G1"), L("G1")], [L("G1")])


def test_per_gesture_accuracy_is_recall_per_true_gesture():
    true = [L("G1 G1 G2 _"), L("G3 G3")]
    pred = [L("G1 G2 G2 G2"), L("G3 _")]
    # G1: 2 frames, 1 right -> 0.5; G2: 1 of 1 -> 1.0; G3: 1 of 2 -> 0.5; "" not a gesture
    assert m.per_gesture_accuracy(true, pred) == {"G1": 0.5, "G2": 1.0, "G3": 0.5}
    assert m.per_gesture_accuracy([], []) == {}


def test_edit_score_hand_cases():
    # [G1 G2 G3] vs [G1 G3]: one deletion, max length 3 -> (1 - 1/3) 100 = 66.667
    assert m.edit_score(L("G1 G1 G2 G3"), L("G1 G1 G3 G3")) == pytest.approx(200 / 3)
    # over-segmentation [G1 G2 G1 G2 G3] vs [G1 G2 G3]: 2 insertions / 5 -> 60
    assert m.edit_score(L("G1 G2 G2 G2 G3"), L("G1 G2 G1 G2 G3")) == pytest.approx(60.0)
    # substitution [G1 G2] vs [G1 G5]: 1/2 -> 50
    assert m.edit_score(L("G1 G2"), L("G1 G5")) == pytest.approx(50.0)
    # "" splits a run: pred segments [G1 G1] vs [G1]: 1 insertion / 2 -> 50
    assert m.edit_score(L("G1 G1 G1"), L("G1 _ G1")) == pytest.approx(50.0)
    assert m.edit_score(L("_ _"), L("_ _")) == 100.0  # nothing on either side
    assert m.edit_score(L("_ _"), L("G1 G1")) == 0.0  # 1 insertion / 1


def test_mean_edit_score_averages_per_trial():
    true = [L("G1 G1 G2 G3"), L("G4 G5")]
    pred = [L("G1 G1 G3 G3"), L("G4 G5")]
    # (66.667 + 100) / 2 = 83.333
    assert m.mean_edit_score(true, pred) == pytest.approx(250 / 3)
    assert math.isnan(m.mean_edit_score([], []))


def test_f1_counts_iou_thresholds():
    true = L("G1 G1 G1 G1 G2 G2 G2 G2")
    pred = L("G1 G1 G2 G2 G2 G2 G2 G2")
    # pred G1 [0,2) vs true G1 [0,4): IoU 2/4 = 0.5; pred G2 [2,8) vs true G2 [4,8): 4/6 = 0.667
    assert m.f1_counts(true, pred, 0.5) == (2, 0, 0)
    assert m.f1_counts(true, pred, 0.6) == (1, 1, 1)  # G1 fails -> FP, true G1 unmatched -> FN


def test_f1_counts_one_true_segment_matches_once():
    true = L("G1 G1 G1 G1 G1 G1")
    pred = L("G1 G1 G2 G1 G1 G1")
    # pred G1 [0,2): IoU 2/6 = 0.333; G2 [2,3): no true G2 -> FP; G1 [3,6): IoU 3/6 = 0.5
    # at 0.25 the first G1 takes the true segment, the second finds it taken -> FP
    assert m.f1_counts(true, pred, 0.25) == (1, 2, 0)
    # at 0.5 only the second G1 passes
    assert m.f1_counts(true, pred, 0.5) == (1, 2, 0)
    # at 0.55 nothing passes: 3 FP, the true segment is a FN
    assert m.f1_counts(true, pred, 0.55) == (0, 3, 1)


def test_f1_counts_ignores_unlabelled_prediction():
    # pred "" frames form no segment; pred G1 [2,4) vs true G1 [0,4): IoU 0.5
    assert m.f1_counts(L("G1 G1 G1 G1"), L("_ _ G1 G1"), 0.5) == (1, 0, 0)


def test_segmental_f1_pools_counts_over_trials():
    a = (L("G1 G1 G1 G1 G2 G2 G2 G2"), L("G1 G1 G2 G2 G2 G2 G2 G2"))  # (2, 0, 0) at 0.5
    c = (L("G1 G1"), L("G2 G2"))  # (0, 1, 1)
    # pooled TP 2, FP 1, FN 1: 2*2 / (4 + 1 + 1) = 66.667 (per-trial mean would be 50)
    assert m.segmental_f1([a[0], c[0]], [a[1], c[1]], 0.5) == pytest.approx(200 / 3)
    assert m.segmental_f1(*a, 0.5) == pytest.approx(100.0)
    assert math.isnan(m.segmental_f1(L("_ _"), L("_ _"), 0.1))
    assert m.segmental_f1(*c, 0.1) == 0.0


def test_jitter_early_exact_and_missed():
    true = L("G1 G1 G1 G1 G2 G2 G2 G2 G3 G3")
    pred = L("G1 G1 G1 G2 G2 G2 G2 G2 G1 G1")
    j = m.jitter(T10, true, pred)
    # G1: reported at frame 0 = onset -> 0; G2: onset 0.4, run of G2 starts at 0.3 -> +0.1 early
    # G3 never reported -> missed (NaN)
    assert j[:2] == pytest.approx([0.0, 0.1])
    assert math.isnan(j[2])


def test_jitter_late_and_blip_in_previous_segment():
    true = L("G1 G1 G1 G1 G2 G2 G2 G2")
    pred = L("G1 G2 G1 G1 G1 G1 G2 G2")
    # the G2 blip at frame 1 does not overlap true G2 [4,8); the run that does starts at 0.6
    # jitter = 0.4 - 0.6 = -0.2 (late)
    assert m.jitter(T10[:8], true, pred) == pytest.approx([0.0, -0.2])


def test_jitter_clipped_to_previous_segment_start():
    true = L("G1 G1 G2 G2 G3 G3")
    pred = L("G3 G3 G3 G3 G3 G3")
    # G1, G2 missed; G3's run starts at 0 but the window starts at G2's start (frame 2):
    # jitter = t[4] - t[2] = 0.2
    j = m.jitter(T10[:6], true, pred)
    assert np.isnan(j[:2]).all() and j[2] == pytest.approx(0.2)


def test_jitter_same_label_after_gap_window_starts_at_previous_end():
    true = L("G1 G1 _ G1 G1")
    pred = L("G1 G1 G1 G1 G1")
    # second G1 [3,5): previous segment is G1 too, so the window starts at its end (frame 2)
    # jitter = t[3] - t[2] = 0.1
    assert m.jitter(T10[:5], true, pred) == pytest.approx([0.0, 0.1])
    assert len(m.jitter(T10[:2], L("_ _"), L("G1 G1"))) == 0


def test_gesture_summary_keys_and_values():
    true = L("G1 G1 G1 G1 G2 G2 G2 G2 G3 G3")
    pred = L("G1 G1 G1 G2 G2 G2 G2 G2 G1 G1")
    s = m.gesture_summary([T10], [true], [pred])
    # accuracy: frames 3, 8, 9 wrong -> 7/10
    assert s["accuracy"] == pytest.approx(0.7)
    # segments [G1 G2 G3] vs [G1 G2 G1]: 1 substitution / 3 -> 66.667
    assert s["edit"] == pytest.approx(200 / 3)
    # IoU: G1 [0,3) vs [0,4) 0.75; G2 [3,8) vs [4,8) 0.8; G1 [8,10) vs true G1 0 -> FP; G3 FN
    # F1 = 2*2 / (4 + 1 + 1) = 66.667 at every threshold <= 0.75
    for k in ("f1@10", "f1@25", "f1@50"):
        assert s[k] == pytest.approx(200 / 3)
    # jitter mean over found segments (0 and +100 ms) = 50 ms; G3 missed
    assert s["jitter_ms_mean"] == pytest.approx(50.0)
    assert s["jitter_missed"] == 1


def test_gesture_summary_scores_segments_on_labelled_frames_only():
    true = L("_ _ G1 G1 _ G2 G2 _")
    pred = L("G5 G6 G1 G1 G7 G2 G2 G8")  # chatter where nothing is annotated
    s = m.gesture_summary([T10[:8]], [true], [pred])
    assert s["accuracy"] == 1.0 and s["edit"] == 100.0 and s["f1@50"] == 100.0
    assert m.edit_score(true, pred) < 50.0  # the primitive scores what it is given
    worse = m.gesture_summary([T10[:8]], [true], [L("G5 G6 G1 G2 G7 G1 G2 G8")])
    assert worse["edit"] == pytest.approx(50.0)  # [G1 G2] vs [G1 G2 G1 G2]: 2 / 4


def test_gesture_summary_leaves_unannotated_trials_out_of_the_edit_mean():
    true, pred = L("G1 G1 G2 G2"), L("G1 G2 G1 G2")  # edit 2 / 4 = 50
    unlabelled = L("_ _ _ _")  # a recording without a transcription: nothing to score
    s = m.gesture_summary([T10[:4]] * 3, [true, unlabelled, unlabelled], [pred, pred, pred])
    assert s["edit"] == pytest.approx(50.0)  # not (50 + 100 + 100) / 3
    assert s == m.gesture_summary([T10[:4]], [true], [pred])
    assert math.isnan(m.gesture_summary([T10[:4]], [unlabelled], [pred])["edit"])


# ---------------------------------------------------------------- erroneous gestures


def test_confusion_rates():
    y = np.array([1, 1, 1, 0, 0, 0, 0, 0], bool)
    p = np.array([1, 1, 0, 1, 1, 0, 0, 0], bool)
    c = m.confusion(y, p)
    assert (c.tp, c.fp, c.tn, c.fn) == (2, 2, 3, 1)
    # TPR 2/3, TNR 3/5, PPV 2/4, NPV 3/4, F1 2*2 / (4 + 2 + 1) = 4/7
    assert c.scores() == pytest.approx(
        {"tpr": 2 / 3, "tnr": 0.6, "ppv": 0.5, "npv": 0.75, "f1": 4 / 7}
    )


def test_confusion_micro_pools_trials():
    y = [np.array([1, 1, 1, 0, 0, 0, 0, 0]), np.array([0, 0])]
    p = [np.array([1, 1, 0, 1, 1, 0, 0, 0]), np.array([0, 1])]
    c = m.confusion(y, p)
    # trial 2 adds FP 1, TN 1 -> TP 2, FP 3, TN 4, FN 1: TNR 4/7, PPV 2/5
    assert (c.tp, c.fp, c.tn, c.fn) == (2, 3, 4, 1)
    assert c.tnr == pytest.approx(4 / 7) and c.ppv == pytest.approx(0.4)


def test_confusion_degenerate_cases_are_nan():
    c = m.confusion(np.zeros(4, bool), np.zeros(4, bool))
    # no erroneous samples and none predicted: TPR, PPV, F1 undefined; TNR = NPV = 1
    assert math.isnan(c.tpr) and math.isnan(c.ppv) and math.isnan(c.f1)
    assert c.tnr == 1.0 and c.npv == 1.0
    c = m.confusion(np.zeros(4, bool), np.array([0, 1, 0, 0], bool))
    # one false alarm: PPV 0/1 = 0, F1 0 / (0 + 1 + 0) = 0; TPR still undefined
    assert c.ppv == 0.0 and c.f1 == 0.0 and math.isnan(c.tpr)
    assert m.confusion([], []) == m.Confusion()


def test_roc_auc_pairs():
    y = np.array([1, 0, 1, 0], bool)
    s = np.array([0.9, 0.8, 0.4, 0.2])
    # pos/neg pairs: (.9>.8) (.9>.2) (.4<.8) (.4>.2) -> 3 of 4 = 0.75
    assert m.roc_auc(y, s) == pytest.approx(0.75)
    assert m.roc_auc(y, -s) == pytest.approx(0.25)


def test_roc_auc_ties_count_half():
    y = np.array([1, 1, 0, 0], bool)
    s = np.array([0.5, 0.7, 0.5, 0.3])
    # pairs: (.5 = .5) 1/2, (.5 > .3) 1, (.7 > .5) 1, (.7 > .3) 1 -> 3.5 / 4 = 0.875
    # (mid-ranks: .3 -> 1, .5 .5 -> 2.5, .7 -> 4; (2.5 + 4 - 3) / 4 = 0.875)
    assert m.roc_auc(y, s) == pytest.approx(0.875)
    assert m.roc_auc(y, np.ones(4)) == pytest.approx(0.5)  # all tied


def test_roc_auc_degenerate_and_bad_input():
    assert math.isnan(m.roc_auc(np.zeros(3, bool), np.array([0.1, 0.2, 0.3])))
    assert math.isnan(m.roc_auc(np.ones(3, bool), np.array([0.1, 0.2, 0.3])))
    assert math.isnan(m.roc_auc([], []))
    with pytest.raises(ValueError, match="finite"):
        m.roc_auc(np.array([1, 0], bool), np.array([np.nan, 0.1]))


def test_roc_auc_pools_trials():
    # trial 1 alone: pos .9 vs neg .1 -> 1; trial 2 alone: pos .2 vs neg .3 -> 0
    # pooled pairs: (.9>.1) (.9>.3) (.2>.1) (.2<.3) -> 3/4
    y = [np.array([1, 0], bool), np.array([1, 0], bool)]
    s = [np.array([0.9, 0.1]), np.array([0.2, 0.3])]
    assert m.roc_auc(y, s) == pytest.approx(0.75)


def test_roc_curve_points_and_area():
    y = np.array([1, 1, 0, 0], bool)
    s = np.array([0.5, 0.7, 0.5, 0.3])
    fpr, tpr, thr = m.roc_curve(y, s)
    # thresholds inf, .7, .5, .3: alarms {}, {.7}, {.7 .5 .5}, all
    assert thr.tolist() == [np.inf, 0.7, 0.5, 0.3]
    assert tpr.tolist() == [0.0, 0.5, 1.0, 1.0]
    assert fpr.tolist() == [0.0, 0.0, 0.5, 1.0]
    # trapezoids: 0 + (0.5 + 1)/2 * 0.5 + 1 * 0.5 = 0.875 = roc_auc (ties as the diagonal)
    assert np.trapezoid(tpr, fpr) == pytest.approx(m.roc_auc(y, s))
    fpr, tpr, _ = m.roc_curve(np.ones(2, bool), np.array([0.1, 0.2]))
    assert np.isnan(fpr).all() and tpr.tolist() == [0.0, 0.5, 1.0]


def test_auc_by_group():
    y = np.array([1, 0, 0, 1, 1], bool)
    s = np.array([0.9, 0.1, 0.95, 0.3, 0.4])
    g = L("G1 G1 G1 G2 G2")
    out = m.auc_by_group(y, s, g)
    # G1: pos .9 vs negs .1 (win) and .95 (loss) -> 0.5; G2 has no negatives -> NaN
    assert out["G1"] == pytest.approx(0.5) and math.isnan(out["G2"])


def test_detection_summary():
    y = np.array([1, 0, 1, 0], bool)
    s = np.array([0.9, 0.8, 0.4, 0.2])
    out = m.detection_summary(y, s > 0.5, s)
    # decisions [1 1 0 0]: TP 1, FP 1, TN 1, FN 1 -> all rates 0.5, F1 2/4; AUC 0.75 as above
    assert out == pytest.approx(
        {"auc": 0.75, "tpr": 0.5, "tnr": 0.5, "ppv": 0.5, "npv": 0.5, "f1": 0.5}
    )


# ---------------------------------------------------------------- timeliness


def test_reaction_times_early_late_missed():
    err = np.array([0, 0, 1, 1, 1, 0, 0, 1, 1, 0], bool)
    onset = np.full(10, np.nan)
    onset[2:5] = 0.45
    alarm = np.array([0, 0, 0, 1, 1, 0, 0, 0, 0, 1], bool)
    r = m.reaction_times(T10, err, alarm, onset)
    # segment [2,5): error at 0.45, first alarm inside at 0.3 -> +0.15 (early)
    # segment [7,9): no alarm inside (the one at frame 9 is after it) -> missed
    assert r[0] == pytest.approx(0.15) and math.isnan(r[1])
    alarm[8] = True
    # no onset given for [7,9): its start 0.7 is the error time; alarm at 0.8 -> -0.1 (late)
    assert m.reaction_times(T10, err, alarm, onset)[1] == pytest.approx(-0.1)


def test_reaction_time_alarm_carried_in_from_before():
    err = np.array([0, 0, 1, 1, 0], bool)
    alarm = np.array([0, 1, 1, 1, 0], bool)
    onset = np.array([np.nan, np.nan, 0.3, 0.3, np.nan])
    # the first alarm sample INSIDE the segment is frame 2 (t 0.2): 0.3 - 0.2 = +0.1
    assert m.reaction_times(T10[:5], err, alarm, onset) == pytest.approx([0.1])


def test_reaction_times_split_by_gesture():
    err = np.array([0, 0, 1, 1, 1, 1, 0, 0], bool)
    g = L("G1 G1 G1 G1 G2 G2 G2 G2")
    alarm = np.array([0, 0, 0, 1, 0, 1, 0, 0], bool)
    # erroneous gestures [2,4) (G1) and [4,6) (G2); no onsets -> starts 0.2 and 0.4
    # alarms at 0.3 and 0.5 -> -0.1 each
    assert m.reaction_times(T10[:8], err, alarm, gesture=g) == pytest.approx([-0.1, -0.1])
    assert len(m.reaction_times(T10[:8], np.zeros(8, bool), alarm)) == 0


def test_timeliness_summary():
    r = [np.array([0.3, np.nan]), np.array([-0.1, 0.05, 0.0])]
    s = m.timeliness_summary(r)
    # detected [.3 -.1 .05 0]: mean .25/4 = 62.5 ms; median (0 + .05)/2 = 25 ms
    # early (> 0): .3 and .05 -> 2 of 4 detected = 50 % (0 is not early); 1 missed
    assert s == pytest.approx(
        {
            "reaction_ms_mean": 62.5,
            "reaction_ms_median": 25.0,
            "early_pct": 50.0,
            "n_detected": 4,
            "n_missed": 1,
        }
    )
    s = m.timeliness_summary([np.array([np.nan])])
    assert math.isnan(s["reaction_ms_mean"]) and math.isnan(s["early_pct"])
    assert (s["n_detected"], s["n_missed"]) == (0, 1)
    assert m.timeliness_summary([])["n_detected"] == 0


def test_alarm_events_rising_edges():
    assert m.alarm_events(np.array([0, 1, 1, 0, 1], bool)) == 2
    assert m.alarm_events(np.array([1, 1, 0], bool)) == 1  # on from the first sample
    assert m.alarm_events(np.array([0, 0], bool)) == 0
    assert m.alarm_events(np.array([], bool)) == 0


def test_false_alarms_per_minute_pooled():
    t1, t2 = 0.01 * np.arange(6000), 0.01 * np.arange(3000)  # 60 s and 30 s
    a1 = np.zeros(6000, bool)
    a1[[10, 11, 500, 4000]] = True  # events at 10 (10-11 is one), 500, 4000 -> 3
    a2 = np.zeros(3000, bool)
    # 3 events / 1.5 min = 2.0 per minute
    assert m.false_alarms_per_minute([t1, t2], [a1, a2]) == pytest.approx(2.0)
    assert m.false_alarms_per_minute([t2], [a2]) == 0.0
    assert math.isnan(m.false_alarms_per_minute([np.array([0.0])], [np.array([True])]))


def test_ms_per_sample():
    assert m.ms_per_sample(2.0, 4000) == pytest.approx(0.5)  # 2000 ms / 4000
    assert math.isnan(m.ms_per_sample(1.0, 0))


def test_roc_auc_equals_pair_count_and_curve_area_on_random_ties():
    rng = np.random.default_rng(7)
    y = rng.random(200) < 0.3
    s = rng.integers(0, 5, 200).astype(float)  # 5 score levels: many ties
    pos, neg = s[y], s[~y]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    fpr, tpr, _ = m.roc_curve(y, s)
    assert m.roc_auc(y, s) == pytest.approx(wins / (len(pos) * len(neg)))
    assert np.trapezoid(tpr, fpr) == pytest.approx(m.roc_auc(y, s))
