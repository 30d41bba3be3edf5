"""Detection scores as the DSN 2020 authors computed them: per trial, then averaged over trials.

`f1_weighted`: the F1 of each class (erroneous and normal) weighted by its support in the
trial (scikit-learn's `average="weighted"`); `f1_weighted_trial` and `auc_trial_mean` average
the per-trial values over trials (a trial with one class only has no AUC and is skipped).
These are the method-comparable keys of issue 12; monitors.metrics has the pooled scores.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from monitors.metrics import roc_auc


def f1_weighted(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Support-weighted mean of the two classes' F1 scores (NaN for an empty trial)."""
    y, p = np.asarray(y_true, bool), np.asarray(y_pred, bool)
    if not len(y):
        return float("nan")
    total = 0.0
    for cls in (True, False):
        tp = np.sum((y == cls) & (p == cls))
        denom = np.sum(y == cls) + np.sum(p == cls)
        f1 = 2 * tp / denom if denom else 0.0
        total += f1 * np.sum(y == cls)
    return float(total / len(y))


def f1_weighted_trial(y_true: Sequence[np.ndarray], y_pred: Sequence[np.ndarray]) -> float:
    """Mean over trials of the support-weighted F1."""
    vals = [f1_weighted(y, p) for y, p in zip(y_true, y_pred, strict=True) if len(y)]
    return float(np.mean(vals)) if vals else float("nan")


def auc_trial_mean(y_true: Sequence[np.ndarray], score: Sequence[np.ndarray]) -> float:
    """Mean over trials (with both classes) of the per-trial ROC AUC."""
    vals = [
        roc_auc(np.asarray(y, bool), np.asarray(s, float))
        for y, s in zip(y_true, score, strict=True)
    ]
    vals = [v for v in vals if np.isfinite(v)]
    return float(np.mean(vals)) if vals else float("nan")


def best_threshold(
    y_true: Sequence[np.ndarray], score: Sequence[np.ndarray], n_candidates: int = 200
) -> float:
    """The score threshold (alarm when score >= it) maximising `f1_weighted_trial`."""
    s = np.concatenate([np.asarray(v, float) for v in score])
    cands = np.unique(s)
    if len(cands) > n_candidates:  # score values at evenly spaced ranks
        cands = np.unique(np.quantile(s, np.linspace(0.0, 1.0, n_candidates), method="lower"))
    best, best_f1 = float(cands[0]), -1.0
    for th in cands:
        f1 = f1_weighted_trial(y_true, [np.asarray(v) >= th for v in score])
        if f1 > best_f1:
            best, best_f1 = float(th), f1
    return best
