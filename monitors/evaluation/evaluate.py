"""The evaluation protocol: train per fold, run every setup on the held-out fold, score it.

`run_protocol(recs, split, cfg)` does, for each fold of `monitors.learn.splits.folds`: a validation
split of the training part (`validation_split`: early stopping and alarm thresholds never see
the held-out fold), `monitors.learn.train.train`, then one `bundle.trace` per held-out recording
(every stage computed once) fused per setup (`monitors.trace.fuse`). `evaluate_bundle` does
the same for one fixed, already trained model. `summarize` turns the pooled per-sample
outputs into the numbers of results.json with `monitors.evaluation.metrics`; `aggregate` averages
several seeds (mean and std). `report_markdown` writes report.md; the plots are drawn by
the CLI (monitors never imports viz) from
`plot_data`.

Definitions used here (report.md repeats them):
- per-sample detection: every input sample with a gesture label of every held-out recording
  is one case (unlabelled frames carry no error label either), truth = its `erroneous`
  flag, decision = the fused alarm flag; TPR/TNR/PPV/NPV/F1 are micro averages (pooled
  counts). The method labels the whole gesture in which an error manifests as
  erroneous, so the part of it before the fault began counts as a false negative for every
  causal monitor.
- erroneous-gesture (segment) detection: a segment is a maximal run of samples with one true
  gesture and one erroneous flag; it is predicted positive when an alarm fires anywhere
  inside it. TPR = detected erroneous segments / erroneous segments, TNR = normal segments
  without an alarm / normal segments, PPV and F1 from the same counts.
- score for the ROC AUC: p_unsafe for `learned` and `non-context`; for `envelope` the rule
  margin (max over rules and arms of the exceedance beyond the bound, relative to the
  bound's range: > 0 means violated); for `hybrid` and `perfect-boundaries`
  max(p_unsafe, 1 if an envelope rule is violated at that sample else 0).
- gesture-identity baseline: each sample scored with its gesture's share of erroneous samples
  in the fold's training part (no kinematics) — with the true gesture, and with the gesture
  each setup acted on.
- false alarms per minute: alarm events on held-out recordings with no injected fault and no
  erroneous sample (`fa_recordings` counts them); `false_alarms_per_min_no_error` pools every
  recording without erroneous samples (faulty runs whose fault caused no error included).
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from monitors.alarms.fusion import SETUP_TITLES, SETUPS, SOURCES
from monitors.envelope.envelope import EnvelopeResult
from monitors.evaluation import metrics as M
from monitors.evaluation import safety_report as SR
from monitors.evaluation.report import aggregate, report_markdown  # noqa: F401 - names the CLI uses
from monitors.learn.recording import (  # noqa: F401 - DataError, decimate, load_recordings: the CLI's
    DataError,
    Recording,
    add_sizes,
    decimate,
    full_recording,
    iter_progress,
    label_sizes,
    load_recordings,
)
from monitors.learn.splits import folds, validation_split
from monitors.learn.train import MonitorBundle, TrainConfig, train
from monitors.trace import Trace, fuse, gesture_source
from twin.types import gesture_key

SETUP_KEYS = (
    "auc",
    "f1",
    "tpr",
    "tnr",
    "ppv",
    "npv",
    "reaction_ms_mean",
    "reaction_ms_median",
    "early_pct",
    "false_alarms_per_min",
    "compute_ms_per_sample",
)
GESTURE_KEYS = ("accuracy", "edit", "f1@10", "f1@25", "f1@50", "jitter_ms_mean")
SCORE_FLOOR = -1e6  # rule margin where no rule has a value (keeps scores finite)


# ---------------------------------------------------------------- outputs


@dataclass
class Truth:
    """What a held-out recording really did (per input sample)."""

    name: str
    fold: str
    t: np.ndarray
    gesture: np.ndarray
    erroneous: np.ndarray
    error_onset: np.ndarray
    faulty: bool
    estimated: np.ndarray  # gestures with the Markov prior (if the model has one)
    estimated_raw: np.ndarray  # gestures without the prior
    identity: np.ndarray  # gesture-identity baseline score with the true gesture
    fault_active: np.ndarray | None = None  # the causal truth (docs/alarms.md)
    unsafe: np.ndarray | None = None


@dataclass
class Output:
    """One setup's output on one held-out recording (per input sample)."""

    gesture: np.ndarray  # the gesture the setup acted on
    p_unsafe: np.ndarray
    score: np.ndarray  # the ROC score (see the module docstring)
    alarm: np.ndarray
    identity: np.ndarray  # identity baseline with the acted-on gesture
    compute_s: float
    spans: np.ndarray | None = None  # alarm events [k, 3]: start, end (exclusive), source code


