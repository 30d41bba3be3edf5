"""LOSO gesture recognition on a real JIGSAWS task with the causal context estimator.

Trains one classifier per fold (fold k holds out trial 00k of every user), evaluates frame
accuracy and segmental edit score on the held-out trials' labelled frames, raw and filtered by
the Markov prior, and prints per-fold and mean numbers plus the training time per fold.

    nice -n 10 .venv/bin/python benchmarks/context_jigsaws.py \
        /work/shared/data/jigsaws/Needle_Passing --model tcn --json /tmp/context/np_tcn.json

Flags left out take the model's preset (PRESETS: the settings behind docs/context.md).

`--stride s` runs the model at 30/s Hz (every s-th frame, output held in between); training
then uses all s phases of each trial. `--inputs all` adds the master (MTM) kinematics to the
PSM ones — the monitor itself sees PSM kinematics only. The data path is an argument: the
data never enter the repository.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from monitors.context.classifier import GestureEnsemble, LSTMGestureClassifier, TCNGestureClassifier
from monitors.context.classifier_inputs import FeatureConfig, features
from monitors.context.markov import MarkovPrior
from monitors.evaluation.metrics import F1_OVERLAPS, frame_accuracy, mean_edit_score, segmental_f1
from twin.jigsaws.task import RATE_HZ, loso_folds, read_task

# The settings behind docs/context.md (10 Hz model rate, one phase per trial, random pieces).
PRESETS = {
    "tcn": dict(
        stride=3,
        phases=1,
        chunk=150,
        batch=8,
        epochs=12,
        lr=1e-3,
        lr_step=5,
        patience=4,
        dropout=0.5,
        smooth=0.15,
        channels=128,
        layers=6,
    ),
    "lstm": dict(
        stride=3,
        phases=1,
        chunk=100,
        batch=8,
        epochs=10,
        lr=3e-3,
        lr_step=4,
        patience=4,
        dropout=0.3,
        smooth=0.0,
        channels=0,
        layers=0,
    ),
}


def scores(true: list[np.ndarray], pred: list[np.ndarray]) -> dict[str, float]:
    """Accuracy (pooled frames), edit (per-trial mean), F1@k (pooled) on labelled frames."""
    out = {"acc": 100.0 * frame_accuracy(true, pred), "edit": mean_edit_score(true, pred)}
    out.update({f"f1@{int(k * 100)}": segmental_f1(true, pred, k) for k in F1_OVERLAPS})
    return out


def trial_features(trial, inputs: str, cfg: FeatureConfig) -> np.ndarray:
    x = features(trial.kinematics, cfg)
    if inputs == "all":
        x = np.concatenate([x, features(trial.master, cfg)], axis=1)
    return x


def make_model(a: argparse.Namespace):
    """One classifier, or with --ensemble N a GestureEnsemble of N seeds."""
    if a.ensemble > 1:
        members = [make_one(a, a.seed + k) for k in range(a.ensemble)]
        return GestureEnsemble(members)
    return make_one(a, a.seed)


def make_one(a: argparse.Namespace, seed: int):
    common = dict(
        epochs=a.epochs,
        lr=a.lr,
        lr_step=a.lr_step,
        lr_gamma=0.5,
        batch_size=a.batch,
        dropout=a.dropout,
        patience=a.patience,
        label_smoothing=a.ls,
        smooth_weight=a.smooth,
        noise_std=a.noise,
        time_warp=a.warp,
        chunk=a.chunk,
        seed=seed,
        verbose=a.verbose,
    )
    if a.model == "lstm":
        return LSTMGestureClassifier(hidden=tuple(a.hidden), dense=a.dense, **common)
    return TCNGestureClassifier(
        channels=a.channels, layers=a.layers, kernel=3, stages=a.stages, **common
    )


def phases(x: np.ndarray, y: np.ndarray, s: int) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(x[o::s], y[o::s]) for o in range(s)]


def run_fold(a, train, test, cfg) -> dict:
    s = a.stride
    Xtr, ytr, groups = [], [], []
    for t in train:
        for x, y in phases(trial_features(t, a.inputs, cfg), t.gesture, s)[: a.phases]:
            Xtr.append(x)
            ytr.append(y)
            groups.append(t.name)
    model = make_model(a)
    t0 = time.perf_counter()
    model.fit(Xtr, ytr, groups=groups)
    fit_s = time.perf_counter() - t0
    priors = {
        ("markov" if fp == 1.0 else f"markov_fp{fp:g}"): MarkovPrior(
            model_rate_hz=RATE_HZ / s, freq_power=fp
        ).fit([t.gesture for t in train], RATE_HZ, classes=list(model.classes_))
        for fp in a.freq_power
    }
    true, pred, dump = [], {"raw": [], **{k: [] for k in priors}}, {}
    for t in test:
        x = trial_features(t, a.inputs, cfg)
        p = model.predict_proba(x[::s])
        dump[t.name] = p
        lab = t.gesture != ""
        true.append(t.gesture[lab])
        for key, q in [("raw", p)] + [(k, m.filter(p)) for k, m in priors.items()]:
            g = np.repeat(model.classes_[q.argmax(axis=1)], s)[: len(x)]  # hold between ticks
            pred[key].append(g[lab])
    res = {k: scores(true, v) for k, v in pred.items()}
    if a.dump:  # held-out probabilities for offline prior experiments (/tmp only)
        np.savez(a.dump / f"{test[0].trial}.npz", classes=model.classes_, **dump)
    res.update(
        fit_s=fit_s,
        epochs_run=len(model.history_) if a.ensemble == 1 else [len(h) for h in model.history_],
        n_train=len(train),
        n_test=len(test),
    )
    return res


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("task_dir", type=Path)
    p.add_argument("--model", choices=("tcn", "lstm"), default="tcn")
    p.add_argument("--inputs", choices=("psm", "all"), default="psm")
    p.add_argument("--stride", type=int, default=None)
    p.add_argument("--phases", type=int, default=None, help="phases per trial used in training")
    p.add_argument("--chunk", type=int, default=None, help="training piece length (0 = trials)")
    p.add_argument(
        "--freq-power", type=float, nargs="+", default=[1.0, 0.5], help="Markov p/f**a, a in"
    )
    p.add_argument("--folds", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--lr-step", type=int, default=None)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--dropout", type=float, default=None)
    p.add_argument("--patience", type=int, default=None)
    p.add_argument("--ls", type=float, default=0.0, help="label smoothing")
    p.add_argument("--smooth", type=float, default=None)
    p.add_argument("--noise", type=float, default=0.05)
    p.add_argument("--warp", type=float, default=0.1)
    p.add_argument("--channels", type=int, default=None)
    p.add_argument("--layers", type=int, default=None)
    p.add_argument("--stages", type=int, default=1)
    p.add_argument("--hidden", type=int, nargs="+", default=[512, 96])
    p.add_argument("--dense", type=int, default=64)
    p.add_argument("--no-derived", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ensemble", type=int, default=1, help="average N models (seeds)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--json", type=Path)
    p.add_argument("--dump", type=Path, help="folder for held-out probabilities (not the repo)")
    a = p.parse_args()
    for k, v in PRESETS[a.model].items():  # flags left out take the model's evaluated setting
        if getattr(a, k) is None:
            setattr(a, k, v)
    torch.set_num_threads(a.threads)
    cfg = FeatureConfig(derived=not a.no_derived)
    trials = [t for t in read_task(a.task_dir) if t.transcribed]
    results = {}
    for name, train, test in loso_folds(trials):
        if int(name.split("-")[1]) not in a.folds:
            continue
        r = run_fold(a, train, test, cfg)
        results[name] = r
        print(
            f"{name}: raw acc {r['raw']['acc']:.2f} edit {r['raw']['edit']:.1f} | markov acc "
            f"{r['markov']['acc']:.2f} edit {r['markov']['edit']:.1f} | fit {r['fit_s']:.0f} s"
            f" ({r['epochs_run']} epochs, {r['n_train']}/{r['n_test']} trials)",
            flush=True,
        )
    mean = {
        k: {
            m: float(np.mean([r[k][m] for r in results.values()]))
            for m in next(iter(results.values()))[k]
        }
        for k in next(iter(results.values()))
        if k == "raw" or k.startswith("markov")
    }
    fit = float(np.mean([r["fit_s"] for r in results.values()]))
    print(
        f"mean: raw acc {mean['raw']['acc']:.2f} edit {mean['raw']['edit']:.1f} | markov acc "
        f"{mean['markov']['acc']:.2f} edit {mean['markov']['edit']:.1f} | fit {fit:.0f} s/fold"
    )
    for k in mean:
        print(f"{k}: " + ", ".join(f"{m} {v:.2f}" for m, v in mean[k].items()))
    if a.json:
        a.json.write_text(
            json.dumps(
                {
                    "args": {k: str(v) for k, v in vars(a).items()},
                    "folds": results,
                    "mean": mean,
                    "fit_s_mean": fit,
                },
                indent=1,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
