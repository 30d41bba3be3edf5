"""What `twin train` and `twin evaluate` print, and the evaluation report's plots (viz is
wired here, never from monitors)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from monitors.detect.baseline_cnn import select_features
from monitors.evaluation.analysis import distribution_analysis, gesture_chain
from monitors.evaluation.evaluate import Evaluation, plot_data
from monitors.learn.train import MonitorBundle
from monitors.types import tick_mask
from viz import plots

# The one sign convention of every reaction time the command line prints (docs/results.md).
REACTION_SIGN = (
    "reaction ms = error time - first alarm: + = the alarm came before the error (early), "
    "- = after it (late)"
)


def print_train_summary(bundle: MonitorBundle, path: Path, seconds: float) -> None:
    c = bundle.config
    print(f"monitor: {bundle.monitor().describe()}")
    rates = f"input {c.input_rate_hz:g} Hz, model {c.model_rate_hz:g} Hz"
    print(f"  {rates}, gestures {', '.join(c.gestures)}")
    for part, secs in bundle.info["timings"].items():
        print(f"  {part.removesuffix('_s'):<11s} {secs:7.1f} s")
    for setup, thr in bundle.thresholds.items():
        shown = ", ".join(f"{g} {v:.2f}" for g, v in thr.items()) or "defaults"
        print(f"  thresholds {setup}: {shown}")
    for setup, pol in bundle.policies.items():
        shown = ", ".join(f"{g} {v:.2f}" for g, v in pol.thresholds_.items()) or "envelope only"
        print(f"  alarm levels {setup} ({pol.fa_per_min:g} FA/min): {shown}")
    print(f"wrote {path} in {seconds:.0f} s")


def evaluate_plots(out: Path, ev: Evaluation, recs: list, seed: int) -> list[Path]:
    """The report's PNGs: ROC curves, a timeline, reaction times, JSD heatmap, Markov chain."""
    d = plot_data(ev)
    paths = [plots.plot_roc_curves(d["roc"], out / "roc_curves.png")]
    if d["timeline"] is not None:
        tl = d["timeline"]
        paths.append(
            plots.plot_timeline(
                tl["t"], tl["true"], tl["est"], tl["p_unsafe"], tl["alarm"], tl["onsets"],
                out / "timeline.png", title=tl["title"], erroneous=tl["erroneous"],
            )
        )  # fmt: skip
    paths.append(plots.plot_reaction_histogram(d["reaction_ms"], out / "reaction_times.png"))
    # the analysis at ~30 Hz: neighbouring frames add little (a ticks-only recording,
    # monitors.learn.recording.at_ticks, is at the 20 Hz model rate already)
    steps = [max(1, round(r.samples_hz / 30)) for r in recs]
    arms = sorted(recs[0].kin.arms)
    feats = [select_features(r.kin, "CRGV", arms)[::k] for r, k in zip(recs, steps, strict=True)]
    try:
        res = distribution_analysis(
            feats,
            [r.gesture[::k] for r, k in zip(recs, steps, strict=True)],
            [r.erroneous[::k] for r, k in zip(recs, steps, strict=True)],
            np.random.default_rng(seed),
        )
        paths.append(
            plots.plot_jsd_heatmap(
                res.matrix, res.names, res.counts, res.small, out / "jsd_heatmap.png",
                segments=res.segments,
            )
        )  # fmt: skip
    except ValueError as exc:
        print(f"  no JSD heatmap: {exc}", file=sys.stderr)
    chain = gesture_chain(*_gesture_sequences(recs))
    trans, init, dur = chain.as_dicts()
    paths.append(plots.plot_markov_graph(trans, init, dur, out / "markov_chain.png"))
    return paths


def _gesture_sequences(recs: list) -> tuple[list[np.ndarray], float]:
    """Every recording's gestures on one clock (the model ticks when some are kept at them)."""
    hz = next((r.samples_hz for r in recs if r.ticks_only), None)
    if hz is None:
        return [r.gesture for r in recs], float(np.median([r.rate_hz for r in recs]))
    return [r.gesture if r.ticks_only else r.gesture[tick_mask(r.t, hz)] for r in recs], hz


def _cell(v: float | None, fmt: str, width: int) -> str:
    ok = v is not None and math.isfinite(v)
    return format(v, fmt) if ok else "n/a".rjust(width)


def print_evaluate_summary(results: dict, out: Path) -> None:
    g = results["gesture"]
    print(
        f"gestures: accuracy {100 * (g['accuracy'] or 0):.2f}% (prior), "
        f"{100 * (g['raw']['accuracy'] or 0):.2f}% (raw); edit {g['edit']:.1f} / "
        f"{g['raw']['edit']:.1f}"
    )
    print(REACTION_SIGN)
    print(f"{'setup':<20s} {'AUC':>6s} {'F1':>6s} {'segF1':>6s} {'react ms':>9s} {'FA/min':>7s}")
    for s, d in results["setups"].items():
        cells = [_cell(d.get(k), "6.3f", 6) for k in ("auc", "f1", "segment_f1")]
        react = _cell(d.get("reaction_ms_mean"), "+9.0f", 9)
        fa = _cell(d.get("false_alarms_per_min"), "7.2f", 7)
        print(f"{s:<20s} {' '.join(cells)} {react} {fa}")
    print(f"wrote report.md, plots and results.json to {out}")