@dataclass
class FoldInfo:
    name: str
    train: list[str]
    val: list[str]
    test: list[str]
    train_s: float
    timings: dict[str, float]
    thresholds: dict[str, dict[str, float]]
    anomaly_rate: dict[str, float]
    train_sizes: dict[str, dict[str, int]]  # gesture -> {"samples", "erroneous", "segments"}


@dataclass
class Evaluation:
    """One seed's protocol: per held-out recording its truth and every setup's output."""

    seed: int
    setups: tuple[str, ...]
    truths: list[Truth] = field(default_factory=list)
    outputs: dict[str, list[Output]] = field(default_factory=dict)
    folds: list[FoldInfo] = field(default_factory=list)
    model: dict[str, Any] = field(default_factory=dict)
    tests: dict[str, Evaluation] = field(default_factory=dict)  # separate test sets


def anomaly_rates(recs: Sequence[Recording]) -> dict[str, float]:
    """Share of erroneous samples per gesture over recordings (the identity baseline)."""
    sizes = add_sizes([r.label_sizes() for r in recs])
    return {g: sizes[g]["erroneous"] / sizes[g]["samples"] for g in sorted(sizes)}


def gesture_sizes(recs: Sequence[Recording] | Sequence[Truth]) -> dict[str, dict[str, int]]:
    """Per gesture: samples, erroneous samples, gesture segments and erroneous segments (of
    recordings or held-out truths: anything with `gesture` and `erroneous`)."""
    return add_sizes(
        [r.label_sizes() if isinstance(r, Recording) else label_sizes(r.gesture, r.erroneous)
         for r in recs]
    )  # fmt: skip


def _identity(gesture: np.ndarray, rates: dict[str, float]) -> np.ndarray:
    """Per sample the gesture's anomaly rate (0 for a gesture without one)."""
    names, inverse = np.unique(np.asarray(gesture), return_inverse=True)
    values = np.array([rates.get(str(g), 0.0) for g in names], dtype=float)
    return values[inverse.reshape(-1)] if len(names) else np.zeros(len(gesture))


def envelope_margin(res: EnvelopeResult) -> np.ndarray:
    """Per sample: max over rules of (value beyond the bound) / (the bound's range); > 0 =
    violated. Where no rule has a value the score is SCORE_FLOOR."""
    v, lo, hi = res.values, res.lower, res.upper
    width = hi - lo
    ref = np.where(np.isfinite(hi), np.abs(hi), np.abs(lo))
    scale = np.where(np.isfinite(width) & (width > 0), width, np.maximum(ref, 1e-9))
    with np.errstate(invalid="ignore"):
        m = np.fmax((v - hi) / scale, (lo - v) / scale)
    m = np.where(np.isfinite(m), m, SCORE_FLOOR)
    return np.clip(m.max(axis=1), SCORE_FLOOR, -SCORE_FLOOR) if m.shape[1] else np.zeros(len(v))


def _score(setup: str, run, tr: Trace) -> np.ndarray:
    """The ROC score of a setup's run (see the module docstring)."""
    if setup == "envelope":
        res = tr.envelope.get(gesture_source(setup))
        return envelope_margin(res) if res is not None else np.zeros(len(tr.t))
    if setup in ("hybrid", "perfect-boundaries"):
        return np.maximum(run.p_unsafe, run.envelope.astype(float))
    return run.p_unsafe


