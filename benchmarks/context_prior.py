"""Score gesture priors on cached LOSO posteriors (benchmarks/context_cache.py): raw argmax,
today's Markov prior, the hybrid NN/HMM likelihood (temperature from validation) and the
explicit-duration (semi-Markov) filter with and without lag compensation (`--lead`), with
frame accuracy, edit, F1@10/25/50, jitter, and the accuracy in the first 0.5 s after each
true boundary (`near`) and elsewhere (`far`).

    .venv/bin/python benchmarks/context_prior.py /work/shared/data/jigsaws/Needle_Passing \
        /tmp/context_cache/Needle_Passing --seeds 0

Every prior is fitted on the fold's training transcriptions; the temperature on the fold's
validation trials (the classifier's early-stopping trials, never the held-out fold).
`--select` picks the freq_power of the duration filter per fold on those validation trials
(nested), reported as "hsmm-sel". `--seeds 0 1 2` averages the seeds' probabilities (an
ensemble). The model ran at 10 Hz; its output is held for the 30 Hz frames in between.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from monitors.context.calibration import TemperatureScaler
from monitors.context.duration import DurationPrior
from monitors.context.markov import MarkovPrior
from monitors.evaluation.metrics import gesture_summary
from twin.jigsaws.task import RATE_HZ, read_task

STRIDE = 3
FREQ_POWERS = (0.25, 0.5)
SHARPEN = (0.5, 0.33, 0.2)  # temperatures below 1 sharpen the likelihood


def load_fold(cache: Path, seeds: list[int], k: int, tag: str = "s") -> tuple[dict, dict]:
    """Mean probabilities over seeds per (part, trial), labels, and the fold's metadata."""
    probs: dict[tuple[str, str], list[np.ndarray]] = {}
    labels: dict[tuple[str, str], np.ndarray] = {}
    meta = json.loads((cache / f"{tag}{seeds[0]}_fold{k}.json").read_text())
    for s in seeds:
        z = np.load(cache / f"{tag}{s}_fold{k}.npz")
        classes = z["classes"]
        for key in z.files:
            if key == "classes":
                continue
            part, name, what = key.split("|")
            if part == "val" and s != seeds[0]:
                continue  # each seed drew its own validation trials: use the first seed's
            if what == "p":
                probs.setdefault((part, name), []).append(z[key])
            else:
                labels[(part, name)] = z[key]
    data = {key: (np.mean(ps, axis=0), labels[key]) for key, ps in probs.items()}
    return {"classes": classes, "data": data}, meta


def frame_pred(classes: np.ndarray, q: np.ndarray, n: int) -> np.ndarray:
    return np.repeat(classes[q.argmax(axis=1)], STRIDE)[:n]


NEAR = 15  # frames (0.5 s) after a true boundary: where a lagging filter loses accuracy


def score(classes, trials: list[tuple[np.ndarray, np.ndarray]], post) -> dict[str, float]:
    """gesture_summary over the labelled frames; `post` maps 10 Hz probs to posteriors.
    `near_acc` / `far_acc`: accuracy within / beyond 0.5 s after a true boundary."""
    ts, true, pred, near = [], [], [], []
    for p, y in trials:
        g = frame_pred(classes, post(p), len(y))
        lab = y != ""
        b = np.zeros(len(y), dtype=bool)
        for i in np.flatnonzero(y[1:] != y[:-1]) + 1:
            b[i : i + NEAR] = True
        ts.append(np.arange(len(y))[lab] / RATE_HZ)
        true.append(y[lab])
        pred.append(g[lab])
        near.append(b[lab])
    out = gesture_summary(ts, true, pred)
    out["accuracy"] *= 100.0
    hit, b = np.concatenate(true) == np.concatenate(pred), np.concatenate(near)
    out["near_acc"], out["far_acc"] = 100.0 * hit[b].mean(), 100.0 * hit[~b].mean()
    return out


