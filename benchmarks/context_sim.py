"""Gesture accuracy of the raven-1khz classifier on a simulated campaign, fold by fold.

Trains only what the gesture estimate needs, as `twin evaluate` does for each kfold fold with
the raven-1khz preset: the classifier and its prior on the fold's fit part (the validation
group held out, no refit), scored on the held-out recordings at the model ticks (20 Hz), with
and without the prior. A variant takes under half the time of a `twin evaluate` seed (no
detectors, no thresholds, no 1 kHz replay), so settings can be screened before the product
is measured.

    .venv/bin/python benchmarks/context_sim.py CAMPAIGN                  # the preset as it is
    .venv/bin/python benchmarks/context_sim.py CAMPAIGN --opts '{"channels": 32}' --seed 1

`--opts` (JSON) overrides the preset's classifier options; `--bare` starts from none of them
(the preset before issue 14's eighth session: size small's TCN 32 x 8, nothing else);
`--epochs`, `--members` and `--refit` (fit on the validation group too) change the rest. The
campaign (e.g. `twin campaign scenarios/library/paper_grid.yaml --out CAMPAIGN`) is read
once per run, faulty runs at their model ticks only.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence

import numpy as np

from monitors.context.classifier_inputs import FeatureConfig
from monitors.evaluation import metrics as M
from monitors.learn.presets import RAVEN_1KHZ
from monitors.learn.recording import load_recordings
from monitors.learn.splits import folds, validation_split
from monitors.learn.train import TrainConfig, at_model_ticks, fit_context
from monitors.types import MonitorConfig

MODEL_HZ = 20.0  # monitors.learn.train.model_rate for ~1 kHz input
NEAR_TICKS = 10  # "near a boundary": within 0.5 s of a true gesture change


def config(opts: dict, bare: bool, seed: int, epochs: int | None, members: int) -> TrainConfig:
    """The preset's TrainConfig for the gesture classifier, `opts` over its options."""
    v = RAVEN_1KHZ.values
    base = {} if bare else dict(RAVEN_1KHZ.options.get("context", {}))
    return TrainConfig(
        size=v["size"],
        context_epochs=epochs or v["context_epochs"],
        context_members=members,
        seed=seed,
        progress=False,
        extra={"context": base | opts},
    )


def near_boundary(y: np.ndarray) -> np.ndarray:
    """True at ticks within NEAR_TICKS of a change of the true gesture."""
    close = np.zeros(len(y), dtype=bool)
    for c in np.flatnonzero(y[1:] != y[:-1]) + 1:
        close[max(c - NEAR_TICKS + 1, 0) : c + NEAR_TICKS] = True
    return close


def scores(true: Sequence[np.ndarray], raw: Sequence, prior: Sequence) -> dict[str, float]:
    """Accuracy and edit, raw and with the prior; the prior's errors near / far from a
    boundary (% of labelled ticks)."""
    labelled = sum(int((y != "").sum()) for y in true)
    near = far = 0
    for y, p in zip(true, prior, strict=True):
        wrong, close = (p != y) & (y != ""), near_boundary(y)
        near, far = near + int((wrong & close).sum()), far + int((wrong & ~close).sum())
    return {
        "accuracy_prior": 100 * M.frame_accuracy(true, prior),
        "accuracy_raw": 100 * M.frame_accuracy(true, raw),
        "edit_prior": M.mean_edit_score(true, prior),
        "edit_raw": M.mean_edit_score(true, raw),
        "errors_near_boundary_pct": 100 * near / labelled,
        "errors_elsewhere_pct": 100 * far / labelled,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("--opts", default="{}", help="classifier options (JSON) over the preset's")
    ap.add_argument("--bare", action="store_true", help="none of the preset's options")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=None, help="default: the preset's")
    ap.add_argument("--members", type=int, default=1, help="classifiers averaged")
    ap.add_argument("--refit", action="store_true", help="fit on fit + validation recordings")
    ap.add_argument("--folds", type=int, default=5, help="kfold folds (all are scored)")
    ap.add_argument("--max-folds", type=int, default=None, help="score only the first N")
    ap.add_argument("--json", default=None, help="write the result here too")
    a = ap.parse_args()
    cfg = config(json.loads(a.opts), a.bare, a.seed, a.epochs, a.members)
    recs = load_recordings(a.campaign, ticks_hz=MODEL_HZ, progress=True)
    fcfg = FeatureConfig(arms=tuple(sorted(recs[0].kin.arms)))
    mcfg = MonitorConfig(
        robots=recs[0].robots, arms=fcfg.arms, model_rate_hz=MODEL_HZ, features=fcfg.to_dict()
    )
    ticked = {r.name: at_model_ticks(r, mcfg, fcfg) for r in recs}
    true, raw, prior, t0 = [], [], [], time.perf_counter()
    for i, (name, part, test) in enumerate(folds(recs, "kfold", a.folds)):
        if a.max_folds is not None and i >= a.max_folds:
            break
        fit = part if a.refit else validation_split(part, "kfold")[0]
        classifier, filt = fit_context([ticked[r.name] for r in fit], cfg, MODEL_HZ)
        classes = np.asarray(classifier.classes_)
        for r in test:
            p = classifier.predict_proba(ticked[r.name].x_context)
            true.append(ticked[r.name].gesture)
            raw.append(classes[p.argmax(1)])
            prior.append(classes[filt.filter(p).argmax(1)] if filt is not None else raw[-1])
        s = scores(true, raw, prior)
        print(
            f"{name}: pooled so far {s['accuracy_prior']:.2f} % with the prior, "
            f"{s['accuracy_raw']:.2f} % raw ({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    run = {"epochs": cfg.context_epochs, "members": cfg.context_members, "refit": a.refit}
    result = {"options": cfg.extra["context"], "seed": a.seed, **run, **scores(true, raw, prior)}
    print(json.dumps(result, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