def evaluate_fold(
    bundle: MonitorBundle,
    test: Sequence[Recording],
    setups: Sequence[str],
    rates: dict[str, float],
    fold: str,
    ev: Evaluation,
    progress: bool = False,
) -> None:
    """Every setup of a trained bundle on the held-out recordings, appended to `ev`: one
    trace per recording, fused once per setup."""
    for rec in iter_progress(test, f"{fold}: held-out", progress):
        rec = full_recording(rec)  # a ticks-only recording is read from its log again
        tr = bundle.trace(rec, setups)
        shared: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # id(gestures) -> identity
        for setup in setups:
            run = fuse(tr, setup, fusion=bundle.fusion(setup))
            # setups acting on the same gestures share the array and its identity scores
            if id(run.gesture) not in shared:
                shared[id(run.gesture)] = (run.gesture, _identity(run.gesture, rates))
            gesture, identity = shared[id(run.gesture)]
            ev.outputs.setdefault(setup, []).append(
                Output(
                    gesture,
                    run.p_unsafe.astype(np.float32),
                    np.asarray(_score(setup, run, tr), dtype=float),
                    run.alarm.copy(),
                    identity,
                    run.compute_s,
                    event_spans(run.t, run.alarms),
                )
            )
        ev.truths.append(
            Truth(
                rec.name,
                fold,
                rec.t,
                rec.gesture,
                rec.erroneous,
                rec.error_onset,
                rec.faulty,
                tr.estimated,
                tr.estimated_raw,
                _identity(rec.gesture, rates),
                rec.fault_active,
                rec.unsafe,
            )
        )
        del rec, tr  # one whole recording in memory at a time


def event_spans(t: np.ndarray, events) -> np.ndarray:
    """[k, 3] int64 per alarm event: its first sample, the sample after its last (the end of
    the recording while still open) and its source's index in `SOURCES`; alarms of other
    sources (a live stream's "stream" alarms) are left out."""
    events = [a for a in events if a.source in SOURCES]
    out = np.zeros((len(events), 3), dtype=np.int64)
    for i, a in enumerate(events):
        start = int(np.searchsorted(t, a.start))
        end = len(t) if a.end is None else int(np.searchsorted(t, a.end))
        out[i] = (start, max(end, start + 1), SOURCES.index(a.source))
    return out[out[:, 0] < len(t)]


def run_protocol(
    recs: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    setups: Sequence[str] = SETUPS,
    k: int = 5,
    max_folds: int | None = None,
    progress: bool = False,
    cluster: Any = None,
    tests: dict[str, Sequence[Recording]] | None = None,
) -> Evaluation:
    """Cross-validation: train on each fold's training part, evaluate on its held-out part.
    With `cluster` (twin.cluster) each fold is a task (`monitors.evaluation.evaluate_tasks`);
    `tests`
    (name -> recordings) are separate test sets scored by the first fold's model (local runs
    only)."""
    if cluster is not None:
        from monitors.evaluation.evaluate_tasks import run_protocols  # it imports this module

        return run_protocols(recs, split, cfg, [cfg.seed], setups, k, max_folds, progress,
                             cluster)[cfg.seed]  # fmt: skip
    ev = Evaluation(cfg.seed, tuple(setups))
    all_folds = list(folds(recs, split, k))
    if max_folds:
        all_folds = all_folds[:max_folds]
    for name, train_part, test in iter_progress(
        all_folds, f"folds (seed {cfg.seed})", progress, "fold"
    ):
        bundle = evaluate_one_fold(ev, name, train_part, test, split, cfg, progress)
        if len(ev.folds) == 1:
            evaluate_tests(bundle, tests or {}, ev, progress, anomaly_rates(train_part))
    return ev


def evaluate_one_fold(
    ev: Evaluation,
    name: str,
    train_part: Sequence[Recording],
    test: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    progress: bool = False,
) -> MonitorBundle:
    """One fold into `ev`: validation split, training, the fold's record, held-out evaluation
    (the local loop runs this; the cluster runs `train_fold` and `evaluate_fold` as separate
    tasks); returns the fold's bundle."""
    bundle, info = train_fold(name, train_part, test, split, cfg, ev.setups)
    ev.folds.append(info)
    evaluate_fold(bundle, test, ev.setups, info.anomaly_rate, name, ev, progress)
    return bundle


def train_fold(
    name: str,
    train_part: Sequence[Recording],
    test: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    setups: Sequence[str] = SETUPS,
) -> tuple[MonitorBundle, FoldInfo]:
    """A fold's training (validation split, `train` for `setups`) and its record."""
    fit, val = validation_split(train_part, split)
    if not any(r.erroneous.any() for r in train_part):
        # gestures only (no error labels): no detector, so no thresholds to choose; the
        # classifier keeps its own early-stopping split inside `fit`
        fit, val = list(train_part), []
    t0 = time.perf_counter()
    setup = "hybrid" if "hybrid" in setups else setups[0]
    bundle = train(fit, val, dataclasses.replace(cfg, progress=False), setup, setups)
    train_s = time.perf_counter() - t0
    info = FoldInfo(
        name,
        [r.name for r in fit],
        [r.name for r in val],
        [r.name for r in test],
        train_s,
        dict(bundle.info.get("timings", {})),
        _levels(bundle),
        anomaly_rates(train_part),
        gesture_sizes(train_part),
    )
    return bundle, info


