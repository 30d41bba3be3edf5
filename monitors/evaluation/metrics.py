"""The evaluation metrics of the method, as pure functions on numpy arrays (no I/O).

Three families, each with per-trial primitives and multi-trial functions that fix the one
convention the whole project uses (a multi-trial function takes a sequence of per-trial arrays;
a single ndarray is taken as one trial):

Gestures (per-frame str labels, "" = unlabelled)
  - `frame_accuracy`, `per_gesture_accuracy`: pooled over all labelled frames of all trials
    (frames whose TRUE label is "" are left out; a "" prediction on a labelled frame is wrong).
  - `edit_score`: Levenshtein distance between the segment label sequences ("" segments left
    out), normalised to 0-100 as in Lea et al. / MS-TCN; `mean_edit_score` averages it PER TRIAL.
  - `segmental_f1` (F1@k, k = IoU threshold 0.10 / 0.25 / 0.50, scale 0-100): MS-TCN's rule —
    each predicted segment is a TP when its best-IoU same-label true segment reaches k and is not
    yet matched, else FP; unmatched true segments are FN. TP/FP/FN are POOLED over trials.
  - `jitter` (seconds, positive = early, Yasar & Alemzadeh DSN 2020): for true segment k of
    gesture g, starting at s_k, find the estimator's first run of g that overlaps [s_k, e_k);
    its onset r, clipped to the search-window start w_k, gives jitter = t[s_k] - t[r]. The window
    starts at the previous true segment's start (or its end when it has the same label g; 0 for
    the first segment), so one jitter is at most one segment early. A segment with no overlapping
    run of g is "missed": NaN, counted apart and never averaged in.
  - `gesture_summary` (the gesture block of every report) scores edit and F1 on the labelled
    frames only, as the accuracy: predictions where the truth is "" (before the first or after
    the last annotated gesture, gaps) are dropped first, as in the usual JIGSAWS protocol
    (Lea et al. 2016, trimmed to the annotated range). The per-trial primitives score the
    sequences they are given.

Erroneous gestures (binary per sample, True = erroneous)
  - `Confusion` / `confusion`: TP/FP/TN/FN; `+` pools trials, so TPR, TNR, PPV, NPV and the F1 of
    the erroneous class (scale 0-1) are micro averages over all samples given. A ratio whose
    denominator is zero (e.g. TPR with no erroneous samples) is NaN; F1 is NaN only when there is
    nothing erroneous in truth or prediction (2TP + FP + FN = 0).
  - `roc_auc`: exact, the Mann-Whitney U statistic with mid-ranks (a tied positive/negative pair
    counts 1/2); NaN when either class is absent. `roc_curve` gives the matching points (its
    trapezoid area equals `roc_auc`).

Timeliness (times in seconds; summaries report ms)
  - An erroneous gesture is a maximal run of erroneous samples with one gesture label.
  - Reaction time = error time - time of the first alarm sample inside the erroneous gesture
    (positive = early, before the error manifests). The error time is the first finite
    `error_onset` in the segment, else the segment's start (JIGSAWS labels whole gestures).
    No alarm inside -> missed: NaN, counted, not averaged.
  - % early detection = 100 * (reaction time > 0) / DETECTED erroneous gestures (the reaction
    time is defined only for detected ones); counts of detected and missed come alongside.
  - False alarms per minute: alarm events (rising edges of the flag; a flag already on at the
    first sample is one event) pooled over fault-free trials / their pooled minutes; a trial lasts
    N samples x its median time step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import rankdata

from twin.types import runs

Segment = tuple[str, int, int]  # (label, start, end) with end exclusive
Trials = np.ndarray | Sequence[np.ndarray]  # one trial, or one array per trial
F1_OVERLAPS = (0.10, 0.25, 0.50)


def _trials(x: Trials) -> list[np.ndarray]:
    """A single ndarray is one trial; anything else is a sequence of trials."""
    return [x] if isinstance(x, np.ndarray) else [np.asarray(a) for a in x]


def _pairs(a: Trials, b: Trials) -> list[tuple[np.ndarray, np.ndarray]]:
    a, b = _trials(a), _trials(b)
    if len(a) != len(b):
        raise ValueError(f"{len(a)} true trials but {len(b)} predicted")
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        if len(x) != len(y):
            raise ValueError(f"trial {i}: {len(x)} true frames but {len(y)} predicted")
    return list(zip(a, b, strict=True))


# ---------------------------------------------------------------- segments


def segments(labels: np.ndarray, ignore: Sequence = ()) -> list[Segment]:
    """Maximal runs of equal labels as (label, start, end exclusive); labels in `ignore` dropped."""
    labels = np.asarray(labels)
    return [(labels[s].item(), s, e) for s, e in runs(labels) if labels[s].item() not in ignore]


def erroneous_segments(
    erroneous: np.ndarray, gesture: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """(start, end exclusive) per erroneous gesture: runs of True, split where gesture changes."""
    err = np.asarray(erroneous, bool)
    cuts = runs(err) if gesture is None else runs(err, gesture)
    return [(s, e) for s, e in cuts if err[s]]


# ---------------------------------------------------------------- gestures


def frame_accuracy(true: Trials, pred: Trials) -> float:
    """Share of labelled frames (true != "") predicted right, pooled over trials; NaN if none."""
    hit = n = 0
    for y, p in _pairs(true, pred):
        m = y != ""
        hit, n = hit + int(np.sum(y[m] == p[m])), n + int(m.sum())
    return hit / n if n else float("nan")


def per_gesture_accuracy(true: Trials, pred: Trials) -> dict[str, float]:
    """Recall per true gesture, pooled over trials: {gesture: right frames / its frames}."""
    pairs = _pairs(true, pred)
    y = np.concatenate([a for a, _ in pairs]) if pairs else np.array([], str)
    p = np.concatenate([b for _, b in pairs]) if pairs else np.array([], str)
    return {str(g): float(np.mean(p[y == g] == g)) for g in np.unique(y) if g != ""}


def _levenshtein(a: Sequence[str], b: Sequence[str]) -> int:
    d = np.arange(len(b) + 1)
    for i, x in enumerate(a, 1):
        prev, d[0] = d.copy(), i
        for j, y in enumerate(b, 1):
            d[j] = min(prev[j] + 1, d[j - 1] + 1, prev[j - 1] + (x != y))
    return int(d[-1])


def edit_score(true: np.ndarray, pred: np.ndarray) -> float:
    """(1 - Levenshtein / max segment count) * 100 over the label sequences; 100 if both empty."""
    a = [g for g, _, _ in segments(true, ignore=("",))]
    b = [g for g, _, _ in segments(pred, ignore=("",))]
    n = max(len(a), len(b))
    return 100.0 * (1 - _levenshtein(a, b) / n) if n else 100.0


def mean_edit_score(true: Trials, pred: Trials) -> float:
    """Edit score averaged per trial (the project's convention); NaN for no trials."""
    scores = [edit_score(y, p) for y, p in _pairs(true, pred)]
    return float(np.mean(scores)) if scores else float("nan")


def f1_counts(true: np.ndarray, pred: np.ndarray, overlap: float) -> tuple[int, int, int]:
    """(TP, FP, FN) of one trial's segments at IoU threshold `overlap` (MS-TCN's matching)."""
    ys, ps = segments(true, ignore=("",)), segments(pred, ignore=("",))
    hit = np.zeros(len(ys), bool)
    tp = fp = 0
    for g, s, e in ps:
        iou = np.array(
            [
                max(0, min(e, ye) - max(s, ys_)) / (max(e, ye) - min(s, ys_)) if yg == g else 0.0
                for yg, ys_, ye in ys
            ]
        )
        k = int(np.argmax(iou)) if len(iou) else -1
        if k >= 0 and iou[k] >= overlap and not hit[k]:
            tp, hit[k] = tp + 1, True
        else:
            fp += 1
    return tp, fp, len(ys) - int(hit.sum())


def segmental_f1(true: Trials, pred: Trials, overlap: float) -> float:
    """F1@overlap (0-100) from TP/FP/FN pooled over trials; NaN if no segments anywhere."""
    tp = fp = fn = 0
    for y, p in _pairs(true, pred):
        a, b, c = f1_counts(y, p, overlap)
        tp, fp, fn = tp + a, fp + b, fn + c
    den = 2 * tp + fp + fn
    return 100.0 * 2 * tp / den if den else float("nan")


def jitter(t: np.ndarray, true: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Per labelled true segment: t[onset] - t[first report], s (positive = early; NaN = missed)."""
    t, pred = np.asarray(t, float), np.asarray(pred)
    ys = segments(true, ignore=("",))
    out = np.full(len(ys), np.nan)
    for k, (g, s, e) in enumerate(ys):
        w0 = 0 if k == 0 else (ys[k - 1][2] if ys[k - 1][0] == g else ys[k - 1][1])
        inside = np.flatnonzero(pred[s:e] == g)
        if len(inside) == 0:
            continue
        r = s + int(inside[0])
        while r > w0 and pred[r - 1] == g:  # walk back to the onset of that predicted run
            r -= 1
        out[k] = t[s] - t[r]
    return out


def gesture_summary(ts: Trials, true: Trials, pred: Trials) -> dict[str, float]:
    """The gesture block of results.json: accuracy, edit, f1@10/25/50, jitter (ms), missed count."""
    pairs = _pairs(true, pred)
    j = np.concatenate(
        [[]] + [jitter(t, y, p) for t, (y, p) in zip(_trials(ts), pairs, strict=True)]
    )
    found = j[np.isfinite(j)]
    # segments on the labelled frames only, as the accuracy: what an estimator says before
    # the first or after the last annotated gesture (or in a gap) is not scored, and a trial
    # with no annotation at all is no trial here (its empty-vs-empty edit would count 100)
    lab = [(y[y != ""], p[y != ""]) for y, p in pairs if (y != "").any()]
    y_lab, p_lab = zip(*lab, strict=True) if lab else ((), ())
    out = {"accuracy": frame_accuracy(true, pred), "edit": mean_edit_score(y_lab, p_lab)}
    out |= {f"f1@{round(k * 100)}": segmental_f1(y_lab, p_lab, k) for k in F1_OVERLAPS}
    out["jitter_ms_mean"] = float(np.mean(found) * 1e3) if len(found) else float("nan")
    out["jitter_missed"] = int(len(j) - len(found))
    return out


# ---------------------------------------------------------------- erroneous gestures


@dataclass(frozen=True)
class Confusion:
    """Binary confusion counts (positive = erroneous); add them to pool trials (micro average)."""

    tp: int = 0
    fp: int = 0
    tn: int = 0
    fn: int = 0

    def __add__(self, o: Confusion) -> Confusion:
        return Confusion(self.tp + o.tp, self.fp + o.fp, self.tn + o.tn, self.fn + o.fn)

    @staticmethod
    def _ratio(a: int, b: int) -> float:
        return a / b if b else float("nan")

    @property
    def tpr(self) -> float:
        return self._ratio(self.tp, self.tp + self.fn)

    @property
    def tnr(self) -> float:
        return self._ratio(self.tn, self.tn + self.fp)

    @property
    def ppv(self) -> float:
        return self._ratio(self.tp, self.tp + self.fp)

    @property
    def npv(self) -> float:
        return self._ratio(self.tn, self.tn + self.fn)

    @property
    def f1(self) -> float:
        return self._ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn)

    def scores(self) -> dict[str, float]:
        return {"tpr": self.tpr, "tnr": self.tnr, "ppv": self.ppv, "npv": self.npv, "f1": self.f1}


def confusion(y_true: Trials, y_pred: Trials) -> Confusion:
    """Pooled confusion counts of boolean per-sample truth and prediction (one or more trials)."""
    c = Confusion()
    for y, p in _pairs(y_true, y_pred):
        y, p = y.astype(bool), p.astype(bool)
        c += Confusion(
            int(np.sum(y & p)), int(np.sum(~y & p)), int(np.sum(~y & ~p)), int(np.sum(y & ~p))
        )
    return c


def _scored(y_true: Trials, score: Trials) -> tuple[np.ndarray, np.ndarray]:
    pairs = _pairs(y_true, score)
    y = np.concatenate([a for a, _ in pairs]).astype(bool) if pairs else np.array([], bool)
    s = np.concatenate([b for _, b in pairs]).astype(float) if pairs else np.array([])
    if not np.all(np.isfinite(s)):
        raise ValueError("scores must be finite")
    return y, s


def roc_auc(y_true: Trials, score: Trials) -> float:
    """Exact ROC AUC = Mann-Whitney U / (n_pos n_neg), ties at 1/2; NaN if a class is absent."""
    y, s = _scored(y_true, score)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    rank_sum = rankdata(s)[y].sum()  # mid-ranks: a tie between classes counts one half
    return float((rank_sum - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_curve(y_true: Trials, score: Trials) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(fpr, tpr, thresholds): alarm when score >= threshold; first point (0, 0) at +inf.

    With one class absent, its rate is NaN throughout.
    """
    y, s = _scored(y_true, score)
    order = np.argsort(-s, kind="stable")
    y, s = y[order], s[order]
    last = np.flatnonzero(np.diff(s) != 0) if len(s) else np.array([], int)
    last = np.concatenate([last, [len(s) - 1]]) if len(s) else last  # last index of each score
    tps = np.concatenate([[0], np.cumsum(y)[last]])
    fps = np.concatenate([[0], np.cumsum(~y)[last]])
    with np.errstate(invalid="ignore", divide="ignore"):
        tpr, fpr = tps / tps[-1], fps / fps[-1]
    return fpr, tpr, np.concatenate([[np.inf], s[last]])


def auc_by_group(y_true: Trials, score: Trials, groups: Trials) -> dict[str, float]:
    """ROC AUC per group label (e.g. per gesture), samples pooled over trials."""
    y, s = _scored(y_true, score)
    g = np.concatenate([np.array([], str)] + _trials(groups))
    return {str(k): roc_auc(y[g == k], s[g == k]) for k in np.unique(g)}


def detection_summary(y_true: Trials, y_pred: Trials, score: Trials) -> dict[str, float]:
    """AUC (from scores) and TPR/TNR/PPV/NPV/F1 (from decisions), micro over all samples."""
    return {"auc": roc_auc(y_true, score)} | confusion(y_true, y_pred).scores()


# ---------------------------------------------------------------- timeliness


def reaction_times(
    t: np.ndarray,
    erroneous: np.ndarray,
    alarm: np.ndarray,
    error_onset: np.ndarray | None = None,
    gesture: np.ndarray | None = None,
) -> np.ndarray:
    """Per erroneous gesture: error time - first alarm inside it, s (+ = early; NaN = missed)."""
    t, alarm = np.asarray(t, float), np.asarray(alarm, bool)
    onsets = np.full(len(t), np.nan) if error_onset is None else np.asarray(error_onset, float)
    segs = erroneous_segments(erroneous, gesture)
    out = np.full(len(segs), np.nan)
    for k, (s, e) in enumerate(segs):
        hits = np.flatnonzero(alarm[s:e])
        if len(hits) == 0:
            continue
        onset = onsets[s:e][np.isfinite(onsets[s:e])]
        out[k] = (onset[0] if len(onset) else t[s]) - t[s + hits[0]]
    return out


def timeliness_summary(reactions: Trials) -> dict[str, float]:
    """Mean/median reaction (ms) and % early over detected erroneous gestures, with counts."""
    r = np.concatenate([np.array([])] + _trials(reactions))
    found = r[np.isfinite(r)]
    nan = float("nan")
    return {
        "reaction_ms_mean": float(np.mean(found) * 1e3) if len(found) else nan,
        "reaction_ms_median": float(np.median(found) * 1e3) if len(found) else nan,
        "early_pct": float(100.0 * np.mean(found > 0)) if len(found) else nan,
        "n_detected": int(len(found)),
        "n_missed": int(len(r) - len(found)),
    }


def alarm_events(alarm: np.ndarray) -> int:
    """Number of rising edges of the alarm flag (a flag on at the first sample is one event)."""
    a = np.asarray(alarm, bool)
    return int(np.sum(a[1:] & ~a[:-1]) + (a[0] if len(a) else 0))


def false_alarms_per_minute(ts: Trials, alarms: Trials) -> float:
    """Alarm events per minute on fault-free trials, pooled; a trial lasts N x median step."""
    events = minutes = 0.0
    for t, a in _pairs(ts, alarms):
        events += alarm_events(a)
        minutes += len(t) * float(np.median(np.diff(t))) / 60 if len(t) > 1 else 0.0
    return events / minutes if minutes else float("nan")


def ms_per_sample(total_s: float, n_samples: int) -> float:
    """Compute time per sample in ms from a total time (s) and a sample count; NaN for none."""
    return 1e3 * total_s / n_samples if n_samples else float("nan")
