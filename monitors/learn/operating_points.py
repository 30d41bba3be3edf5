"""Operating points: the alarm levels of each setup, chosen on validation recordings.

`fit_setup_policies` (the default, `threshold_mode` "policy") fits an `AlarmPolicy` per setup
on the fault-free validation recordings: per-gesture levels for the false-alarm budget, the
hybrid's split with the envelope (its events spend the budget first; docs/alarms.md), and the
learned part allowed to alarm only in the gestures where it learned what an error looks like
(`learned_gestures`: an error of that gesture in training, or on validation a score that
separates the gesture's unsafe samples from its fault-free ones). `choose_setup_thresholds`
gives the older per-tick thresholds (f1 / tpr / segment) that JIGSAWS keeps, with no
fault-free trial to budget on.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from monitors.alarms.fusion import USES_ENVELOPE, USES_LEARNED, Fusion, choose_thresholds
from monitors.alarms.policy import AlarmPolicy
from monitors.evaluation.metrics import roc_auc
from monitors.learn.recording import Recording, full_recording
from monitors.trace import TRUTH, detector_key, gesture_source

if TYPE_CHECKING:
    from monitors.learn.train import MonitorBundle, TrainConfig

THRESHOLD_MODES = ("f1", "tpr", "segment")  # the per-tick thresholds (not the policy)
SEPARATES_AUC = 0.75  # within-gesture AUC on validation that lets an unseen gesture alarm


def fault_free(recs: Sequence[Recording]) -> list[Recording]:
    """The recordings with no injected fault and no erroneous sample."""
    return [r for r in recs if not (r.faulty or r.fault_active.any() or r.erroneous.any())]


def fit_setup_policies(
    bundle: MonitorBundle,
    val: Sequence[Recording],
    cfg: TrainConfig,
    erred: set[str] | None = None,
) -> dict[str, AlarmPolicy]:
    """Per setup an AlarmPolicy fitted on the fault-free validation recordings (docs/alarms.md):
    per-gesture levels for `cfg.fa_per_min`, the hybrid's split with the envelope (its events
    spend the budget first); the non-context baseline keeps one pooled level. `erred`: the
    gestures with an error in training (None: every gesture may raise a learned alarm)."""
    clean = fault_free(val)
    if not clean:
        msg = "no fault-free validation recordings: alarm levels fitted on all of them"
        warnings.warn(msg, stacklevel=4)  # (the caller of train())
        clean = list(val)
    traces = [bundle.trace(full_recording(rec)) for rec in clean]  # one per recording
    # (without fault-free recordings there is no fault-free score to tell an unseen
    # gesture's errors from: only the gestures that erred in training)
    rescue = bool(fault_free(val))
    allowed = None if erred is None else set(erred)
    if erred is not None and rescue:
        allowed = learned_gestures(bundle, val, traces, erred)
    out: dict[str, AlarmPolicy] = {}
    for setup in bundle.setups:
        learned = setup in USES_LEARNED and detector_key(setup) in traces[0].p
        ts, gs, ss, es, ids = [], [], [], [], []
        for i, tr in enumerate(traces):
            src = gesture_source(setup)
            ts.append(tr.t)
            gs.append(tr.gestures(src))
            ids.append(np.full(len(tr.t), i))
            ss.append(tr.p[detector_key(setup)] if learned else np.zeros(len(tr.t)))
            env = tr.envelope.get(src) if setup in USES_ENVELOPE else None
            es.append(env.any if env is not None else np.zeros(len(tr.t), dtype=bool))
        pol = AlarmPolicy(cfg.fa_per_min, cfg.off_ratio, cfg.min_alarm_s)
        pol.fit(
            np.concatenate(ss) if learned else None,
            np.concatenate(gs),
            np.concatenate(ts),
            np.concatenate(ids),
            np.concatenate(es) if setup in USES_ENVELOPE else None,
            None if setup == "non-context" else allowed,  # (one detector for all gestures)
        )
        if setup == "non-context":  # one detector for all gestures: one level for all
            pol.thresholds_ = {k: v for k, v in pol.thresholds_.items() if k == "*"}
        out[setup] = pol
    return out


def learned_gestures(
    bundle: MonitorBundle, val: Sequence[Recording], clean_traces: Sequence, erred: set[str]
) -> set[str]:
    """The gestures whose learned score may raise an alarm: those with an error in training,
    and those without one where, on validation, the detector's score of the gesture's unsafe
    samples exceeds that of its fault-free samples (within-gesture AUC >= SEPARATES_AUC). A
    detector that never saw an error of a gesture otherwise only extrapolates there."""
    unseen = {
        str(g)
        for r in val
        if r.unsafe.any()
        for g in np.unique(r.gesture[r.unsafe])
        if g and str(g) not in erred
    }
    allowed = set(erred)
    if not unseen or bundle.detectors is None:
        return allowed
    key = detector_key("learned")
    neg = {g: [tr.p[key][tr.gestures(TRUTH) == g] for tr in clean_traces] for g in unseen}
    pos: dict[str, list[np.ndarray]] = {g: [] for g in unseen}
    for rec in val:
        if not any(np.any(rec.unsafe & (rec.gesture == g)) for g in unseen):
            continue
        rec = full_recording(rec)
        tr = bundle.trace(rec, ("learned",))
        for g in unseen:
            pos[g].append(tr.p[key][rec.unsafe & (rec.gesture == g)])
    for g in unseen:
        p, n = np.concatenate(pos[g]), np.concatenate(neg[g] or [np.zeros(0)])
        if len(p) and len(n):
            y = np.concatenate([np.ones(len(p), bool), np.zeros(len(n), bool)])
            if roc_auc(y, np.concatenate([p, n])) >= SEPARATES_AUC:
                allowed.add(g)
    return allowed


def choose_setup_thresholds(
    bundle: MonitorBundle, val: Sequence[Recording], mode: str = "f1"
) -> dict[str, dict[str, float]]:
    """Per-setup, per-gesture thresholds on p_unsafe that maximise F1 on `val` (at ticks).

    The non-context baseline gets one threshold for all gestures (key "*"), as it has one
    detector for all gestures."""
    if mode not in THRESHOLD_MODES:
        raise ValueError(f"unknown threshold mode {mode!r} (f1, tpr or segment)")
    out: dict[str, dict[str, float]] = {}
    if bundle.detectors is None:
        return out
    # the hybrid's learned thresholds are the learned setup's: chosen when either is served
    served = set(bundle.setups) | ({"learned"} if "hybrid" in bundle.setups else set())
    setups = [s for s in ("learned", "non-context", "perfect-boundaries") if s in served]
    debounce = Fusion().learned_debounce
    cols: dict[str, tuple[list, list, list]] = {s: ([], [], []) for s in setups}
    for rec in val:  # one recording at a time, whole, one computation each
        rec = full_recording(rec)
        tr = bundle.trace(rec, setups)
        for setup in setups:
            tick = tr.tick
            p, y = tr.p[detector_key(setup)][tick], rec.erroneous[tick]
            g = tr.gestures(gesture_source(setup))[tick]
            g = np.full(len(g), "*") if setup == "non-context" else g
            if mode == "segment":
                p, y, g = segment_scores(p, y, g, *debounce)
            for col, v in zip(cols[setup], (p, y, g), strict=True):
                col.append(v)
    for setup in setups:
        ps, ys, gs = cols[setup]
        by = "tpr" if mode == "tpr" else "f1"
        out[setup] = choose_thresholds(
            np.concatenate(ps), np.concatenate(ys), np.concatenate(gs), by
        )
    if "learned" in out:
        out["hybrid"] = out["learned"]
    return out


def segment_scores(p: np.ndarray, y: np.ndarray, g: np.ndarray, k: int, n: int):
    """One (score, erroneous, gesture) per run of constant (gesture, erroneous) ticks.

    The score is the highest threshold at which the k-of-n debounced alarm would still fire
    inside the run (the best window's k-th largest p), so choosing a threshold on these
    scores maximises the F1 over gesture segments: a fault-free segment that alarms is a
    false positive, which per-tick F1 hardly notices.
    """
    scores, labels, gestures = [], [], []
    start = 0
    for i in range(1, len(p) + 1):
        if i < len(p) and y[i] == y[start] and g[i] == g[start]:
            continue
        best = 0.0
        for j in range(start, i):
            window = np.sort(p[max(0, j - n + 1) : j + 1])[::-1]
            if len(window) >= k:
                best = max(best, float(window[k - 1]))
        scores.append(best)
        labels.append(bool(y[start]))
        gestures.append(g[start])
        start = i
    return np.array(scores), np.array(labels, dtype=bool), np.array(gestures)