def _levels(bundle: MonitorBundle) -> dict[str, dict[str, float | None]]:
    """The alarm levels per setup: the policies' (null = never on the score), else thresholds."""
    if not bundle.policies:
        return bundle.thresholds
    return {s: p.to_dict()["thresholds"] for s, p in bundle.policies.items()}


def evaluate_tests(
    bundle: MonitorBundle,
    tests: dict[str, Sequence[Recording]],
    ev: Evaluation,
    progress: bool = False,
    rates: dict[str, float] | None = None,
) -> None:
    """Score a trained model on separate test sets (e.g. another campaign) into `ev.tests`."""
    for name, recs in tests.items():
        tev = ev.tests[name] = Evaluation(ev.seed, ev.setups)
        r = rates or bundle.info.get("anomaly_rate") or anomaly_rates(recs)
        evaluate_fold(bundle, recs, ev.setups, r, name, tev, progress)


def evaluate_bundle(
    bundle: MonitorBundle,
    recs: Sequence[Recording],
    setups: Sequence[str] = SETUPS,
    progress: bool = False,
) -> Evaluation:
    """A fixed model on recordings it was not trained on (those in its training data are
    left out, by content fingerprint: `monitors.learn.model_fit.split_seen`; DataError if nothing
    is left). Setups the model was not trained for (e.g. the non-context baseline) are left
    out."""
    from monitors.learn.model_fit import split_seen

    if missing := [s for s in setups if s not in bundle.setups]:
        warnings.warn(f"the model was not trained for {', '.join(missing)}: left out", stacklevel=2)
    setups = tuple(s for s in setups if s in bundle.setups)
    if not setups:
        raise DataError(f"the model serves none of the setups asked for ({bundle.setups})")
    split = split_seen(bundle.info, recs)
    test, seen = split.test, bundle.info.get("train_names", [])
    if not test:
        raise DataError(f"every recording of DATA is in the model's training set ({split.reason})")
    train_cfg = bundle.info.get("train_config", {})
    ev = Evaluation(int(train_cfg.get("seed", 0)), tuple(setups))
    rates = bundle.info.get("anomaly_rate") or anomaly_rates(test)
    ev.model = {
        "left_out_as_trained_on": len(recs) - len(test),
        "left_out_reason": split.reason,
        "anomaly_rate_source": "model" if bundle.info.get("anomaly_rate") else "test data",
    }
    names = [r.name for r in test]
    ev.folds.append(
        FoldInfo("model", sorted(seen), [], names, 0.0, {}, bundle.thresholds, rates, {})
    )
    evaluate_fold(bundle, test, setups, rates, "model", ev, progress)
    return ev


# ---------------------------------------------------------------- metrics


def _segment_confusion(t: Truth, alarm: np.ndarray) -> M.Confusion:
    """Erroneous-gesture level: one case per (true gesture, erroneous) run."""
    key = np.char.add(t.gesture.astype(str), np.where(t.erroneous, "|e", "|n"))
    c = M.Confusion()
    for _, s, e in M.segments(key):
        if t.gesture[s] == "":
            continue
        y, p = bool(t.erroneous[s]), bool(alarm[s:e].any())
        c += M.Confusion(int(y and p), int(p and not y), int(not (y or p)), int(y and not p))
    return c


def _reactions(t: Truth, alarm: np.ndarray) -> np.ndarray:
    return M.reaction_times(t.t, t.erroneous, alarm, t.error_onset, t.gesture)


def _err_seg_gestures(t: Truth) -> list[str]:
    return [str(t.gesture[s]) for s, _ in M.erroneous_segments(t.erroneous, t.gesture)]


