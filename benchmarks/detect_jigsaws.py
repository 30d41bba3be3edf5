"""LOSO benchmark of the shared gesture-conditioned detector on a JIGSAWS task (perfect
boundaries: the true gesture drives the features and the model).

Per seed and outer fold (leave one super-trial out): the training part alone chooses the
model (inner leave-one-super-trial-out folds over its 4 super-trials, every candidate of the
grid scored by out-of-fold pooled AUC + mean within-gesture AUC); the chosen model's
out-of-fold predictions fit the per-gesture Platt calibration and the alarm threshold
(maximising `f1_weighted_trial` on the training trials); the model refitted on the whole
training part then scores the held-out fold once.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/detect_jigsaws.py \
        /work/shared/data/jigsaws/Needle_Passing --seeds 0,1,2 --json /tmp/detect/np.json

Never commit the data or arrays derived from it; the JSON holds only scores.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from monitors.detect.detector_inputs import feature_names, gesture_features
from monitors.detect.shared_detector import SharedDetector, identity_scores
from monitors.detect.shared_training import GRID as SHARED_GRID
from monitors.detect.shared_training import selection_score, within_auc
from monitors.evaluation.metrics import roc_auc
from monitors.evaluation.safety_metrics import weighted_f1
from twin.jigsaws.task import read_task

GRID = SHARED_GRID
DEFAULT_GRID = ",".join(SHARED_GRID)


@dataclass
class Trial:
    name: str
    supertrial: int
    x: np.ndarray  # [n, F] features at labelled ticks
    g: np.ndarray
    y: np.ndarray
    seg: np.ndarray  # segment index of each tick (for segment-level scores)


def f1_weighted_trial(y_true: Sequence[np.ndarray], y_pred: Sequence[np.ndarray]) -> float:
    """Mean over trials of the support-weighted F1 (the DSN 2020 authors' per-trial score)."""
    vals = [weighted_f1(y, p) for y, p in zip(y_true, y_pred, strict=True) if len(y)]
    return float(np.mean(vals)) if vals else float("nan")


def auc_trial_mean(y_true: Sequence[np.ndarray], score: Sequence[np.ndarray]) -> float:
    """Mean over trials with both classes of the per-trial ROC AUC."""
    pairs = zip(y_true, score, strict=True)
    vals = [roc_auc(np.asarray(y, bool), np.asarray(s, float)) for y, s in pairs]
    vals = [v for v in vals if np.isfinite(v)]
    return float(np.mean(vals)) if vals else float("nan")


def best_threshold(y_true: Sequence[np.ndarray], score: Sequence[np.ndarray]) -> float:
    """The score threshold (alarm when score >= it) maximising `f1_weighted_trial`, over
    200 candidates at evenly spaced ranks."""
    s = np.concatenate([np.asarray(v, float) for v in score])
    cands = np.unique(s)
    if len(cands) > 200:
        cands = np.unique(np.quantile(s, np.linspace(0.0, 1.0, 200), method="lower"))
    f1 = [f1_weighted_trial(y_true, [np.asarray(v) >= th for v in score]) for th in cands]
    return float(cands[int(np.argmax(f1))])


def load(
    task_dir: str, labels: str, labels_path: str | None, samples: str = "labelled"
) -> list[Trial]:
    """Features and labels per transcribed trial. `samples`: "labelled" keeps the ticks of
    segments with an error-label row; "transcribed" keeps every tick inside a gesture (a
    segment without a label row counts as normal, as `twin evaluate` counts it)."""
    out = []
    for t in read_task(task_dir, labels, labels_path):
        if not t.transcribed:
            continue
        x = gesture_features(t.kinematics.arms, t.gesture)
        keep = t.gesture != ""
        if samples == "labelled":
            keep &= t.error_labelled
        seg = np.cumsum(np.r_[True, t.gesture[1:] != t.gesture[:-1]])
        out.append(Trial(t.name, t.trial, x[keep], t.gesture[keep], t.erroneous[keep], seg[keep]))
    return out


def _model(params: dict, seed: int):
    """The feature columns a grid entry uses and its (unfitted) detector."""
    p = dict(params)
    cols = p.pop("cols", None)
    idx = [feature_names().index(c) for c in cols] if cols else slice(None)
    return idx, SharedDetector(**p, seed=seed)


def _stack(
    trials: list[Trial], stride: int, idx: list[int] | slice = slice(None)
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs = [t.x[::stride, idx] for t in trials]
    return (
        np.concatenate(xs),
        np.concatenate([t.g[::stride] for t in trials]),
        np.concatenate([t.y[::stride] for t in trials]),
    )


def weighted_within(aucs: dict[str, float], n_segments: dict[str, int]) -> float:
    ok = {k: v for k, v in aucs.items() if np.isfinite(v)}
    w = np.array([n_segments.get(k, 0) for k in ok], float)
    return float(np.sum(w * np.array(list(ok.values()))) / w.sum()) if w.sum() else float("nan")


def oof_logits(train: list[Trial], params: dict, seed: int, stride: int) -> list[np.ndarray]:
    """Out-of-fold logits per training trial (inner leave-one-super-trial-out)."""
    out: list[np.ndarray | None] = [None] * len(train)
    for k in sorted({t.supertrial for t in train}):
        fit = [t for t in train if t.supertrial != k]
        idx, m = _model(params, seed)
        m.fit(*_stack(fit, stride, idx))
        for i, t in enumerate(train):
            if t.supertrial == k:
                out[i] = m.decision_function(t.x[::stride, idx], t.g[::stride])
    return out


def outer_fold(train: list[Trial], test: list[Trial], seed: int, stride: int, grid: dict) -> dict:
    scores, oofs = {}, {}
    ys = [t.y[::stride] for t in train]
    gs = [t.g[::stride] for t in train]
    for name, params in grid.items():
        oofs[name] = oof_logits(train, params, seed, stride)
        scores[name] = selection_score(
            np.concatenate(ys), np.concatenate(oofs[name]), np.concatenate(gs)
        )
    best = max(scores, key=scores.get)
    idx, model = _model(grid[best], seed)
    model.fit(*_stack(train, stride, idx))
    model.calibrate(np.concatenate(oofs[best]), np.concatenate(gs), np.concatenate(ys))
    oof_p = [model.calibrated(z, g) for z, g in zip(oofs[best], gs, strict=True)]
    threshold = best_threshold(ys, oof_p)
    xt, gt, yt = _stack(train, 1)
    return {
        "chosen": best,
        "inner_scores": scores,
        "threshold": threshold,
        "p": [model.predict_proba(t.x[:, idx], t.g) for t in test],
        "identity": [identity_scores(gt, yt, t.g) for t in test],
    }


def segment_scores(trials: list[Trial], scores: list[np.ndarray], how: str):
    ys, ss = [], []
    for t, s in zip(trials, scores, strict=True):
        for k in np.unique(t.seg):
            m = t.seg == k
            ys.append(bool(t.y[m][0]))
            ss.append(float(s[m][-1] if how == "last" else s[m].max()))
    return np.array(ys), np.array(ss)


def run_seed(trials: list[Trial], seed: int, stride: int, grid: dict) -> dict:
    tests, ps, ids, folds, alarms = [], [], [], {}, []
    for k in sorted({t.supertrial for t in trials}):
        train = [t for t in trials if t.supertrial != k]
        test = [t for t in trials if t.supertrial == k]
        r = outer_fold(train, test, seed, stride, grid)
        y = np.concatenate([t.y for t in test])
        p = np.concatenate(r["p"])
        folds[f"loso-{k}"] = {"auc": roc_auc(y, p), "chosen": r["chosen"], "th": r["threshold"]}
        tests += test
        ps += r["p"]
        ids += r["identity"]
        alarms += [pi >= r["threshold"] for pi in r["p"]]
        print(
            f"  seed {seed} loso-{k}: AUC {folds[f'loso-{k}']['auc']:.3f} ({r['chosen']})",
            file=sys.stderr,
            flush=True,
        )
    y, g = np.concatenate([t.y for t in tests]), np.concatenate([t.g for t in tests])
    p, ident = np.concatenate(ps), np.concatenate(ids)
    nseg: dict[str, int] = {}
    for t in tests:
        for k in np.unique(t.seg):
            gk = str(t.g[t.seg == k][0])
            nseg[gk] = nseg.get(gk, 0) + 1
    within = within_auc(y, p, g)
    return {
        "pooled_auc": roc_auc(y, p),
        "identity_auc": roc_auc(y, ident),
        "within_auc": within,
        "within_auc_weighted": weighted_within(within, nseg),
        "segments": nseg,
        "folds": folds,
        "segment_auc_last": roc_auc(*segment_scores(tests, ps, "last")),
        "segment_auc_max": roc_auc(*segment_scores(tests, ps, "max")),
        "f1_weighted_trial": f1_weighted_trial([t.y for t in tests], alarms),
        "auc_trial_mean": auc_trial_mean([t.y for t in tests], ps),
    }


def _pm(vals: list[float]) -> str:
    v = np.array(vals, float)
    return f"{np.nanmean(v):.3f} ± {np.nanstd(v, ddof=1) if len(v) > 1 else 0.0:.3f}"


def report(runs: list[dict]) -> str:
    keys = [
        "pooled_auc",
        "identity_auc",
        "within_auc_weighted",
        "segment_auc_last",
        "segment_auc_max",
        "f1_weighted_trial",
        "auc_trial_mean",
    ]
    lines = ["| metric | mean ± std over seeds |", "|---|---|"]
    lines += [f"| {k} | {_pm([r[k] for r in runs])} |" for k in keys]
    gestures = sorted(runs[0]["within_auc"], key=lambda s: (len(s), s))
    lines += ["", "| gesture | segments (held out) | within-gesture AUC |", "|---|---|---|"]
    for gk in gestures:
        lines.append(
            f"| {gk} | {runs[0]['segments'].get(gk, 0)} | "
            f"{_pm([r['within_auc'][gk] for r in runs])} |"
        )
    lines += ["", "| fold | AUC | chosen models (per seed) |", "|---|---|---|"]
    for f in runs[0]["folds"]:
        chosen = ", ".join(r["folds"][f]["chosen"] for r in runs)
        lines.append(f"| {f} | {_pm([r['folds'][f]['auc'] for r in runs])} | {chosen} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("task_dir")
    ap.add_argument(
        "--labels", nargs="+", default=["consensus"], help="consensus [PATH] or dsn2020 PATH"
    )
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--stride", type=int, default=6, help="train on every k-th tick (30 Hz)")
    ap.add_argument(
        "--grid", default=DEFAULT_GRID, help=f"candidates, comma-separated, from {', '.join(GRID)}"
    )
    ap.add_argument("--samples", choices=("labelled", "transcribed"), default="labelled")
    ap.add_argument("--json", help="write the per-seed results here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.time()
    trials = load(a.task_dir, a.labels[0], a.labels[1] if len(a.labels) > 1 else None, a.samples)
    grid = {k: GRID[k] for k in a.grid.split(",")}
    runs = [run_seed(trials, int(s), a.stride, grid) for s in a.seeds.split(",")]
    print(report(runs))
    print(f"\n{len(trials)} trials, seeds {a.seeds}, {time.time() - t0:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps(runs, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
