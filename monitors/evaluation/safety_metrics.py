"""The safety view of a monitor's alarms, and the method-comparable per-trial numbers.

Pure functions on per-run arrays (`RunView`: timestamps, the alarm flag, the truth labels).
A run is *erroneous* when some sample is erroneous, *benign* when a fault was injected but no
error followed, *fault-free* otherwise. Definitions (docs/alarms.md):

- fault onset of a faulty run: its first fault-active sample; the *causal* onset of an
  erroneous run: its first `unsafe` sample (the onset of the fault that led to the error).
- an alarm is a rising edge of the alarm flag (a flag on at the first sample is one) and
  lasts while the flag is on, or, when the caller passes `spans` (the fusion's alarm events,
  each with its source), those events: then an open learned alarm does not hide a later
  envelope event, each is an alarm of its own.
- detected: an alarm raised at or after the first fault onset that overlaps the unsafe span
  (causal onset .. end of the error's gesture); an alarm raised before the first fault never
  counts, even if still on. `detected_by` names the sources of the alarms that detect it, and
  `only_envelope` / `only_learned` count the erroneous runs that one source alone detected.
  lead = error time - its start (positive = before the error manifests); latency = its
  start - causal onset (negative when an earlier fault of the same run raised it).
  early = detected with lead > 0.
- alarms before the fault onset are false alarms: `alarms_before_fault_rate` is the share of
  faulty runs (erroneous or benign) with an alarm before the fault onset.
- `false_alarms_per_min`: alarms on fault-free runs / their minutes (N x median step each),
  with the exact one-sided 95 % Poisson upper bound chi2.ppf(0.95, 2k + 2) / 2 / minutes.
- `benign_fault_alarm_rate`: share of benign runs with an alarm at or after the fault onset
  (the monitor saw a real fault that did no harm): neither a hit nor a false alarm.
- `f1_weighted_trial`: per run, the support-weighted mean of the F1 of both classes of the
  per-sample `erroneous` label against the alarm flag, averaged over runs; `auc_trial_mean`:
  per run with both classes, the ROC AUC of the score against `erroneous`, averaged (as the
  method's authors computed them in their released evaluation code).
Undefined numbers (no run of the kind) are None, never NaN.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from monitors.alarms.fusion import SOURCES
from monitors.evaluation.metrics import reaction_times, roc_auc

SAFETY_KEYS = (
    "run_detection_rate",
    "early_rate",
    "lead_ms_median",
    "latency_ms_median",
    "false_alarms_per_min",
    "false_alarms_per_min_ub95",
    "alarms_before_fault_rate",
    "benign_fault_alarm_rate",
    "only_envelope",
    "only_learned",
    "f1_weighted_trial",
    "auc_trial_mean",
)


@dataclass(frozen=True)
class RunView:
    """One run as the safety metrics see it; every array has one row per sample of `t`."""

    t: np.ndarray
    alarm: np.ndarray
    erroneous: np.ndarray
    fault_active: np.ndarray
    unsafe: np.ndarray
    error_onset: np.ndarray | None = None
    score: np.ndarray | None = None
    gesture: np.ndarray | None = None
    spans: np.ndarray | None = None  # alarm events [k, 3]: start, end excl., source index

    @property
    def kind(self) -> str:
        if np.any(self.erroneous):
            return "erroneous"
        return "benign" if np.any(self.fault_active) else "fault-free"

    @property
    def minutes(self) -> float:
        t = np.asarray(self.t, float)
        return len(t) * float(np.median(np.diff(t))) / 60.0 if len(t) > 1 else 0.0


@dataclass(frozen=True)
class RunResult:
    """What happened in one run (times in s, None where undefined)."""

    kind: str
    fault_onset: float | None
    causal_onset: float | None
    error_time: float | None
    first_alarm: float | None  # first rising edge in the unsafe span
    alarms: int  # alarm events in the run
    alarms_before_fault: int
    alarm_after_fault: bool  # some rising edge at or after the fault onset
    detected_by: frozenset[str] = frozenset()  # sources of the detecting alarms

    @property
    def detected(self) -> bool:
        return self.first_alarm is not None

    @property
    def lead(self) -> float | None:
        return None if self.first_alarm is None else self.error_time - self.first_alarm

    @property
    def latency(self) -> float | None:
        return None if self.first_alarm is None else self.first_alarm - self.causal_onset


def rising_edges(flag: np.ndarray) -> np.ndarray:
    """Indices where a flag turns on (index 0 when it starts on)."""
    a = np.asarray(flag, bool)
    return np.flatnonzero(a & ~np.concatenate([[False], a[:-1]]))


def _intervals(flag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends exclusive) of the alarm-on intervals."""
    d = np.diff(np.concatenate([[0], np.asarray(flag, dtype=np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _first_time(t: np.ndarray, flag: np.ndarray) -> float | None:
    idx = np.flatnonzero(flag)
    return float(t[idx[0]]) if len(idx) else None


def _error_time(run: RunView) -> float | None:
    err = np.asarray(run.erroneous, bool)
    if not err.any():
        return None
    if run.error_onset is not None:
        onset = np.asarray(run.error_onset, float)[err]
        finite = onset[np.isfinite(onset)]
        if len(finite):
            return float(finite[0])
    return _first_time(run.t, err)


def _alarm_spans(run: RunView) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(starts, ends exclusive, source names) of the run's alarms: its events, else the
    flag's on-intervals (source unknown: "")."""
    if run.spans is None:
        starts, ends = _intervals(run.alarm)
        return starts, ends, [""] * len(starts)
    sp = np.asarray(run.spans, dtype=np.int64).reshape(-1, 3)
    return sp[:, 0], sp[:, 1], [SOURCES[k] for k in sp[:, 2]]


def run_result(run: RunView) -> RunResult:
    """Detection, lead, latency and the false alarms of one run."""
    t = np.asarray(run.t, float)
    edges = t[rising_edges(run.alarm)]
    starts, ends, sources = _alarm_spans(run)
    events = edges if run.spans is None else t[starts]
    onset = _first_time(t, np.asarray(run.fault_active, bool))
    unsafe = np.flatnonzero(np.asarray(run.unsafe, bool))
    causal = float(t[unsafe[0]]) if len(unsafe) else None
    before_ref = onset if onset is not None else causal
    first, by = None, frozenset()
    if len(unsafe) and run.kind == "erroneous":
        # alarms raised at or after the first fault onset that overlap the unsafe span
        ok = (t[starts] >= before_ref) & (starts <= unsafe[-1]) & (ends > unsafe[0])
        if ok.any():
            first = float(np.min(t[starts[ok]]))
            by = frozenset(sources[i] for i in np.flatnonzero(ok))
    before = 0 if before_ref is None else int(np.sum(events < before_ref))
    after = onset is not None and bool(np.any(events >= onset))
    return RunResult(run.kind, onset, causal, _error_time(run), first, len(events), before,
                     after, by)  # fmt: skip


def _rate(num: int, den: int) -> float | None:
    return num / den if den else None


def _median_ms(x: list[float]) -> float | None:
    return float(np.median(x) * 1e3) if x else None


def poisson_upper(k: int, exposure: float, level: float = 0.95) -> float | None:
    """Exact one-sided upper confidence bound of a Poisson rate: k events over `exposure`."""
    if exposure <= 0:
        return None
    return float(chi2.ppf(level, 2 * k + 2) / 2.0 / exposure)


def weighted_f1(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Support-weighted mean of the F1 of class False and class True (a class with no
    predictions and no truth has F1 0 but weight 0)."""
    y, p = np.asarray(y_true, bool), np.asarray(y_pred, bool)
    total = 0.0
    for cls in (False, True):
        yt, pt = y == cls, p == cls
        tp, fp, fn = np.sum(yt & pt), np.sum(~yt & pt), np.sum(yt & ~pt)
        den = 2 * tp + fp + fn
        total += yt.sum() * (2 * tp / den if den else 0.0)
    return float(total / len(y)) if len(y) else math.nan


def trial_means(runs: Sequence[RunView]) -> tuple[float | None, float | None]:
    """(f1_weighted_trial, auc_trial_mean): per-run numbers averaged over runs."""
    f1 = [weighted_f1(r.erroneous, r.alarm) for r in runs if len(r.t)]
    aucs = []
    for r in runs:
        if r.score is None:
            continue
        a = roc_auc(np.asarray(r.erroneous, bool), np.asarray(r.score, float))
        if math.isfinite(a):
            aucs.append(a)
    return (float(np.mean(f1)) if f1 else None), (float(np.mean(aucs)) if aucs else None)


def safety_summary(runs: Sequence[RunView]) -> dict[str, float | None]:
    """The results.json block of one setup: exactly SAFETY_KEYS, None where undefined."""
    res = [run_result(r) for r in runs]
    err = [x for x in res if x.kind == "erroneous"]
    benign = [x for x in res if x.kind == "benign"]
    faulty = [x for x in res if x.fault_onset is not None]
    free = [(x, r) for x, r in zip(res, runs, strict=True) if x.kind == "fault-free"]
    hits = [x for x in err if x.detected]
    k = sum(x.alarms for x, _ in free)
    minutes = sum(r.minutes for _, r in free)
    f1, auc = trial_means(runs)
    known = all("" not in x.detected_by for x in hits)  # sources known (events given)
    out = {
        "run_detection_rate": _rate(len(hits), len(err)),
        "early_rate": _rate(sum(x.lead > 0 for x in hits), len(err)),
        "lead_ms_median": _median_ms([x.lead for x in hits]),
        "latency_ms_median": _median_ms([x.latency for x in hits]),
        "false_alarms_per_min": k / minutes if minutes > 0 else None,
        "false_alarms_per_min_ub95": poisson_upper(k, minutes),
        "alarms_before_fault_rate": _rate(
            sum(x.alarms_before_fault > 0 for x in faulty), len(faulty)
        ),
        "benign_fault_alarm_rate": _rate(sum(x.alarm_after_fault for x in benign), len(benign)),
        "only_envelope": _only(hits, "envelope") if err and known else None,
        "only_learned": _only(hits, "learned") if err and known else None,
        "f1_weighted_trial": f1,
        "auc_trial_mean": auc,
    }
    return {key: _clean(v) for key, v in out.items()}


def _only(hits: Sequence[RunResult], source: str) -> int:
    """How many detected runs one source alone detected."""
    return sum(x.detected_by == {source} for x in hits)


def _clean(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# ---------------------------------------------------------------- the method's view


def early_pct_all_gestures(runs: Sequence[RunView]) -> float | None:
    """The method's % early: erroneous gestures with an alarm inside them before the error
    time (reaction > 0, fault-free prefix included as in the method) / ALL erroneous
    gestures, detected or not."""
    r = np.concatenate(
        [np.array([])]
        + [
            reaction_times(x.t, x.erroneous, x.alarm, x.error_onset, x.gesture)
            for x in runs
            if np.any(x.erroneous)
        ]
    )
    return float(100.0 * np.sum(np.nan_to_num(r, nan=-1.0) > 0) / len(r)) if len(r) else None


def causal_bound(runs: Sequence[RunView]) -> dict[str, float | int | None]:
    """What a causal monitor can reach on the method's `erroneous` labels.

    Before a faulty run's first fault its samples are those of its fault-free demonstration,
    so a causal monitor that alarms there alarms on the fault-free run too. Counting only
    erroneous samples at or after the first fault onset (with no fault: the first unsafe
    sample), its per-sample TPR is at most b = reachable / erroneous and its F1 at most
    2b / (1 + b) (even with PPV = 1): it can exceed this bound only by alarming on fault-free
    prefixes. `tpr_unsafe` is the stricter share of erroneous samples that are `unsafe`
    (from the causal fault); `f1_weighted_trial_oracle` is the trial-averaged weighted F1 of
    the best causal monitor (alarm exactly on the reachable erroneous samples)."""
    n_err = n_ok = n_unsafe = 0
    oracle = []
    for r in runs:
        err = np.asarray(r.erroneous, bool)
        seen = np.maximum.accumulate(np.asarray(r.fault_active, bool) | np.asarray(r.unsafe, bool))
        n_err += int(err.sum())
        n_ok += int(np.sum(err & seen))
        n_unsafe += int(np.sum(err & np.asarray(r.unsafe, bool)))
        if len(r.t):
            oracle.append(weighted_f1(err, err & seen))
    b = n_ok / n_err if n_err else None
    return {
        "tpr_bound": b,
        "f1_bound": None if b is None else 2 * b / (1 + b),
        "tpr_unsafe": n_unsafe / n_err if n_err else None,
        "f1_weighted_trial_oracle": float(np.mean(oracle)) if oracle else None,
        "erroneous_samples": n_err,
        "reachable_samples": n_ok,
    }