def setup_summary(ev: Evaluation, setup: str) -> dict[str, Any]:
    """The per-setup block of results.json (and extras) from the pooled held-out outputs."""
    outs, truths = ev.outputs[setup], ev.truths
    lab = [t.gesture != "" for t in truths]  # unlabelled frames have no error label either
    y = [t.erroneous[m] for t, m in zip(truths, lab, strict=True)]
    alarm = [o.alarm[m] for o, m in zip(outs, lab, strict=True)]
    score = [o.score[m] for o, m in zip(outs, lab, strict=True)]
    d = M.detection_summary(y, alarm, score)
    react = [_reactions(t, o.alarm) for t, o in zip(truths, outs, strict=True)]
    d |= M.timeliness_summary(react)
    labelled = [i for i, m in enumerate(lab) if m.any()]  # e.g. untranscribed JIGSAWS trials
    clean = [i for i in labelled if not truths[i].faulty and not truths[i].erroneous.any()]
    no_err = [i for i in labelled if not truths[i].erroneous.any()]
    d["false_alarms_per_min"] = M.false_alarms_per_minute(
        [truths[i].t for i in clean], [outs[i].alarm for i in clean]
    )
    d["fa_recordings"] = len(clean)
    d["false_alarms_per_min_no_error"] = M.false_alarms_per_minute(
        [truths[i].t for i in no_err], [outs[i].alarm for i in no_err]
    )
    n = sum(len(t.t) for t in truths)
    d["compute_ms_per_sample"] = M.ms_per_sample(sum(o.compute_s for o in outs), n)
    seg = M.Confusion()
    for t, o in zip(truths, outs, strict=True):
        seg += _segment_confusion(t, o.alarm)
    d |= {f"segment_{k}": v for k, v in seg.scores().items()}
    d["segment_counts"] = dataclasses.asdict(seg)
    d["identity_auc"] = M.roc_auc(y, [o.identity[m] for o, m in zip(outs, lab, strict=True)])
    g = [t.gesture[m] for t, m in zip(truths, lab, strict=True)]
    d["per_gesture_auc"] = M.auc_by_group(y, score, g)
    d["per_gesture"] = _per_gesture(truths, outs, react)
    d["safety"] = SR.setup_safety(truths, outs)  # the safety view (docs/alarms.md)
    d |= {k: d["safety"][k] for k in SR.SAFETY_KEYS}  # (FA/min: policy events now)
    return d


def _per_gesture(truths: list[Truth], outs: list[Output], react: list[np.ndarray]) -> dict:
    """Per true gesture: F1 (samples of that gesture), reaction times of its erroneous ones."""
    g = np.concatenate([t.gesture for t in truths])
    y = np.concatenate([t.erroneous for t in truths])
    a = np.concatenate([o.alarm for o in outs])
    rg = np.array(sum((_err_seg_gestures(t) for t in truths), []), dtype=str)
    r = np.concatenate([np.array([])] + react)
    out = {}
    for k in sorted({str(x) for x in np.unique(g) if x}, key=gesture_key):
        m = g == k
        c = M.confusion(y[m], a[m])
        rk = r[rg == k] if len(rg) else np.array([])
        found = rk[np.isfinite(rk)]
        out[k] = {
            "f1": c.f1,
            "tpr": c.tpr,
            "reaction_ms_mean": float(found.mean() * 1e3) if len(found) else float("nan"),
            "n_err_segments": int(len(rk)),
            "n_detected": int(len(found)),
        }
    return out


def gesture_block(ev: Evaluation) -> dict[str, Any]:
    """Gesture metrics with the prior (stable keys) and without it (`raw`), per gesture."""
    ts = [t.t for t in ev.truths]
    true = [t.gesture for t in ev.truths]
    with_prior = M.gesture_summary(ts, true, [t.estimated for t in ev.truths])
    raw = M.gesture_summary(ts, true, [t.estimated_raw for t in ev.truths])
    per_acc = M.per_gesture_accuracy(true, [t.estimated for t in ev.truths])
    per_acc_raw = M.per_gesture_accuracy(true, [t.estimated_raw for t in ev.truths])
    jit: dict[str, list[float]] = {}
    for t in ev.truths:
        j = M.jitter(t.t, t.gesture, t.estimated)
        for (g, _, _), v in zip(M.segments(t.gesture, ignore=("",)), j, strict=True):
            jit.setdefault(g, []).append(v)
    per = {
        g: {
            "accuracy": per_acc[g],
            "accuracy_raw": per_acc_raw.get(g, float("nan")),
            "jitter_ms_mean": _nanmean_ms(jit.get(g, [])),
        }
        for g in sorted(per_acc, key=gesture_key)
    }
    return with_prior | {"raw": raw, "per_gesture": per}


