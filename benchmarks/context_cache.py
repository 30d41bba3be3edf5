"""Train the causal TCN per LOSO fold on a real JIGSAWS task and cache its posteriors.

For each fold it saves (to a folder outside the repository, e.g. /tmp/context_cache) the
held-out trials' 10 Hz class probabilities and 30 Hz labels, the same for the training
part's validation trials (the 15 % the classifier drew for early stopping: never trained on,
never the held-out fold), and the names of the training trials, so that priors and
calibration can be iterated on cheaply by `benchmarks/context_prior.py`.

    nice -n 10 .venv/bin/python benchmarks/context_cache.py \
        /work/shared/data/jigsaws/Needle_Passing /tmp/context_cache/Needle_Passing

The settings are the TCN preset of `benchmarks/context_jigsaws.py` (docs/context.md's best
single model). The data and the cached arrays never enter the repository.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from monitors.context import TCNGestureClassifier
from monitors.features import FeatureConfig, features
from monitors.pseudo_labels import fit_backward, label_unannotated
from twin.jigsaws import loso_folds, read_task
from twin.types import OMEGA, POS, ROT, VEL, Kinematics

STRIDE = 3  # 10 Hz model rate


def make_tcn(seed: int, layers: int = 6, smooth: float = 0.15, **over) -> TCNGestureClassifier:
    """The TCN preset of benchmarks/context_jigsaws.py (`layers` sets the receptive field:
    1 + 2 (2**layers - 1) ticks; `smooth` the MS-TCN smoothing-loss weight; `over` overrides
    other options, e.g. epochs)."""
    opts = dict(
        channels=128,
        layers=layers,
        kernel=3,
        epochs=12,
        lr=1e-3,
        lr_step=5,
        lr_gamma=0.5,
        batch_size=8,
        dropout=0.5,
        patience=4,
        smooth_weight=smooth,
        noise_std=0.05,
        time_warp=0.1,
        chunk=150,
        seed=seed,
    )
    return TCNGestureClassifier(**{**opts, **over})


def with_master(trial) -> Kinematics:
    """PSM and master (MTM) kinematics as one four-arm stream (master arms "m<side>")."""
    arms = dict(trial.kinematics.arms)
    arms.update({f"m{a}": k for a, k in trial.master.arms.items()})
    return Kinematics(trial.kinematics.t, arms)


def rotated(kin: Kinematics, deg: float) -> Kinematics:
    """The trial seen from a camera turned by `deg` about its z axis through the mean tool
    position (a stand-in for a rotation about the remote centre of motion, not recorded)."""
    a = np.deg2rad(deg)
    r = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    c = np.mean([kin.position(arm).mean(axis=0) for arm in kin.arms], axis=0)
    arms = {}
    for arm, k in kin.arms.items():
        k = k.copy()
        k[:, POS] = (k[:, POS] - c) @ r.T + c
        k[:, ROT] = (r @ kin.rotation(arm)).reshape(-1, 9)
        k[:, VEL] = k[:, VEL] @ r.T
        k[:, OMEGA] = k[:, OMEGA] @ r.T
        arms[arm] = k
    return Kinematics(kin.t, arms)


def led(y: np.ndarray, lead: int) -> np.ndarray:
    """Training targets `lead` ticks ahead (the label at t + lead; the last one repeated), so
    that the causal output anticipates its own lag at gesture boundaries."""
    if lead <= 0:
        return y
    return np.concatenate([y[lead:], np.repeat(y[-1:], lead)])


def self_taught(Xtr: list, ytr: list, extra: list, a: argparse.Namespace) -> tuple[list, list]:
    """The untranscribed recordings `extra` ([N_i, F] at 10 Hz) labelled by the offline
    teacher of monitors.pseudo_labels: a forward and a backward TCN of the same options,
    fitted on the transcribed training trials (seeds 100 + 10 seed and 105 + 10 seed)."""
    opts = dict(json.loads(a.opts))
    forward = make_tcn(100 + 10 * a.seed, a.layers, a.smooth, **opts).fit(Xtr, ytr)
    backward = fit_backward(make_tcn(105 + 10 * a.seed, a.layers, a.smooth, **opts), Xtr, ytr)
    blank = [np.full(len(x), "") for x in extra]
    return extra, label_unannotated(Xtr + extra, ytr + blank, forward, backward)[len(Xtr) :]


def run_fold(
    train, test, cfg: FeatureConfig, a: argparse.Namespace, out: Path, unlabelled: Sequence = ()
) -> dict:
    kin = with_master if a.master else (lambda t: t.kinematics)
    xs = {t.name: features(kin(t), cfg) for t in [*train, *test, *unlabelled]}
    Xtr = [xs[t.name][::STRIDE] for t in train]
    ytr = [led(t.gesture[::STRIDE], a.lead) for t in train]
    groups = [t.name for t in train]
    if unlabelled:  # --self-train: the training part's untranscribed recordings, labelled
        xu, yu = self_taught(Xtr, ytr, [xs[t.name][::STRIDE] for t in unlabelled], a)
        Xtr, ytr, groups = Xtr + xu, ytr + yu, groups + [t.name for t in unlabelled]
    for ph in range(1, STRIDE) if a.phases else []:  # the other subsampling phases
        Xtr += [xs[t.name][ph::STRIDE] for t in train]
        ytr += [led(t.gesture[ph::STRIDE], a.lead) for t in train]
        groups += [t.name for t in train]
    rng = np.random.default_rng(a.seed + 1000)
    for t in train if a.rotate > 0 else []:  # augmented copies join their trial's group
        for _ in range(a.copies):
            x = features(rotated(t.kinematics, rng.uniform(-a.rotate, a.rotate)), cfg)
            Xtr.append(x[::STRIDE])
            ytr.append(led(t.gesture[::STRIDE], a.lead))
            groups.append(t.name)
    seed = a.seed
    model = make_tcn(seed, a.layers, a.smooth, **dict(json.loads(a.opts)))
    t0 = time.perf_counter()
    model.fit(Xtr, ytr, groups=groups)
    fit_s = time.perf_counter() - t0
    # fit draws its validation split first from default_rng(seed): redo it to know which.
    val_idx, _ = model._split(len(Xtr), groups, np.random.default_rng(seed))
    names = sorted({groups[i] for i in val_idx})
    val = [t for t in train if t.name in names]
    arrays = {"classes": model.classes_}
    for part, trials in (("test", test), ("val", val)):
        for t in trials:
            arrays[f"{part}|{t.name}|p"] = model.predict_proba(xs[t.name][::STRIDE])
            arrays[f"{part}|{t.name}|y"] = t.gesture
    np.savez_compressed(out.with_suffix(".npz"), **arrays)
    meta = {
        "train": [t.name for t in train],
        "val": [t.name for t in val],
        "test": [t.name for t in test],
        "fit_s": fit_s,
        "epochs_run": len(model.history_),
        "seed": seed,
        "layers": a.layers,
        "smooth": a.smooth,
        "rotate": a.rotate,
        "copies": a.copies,
        "lead": a.lead,
        "phases": a.phases,
        "master": a.master,
        "self_taught": [t.name for t in unlabelled],
        "opts": json.loads(a.opts),
    }
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return meta


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("task_dir", type=Path)
    p.add_argument("out_dir", type=Path, help="cache folder (not the repository)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--folds", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    p.add_argument("--layers", type=int, default=6, help="TCN layers (receptive field)")
    p.add_argument("--smooth", type=float, default=0.15, help="smoothing-loss weight")
    p.add_argument("--rotate", type=float, default=0.0, help="augment: max rotation, deg")
    p.add_argument("--copies", type=int, default=1, help="rotated copies per training trial")
    p.add_argument("--lead", type=int, default=0, help="targets this many ticks ahead")
    p.add_argument("--phases", action="store_true", help="train on all 3 subsampling phases")
    p.add_argument("--master", action="store_true", help="add the master (MTM) kinematics")
    p.add_argument("--self-train", action="store_true",
                   help="also learn from the untranscribed recordings of the training part, "
                   "labelled by an offline teacher (monitors/pseudo_labels.py)")  # fmt: skip
    p.add_argument("--opts", default="{}", help='classifier options as JSON, e.g. {"epochs": 30}')
    p.add_argument("--tag", default="s", help="cache file prefix (before the seed)")
    a = p.parse_args()
    if a.self_train and a.phases:  # the teacher labels phase 0 only
        p.error("--self-train and --phases do not combine")
    torch.set_num_threads(1)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    every = read_task(a.task_dir)
    trials = [t for t in every if t.transcribed]
    cfg = FeatureConfig(arms=("left", "right", "mleft", "mright")) if a.master else FeatureConfig()
    for name, train, test in loso_folds(trials):
        k = int(name.split("-")[1])
        if k not in a.folds:
            continue
        # LOSO: the untranscribed recordings of the other super-trials are training data
        extra = [t for t in every if not t.transcribed and t.trial != k] if a.self_train else []
        meta = run_fold(train, test, cfg, a, a.out_dir / f"{a.tag}{a.seed}_fold{k}", extra)
        print(f"{name}: fit {meta['fit_s']:.0f} s, {meta['epochs_run']} epochs", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