def variants(classes, train_labels, val, a) -> dict:
    """name -> function(probs [N, C]) -> posterior [N, C], all fitted without the test fold."""
    cls = list(classes)
    scaler = TemperatureScaler()  # calibrated on validation; 1 without (val_fraction 0)
    if val:
        scaler.fit([p for p, _ in val], [y[::STRIDE] for _, y in val], cls)
    else:
        scaler.temperature_ = 1.0
    t = scaler.temperature_
    rate = RATE_HZ / STRIDE

    def markov(fp):
        return MarkovPrior(model_rate_hz=rate, freq_power=fp).fit(train_labels, RATE_HZ, cls)

    def hsmm(fp, temp, gain=0.0, lead_s=0.2):
        return DurationPrior(
            model_rate_hz=rate, freq_power=fp, temperature=temp, lead_gain=gain, lead_s=lead_s
        ).fit(train_labels, RATE_HZ, cls)

    out = {"raw": lambda p: p}
    m1, m05 = markov(1.0), markov(0.5)
    out["markov"] = m1.filter
    out["markov-fp0.5"] = m05.filter
    out["hybrid-markov"] = lambda p: m1.filter(scaler.transform(p))
    for fp in a.freq_power:
        out[f"hsmm-T-fp{fp:g}"] = hsmm(fp, t).filter
    for fp, tau in a.fixed:
        out[f"hsmm-fp{fp:g}-t{tau:g}"] = hsmm(fp, tau).filter
    for fp, tau, gain, lead_s in a.lead:  # lag-compensated input (the product's default)
        out[f"lead-fp{fp:g}-t{tau:g}-a{gain:g}-{lead_s:g}s"] = hsmm(fp, tau, gain, lead_s).filter
    if a.select:  # nested: the grid point chosen on the fold's validation trials only
        grid = [(fp, tau) for fp in FREQ_POWERS for tau in (t, *SHARPEN)]
        val_scores = {g: score(classes, val, hsmm(*g).filter) for g in grid}
        raw_val = score(classes, val, lambda p: p)
        rules = {
            "sel-acc": lambda r: (r["accuracy"], r["edit"]),
            "sel-bal": lambda r: r["accuracy"] + r["edit"],
        }
        for name, key in rules.items():
            best = max(grid, key=lambda g, key=key: key(val_scores[g]))
            out[name] = hsmm(*best).filter
            out[f"_{name}"] = best
        out["_raw_val_acc"] = raw_val["accuracy"]
    out["_temperature"] = t
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("task_dir", type=Path)
    p.add_argument("cache", type=Path)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--folds", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    p.add_argument("--freq-power", type=float, nargs="+", default=[0.5, 1.0])
    p.add_argument("--select", action="store_true", help="nested choice of (fp, temperature)")
    p.add_argument(
        "--fixed",
        type=float,
        nargs=2,
        action="append",
        default=[],
        metavar=("FP", "T"),
        help="also score the duration filter at this freq_power and temperature",
    )
    p.add_argument(
        "--lead",
        type=float,
        nargs=4,
        action="append",
        default=[],
        metavar=("FP", "T", "GAIN", "S"),
        help="also score the lag-compensated duration filter (lead_gain GAIN over S seconds)",
    )
    p.add_argument("--tag", default="s", help="cache file prefix (context_cache.py --tag)")
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    labels = {t.name: t.gesture for t in read_task(a.task_dir) if t.transcribed}
    folds = {}
    for k in a.folds:
        fold, meta = load_fold(a.cache, a.seeds, k, a.tag)
        classes, data = fold["classes"], fold["data"]
        val = [v for (part, _), v in data.items() if part == "val"]
        test = [v for (part, _), v in data.items() if part == "test"]
        fns = variants(classes, [labels[n] for n in meta["train"]], val, a)
        res = {n: score(classes, test, f) for n, f in fns.items() if not n.startswith("_")}
        res["temperature"] = fns["_temperature"]
        res["selected"] = " ".join(f"{n[1:]}={fns[n]}" for n in fns if n.startswith("_sel"))
        folds[k] = res
        print(
            f"fold {k}: T {res['temperature']:.2f} {res['selected']} "
            + " | ".join(
                f"{n} {r['accuracy']:.2f}/{r['edit']:.1f}"
                for n, r in res.items()
                if isinstance(r, dict)
            ),
            flush=True,
        )
    names = [n for n, r in folds[a.folds[0]].items() if isinstance(r, dict)]
    print(
        f"{'variant':18s} {'acc':>6s} {'edit':>6s} {'F1@10':>6s} {'F1@25':>6s} "
        f"{'F1@50':>6s} {'jit ms':>7s} {'missed':>6s} {'near':>6s} {'far':>6s}"
    )
    mean = {}
    for n in names:
        m = {
            key: float(np.mean([folds[k][n][key] for k in a.folds])) for key in folds[a.folds[0]][n]
        }
        mean[n] = m
        print(
            f"{n:18s} {m['accuracy']:6.2f} {m['edit']:6.1f} {m['f1@10']:6.1f} {m['f1@25']:6.1f}"
            f" {m['f1@50']:6.1f} {m['jitter_ms_mean']:7.0f} {m['jitter_missed']:6.1f}"
            f" {m['near_acc']:6.1f} {m['far_acc']:6.1f}"
        )
    if a.json:
        a.json.write_text(
            json.dumps(
                {
                    "args": vars(a)
                    | {"task_dir": str(a.task_dir), "cache": str(a.cache), "json": str(a.json)},
                    "folds": folds,
                    "mean": mean,
                },
                indent=1,
                default=str,
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