def _nanmean_ms(v: Sequence[float]) -> float:
    a = np.asarray(v, float)
    a = a[np.isfinite(a)]
    return float(a.mean() * 1e3) if len(a) else float("nan")


def heldout_sizes(ev: Evaluation) -> dict[str, dict[str, int]]:
    """Per gesture, over the held-out recordings: as `gesture_sizes`."""
    return gesture_sizes(ev.truths)


def summarize(ev: Evaluation) -> dict[str, Any]:
    """One seed's results: setups, gesture, baselines and the protocol facts."""
    lab = [t.gesture != "" for t in ev.truths]
    y = [t.erroneous[m] for t, m in zip(ev.truths, lab, strict=True)]
    ident = [t.identity[m] for t, m in zip(ev.truths, lab, strict=True)]
    train_sizes: dict[str, dict[str, int]] = {}
    for f in ev.folds:  # mean over folds of the training part (fit + validation)
        for g, d in f.train_sizes.items():
            acc = train_sizes.setdefault(g, dict.fromkeys(d, 0))
            for key, v in d.items():
                acc[key] += v / len(ev.folds)
    return {
        "setups": {s: setup_summary(ev, s) for s in ev.setups},
        "gesture": gesture_block(ev),
        "baselines": {"identity_auc_true_gesture": M.roc_auc(y, ident)},
        "sizes": {"train_mean_per_fold": train_sizes, "test": heldout_sizes(ev)},
        "folds": [
            {
                "name": f.name,
                "n_fit": len(f.train),
                "n_val": len(f.val),
                "n_test": len(f.test),
                "train_s": f.train_s,
                "timings": f.timings,
                "thresholds": f.thresholds,
            }
            for f in ev.folds
        ],
        "causal_bound": SR.bound(ev.truths),
        "test_sets": {
            name: {
                "setups": {s: setup_summary(tev, s) for s in tev.setups},
                "causal_bound": SR.bound(tev.truths),
                "n_test_recordings": len(tev.truths),
            }
            for name, tev in ev.tests.items()
        },
        "n_test_recordings": len(ev.truths),
        "n_test_samples": int(sum(len(t.t) for t in ev.truths)),
    }


# ---------------------------------------------------------------- plot data


def plot_data(ev: Evaluation) -> dict[str, Any]:
    """What the report's plots need from one seed's evaluation (arrays only)."""
    from monitors.evaluation.analysis import representative_trials

    names = [t.name for t in ev.truths]
    roc = {}
    for s in ev.setups:
        pairs = [(t.erroneous, o.score) for t, o in zip(ev.truths, ev.outputs[s], strict=True)]
        roc[SETUP_TITLES.get(s, s)] = representative_trials(pairs, names)
    react = {
        SETUP_TITLES.get(s, s): 1e3
        * np.concatenate(
            [np.array([])]
            + [_reactions(t, o.alarm) for t, o in zip(ev.truths, ev.outputs[s], strict=True)]
        )
        for s in ev.setups
    }
    return {"roc": roc, "reaction_ms": react, "timeline": _timeline(ev)}


def _timeline(ev: Evaluation) -> dict[str, Any] | None:
    """The held-out trial shown on the timeline: the first with an erroneous gesture."""
    setup = "hybrid" if "hybrid" in ev.setups else ev.setups[-1]
    for t, o in zip(ev.truths, ev.outputs[setup], strict=True):
        if t.erroneous.any():
            onsets = np.unique(t.error_onset[np.isfinite(t.error_onset)])
            if not len(onsets):  # JIGSAWS: the erroneous gestures' starts
                onsets = np.array([t.t[s] for s, _ in M.erroneous_segments(t.erroneous)])
            return {
                "t": t.t,
                "true": t.gesture,
                "est": o.gesture if setup != "perfect-boundaries" else t.estimated,
                "p_unsafe": o.p_unsafe,
                "alarm": o.alarm,
                "onsets": onsets,
                "erroneous": t.erroneous,
                "title": f"{t.name} ({t.fold}), setup {setup}",
            }
    return None
