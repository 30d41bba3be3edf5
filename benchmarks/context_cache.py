"""Train the causal TCN per LOSO fold on a real JIGSAWS task and cache its posteriors.

For each fold it saves (to a folder outside the repository, e.g. /tmp/context_cache) the
held-out trials' 10 Hz class probabilities and 30 Hz labels, the same for the training
part's validation trials (the 15 % the classifier drew for early stopping: never trained on,
never the held-out fold), and the names of the training trials, so that priors and
calibration can be iterated on cheaply by `benchmarks/context_prior.py`.

    nice -n 10 .venv/bin/python benchmarks/context_cache.py \
        /work/shared/data/jigsaws/Needle_Passing /tmp/context_cache/Needle_Passing

The settings are the TCN preset of `benchmarks/context_jigsaws.py` (docs/context.md's best
single model). `--offline` trains the same TCN with centred convolutions instead: it sees as
far ahead as behind, so its accuracy bounds what the causal ones can reach with these
features and this training (docs/context_prior.md "How far a classifier that sees the future
gets"). The data and the cached arrays never enter the repository.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import NoReturn

import numpy as np
import torch
import torch.nn.functional as F

from monitors.context.classifier import ContextError, TCNGestureClassifier
from monitors.context.classifier_inputs import FeatureConfig, features
from monitors.context.nets import TCNStage
from twin.jigsaws.task import loso_folds, read_task
from twin.types import OMEGA, POS, ROT, VEL, Kinematics

STRIDE = 3  # 10 Hz model rate


class _CentredStage(TCNStage):
    """A TCN stage whose dilated convolutions are centred (output t sees t - (k-1)d/2 ..
    t + (k-1)d/2 at every layer): an offline classifier, for the bound on causal ones."""

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        z = self.inp(x.transpose(1, 2))
        for d, conv, pw in zip(self.dilations, self.dil, self.pw, strict=True):
            span = (self.kernel - 1) * d
            y = F.relu(conv(F.pad(z, (span // 2, span - span // 2))))
            z = z + self.drop(pw(y))
        return z.transpose(1, 2)


class OfflineTCN(TCNGestureClassifier):
    """The TCN with centred convolutions (sees as far ahead as behind; `--offline`): what a
    classifier that may look at the future reaches with the same features, data and training.
    Only `predict_proba` is offered: a stream, an ONNX step or a saved model folder would run
    it tick by tick as if it were causal."""

    def _build(self, n_in: int, n_out: int) -> torch.nn.Module:
        if self.kernel % 2 == 0:
            raise ContextError(f"an offline TCN needs an odd kernel to centre, not {self.kernel}")
        net = super()._build(n_in, n_out)
        for stage in net.stages:
            stage.__class__ = _CentredStage
        return net

    def _step_module(self) -> NoReturn:
        raise ContextError("an offline classifier has no step (it reads the future)")

    def stream(self, backend: str = "torch") -> NoReturn:
        self._step_module()

    def save(self, prefix: str | Path) -> NoReturn:
        raise ContextError("an offline classifier is not saved (it would load as a causal one)")


def make_tcn(
    seed: int,
    layers: int = 6,
    smooth: float = 0.15,
    offline: bool = False,
    **over,
) -> TCNGestureClassifier:
    """The TCN preset of benchmarks/context_jigsaws.py (`layers` sets the receptive field:
    1 + 2 (2**layers - 1) ticks; `smooth` the MS-TCN smoothing-loss weight; `over` overrides
    other options, e.g. epochs; `offline` the centred-convolution `OfflineTCN`)."""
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
    if offline:
        return OfflineTCN(**{**opts, **over})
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


def run_fold(train, test, cfg: FeatureConfig, a: argparse.Namespace, out: Path) -> dict:
    kin = with_master if a.master else (lambda t: t.kinematics)
    xs = {t.name: features(kin(t), cfg) for t in [*train, *test]}
    Xtr = [xs[t.name][::STRIDE] for t in train]
    ytr = [led(t.gesture[::STRIDE], a.lead) for t in train]
    groups = [t.name for t in train]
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
    model = make_tcn(seed, a.layers, a.smooth, a.offline, **json.loads(a.opts))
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
        "offline": a.offline,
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
    p.add_argument("--offline", action="store_true",
                   help="centred convolutions: a classifier that sees the future too (the "
                   "bound on causal ones; its probabilities are not causal)")  # fmt: skip
    p.add_argument("--opts", default="{}", help='classifier options as JSON, e.g. {"epochs": 30}')
    p.add_argument("--tag", default="s", help="cache file prefix (before the seed)")
    a = p.parse_args()
    torch.set_num_threads(1)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    trials = [t for t in read_task(a.task_dir) if t.transcribed]
    cfg = FeatureConfig(arms=("left", "right", "mleft", "mright")) if a.master else FeatureConfig()
    for name, train, test in loso_folds(trials):
        k = int(name.split("-")[1])
        if k not in a.folds:
            continue
        meta = run_fold(train, test, cfg, a, a.out_dir / f"{a.tag}{a.seed}_fold{k}")
        print(f"{name}: fit {meta['fit_s']:.0f} s, {meta['epochs_run']} epochs", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
