"""Causal truth labels from the method's labels and the fault flags, as pure array functions.

The method labels the whole gesture in which an error manifests as `erroneous`. The causal
truth a causal monitor can meet (docs/alarms.md) is `fault_active` (an injected fault is
active) and `unsafe`: from the onset of the fault that leads to an error until the error's
gesture ends. The fault is found by time, not by counterfactual: of the maximal runs of
fault-active samples, the last one that begins at or before the error's time, else the first
one that begins before the error's gesture ends; with none (an error no injected fault
preceded, e.g. JIGSAWS) `unsafe` starts at the error's time. So `unsafe` never starts before a
fault or the error. The consequence model (scenarios/consequence.py) records both; a reader of
a log that lacks `unsafe` derives it here from `erroneous`, `error_onset` and the faults.
"""

from __future__ import annotations

import numpy as np

from twin.types import true_runs


def fault_active_from(fault: np.ndarray | None, n: int) -> np.ndarray:
    """`fault_active` from the per-sample fault ids ("" = none); all False without faults."""
    if fault is None:
        return np.zeros(n, dtype=bool)
    return np.asarray(fault).astype(str) != ""


def causal_onset(t: np.ndarray, active: np.ndarray, error_time: float, seg: slice) -> int | None:
    """Index where the fault that leads to an error (at `error_time`, in gesture samples `seg`)
    began: the last fault run beginning at or before the error, else the first one beginning
    before the gesture ends; None when no fault run qualifies."""
    starts = [a for a, _ in true_runs(active)]
    before = [a for a in starts if t[a] <= error_time]
    if before:
        return before[-1]
    inside = [a for a in starts if a < seg.stop]
    return inside[0] if inside else None


def unsafe_labels(
    t: np.ndarray, active: np.ndarray, erroneous: np.ndarray, error_onset: np.ndarray | None
) -> tuple[np.ndarray, list[float | None]]:
    """`unsafe` per sample and, per erroneous gesture, its causal fault onset (s, or None).

    For each maximal run of erroneous samples (its error time: the first finite error_onset,
    else the run's start) unsafe spans from the causal fault onset (`causal_onset`), else from
    the error's time, to the run's end."""
    t = np.asarray(t, dtype=float)
    onset = np.full(len(t), np.nan) if error_onset is None else np.asarray(error_onset, float)
    unsafe = np.zeros(len(t), dtype=bool)
    onsets: list[float | None] = []
    for a, b in true_runs(erroneous):
        finite = onset[a:b][np.isfinite(onset[a:b])]
        err_t = float(finite[0]) if len(finite) else float(t[a])
        k = causal_onset(t, np.asarray(active, bool), err_t, slice(a, b))
        start = k if k is not None else int(np.searchsorted(t, err_t, side="left"))
        unsafe[min(max(start, 0), b - 1) : b] = True
        onsets.append(None if k is None else float(t[k]))
    return unsafe, onsets
