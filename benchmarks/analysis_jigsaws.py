"""The method's design analyses on a real JIGSAWS task: class JSD heatmap and gesture chain.

Reads a task folder with its error labels, builds the erroneous-gesture classes from the PSM
kinematics (38 variables: 19 per arm), estimates the pairwise Jensen-Shannon divergences of
their KDEs (`monitors.evaluation.analysis.distribution_analysis`) and the gesture Markov chain of
the
transcriptions, writes the two PNGs and a JSON summary to OUT, and prints the matrix, a few
pairs and the time taken.

    nice -n 10 .venv/bin/python benchmarks/analysis_jigsaws.py \
        /work/shared/data/jigsaws/Needle_Passing /tmp/plots

The data path is an argument and OUT must lie outside the repository: the data and arrays
derived from them never enter it.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from monitors.evaluation.analysis import distribution_analysis, gesture_chain
from twin.jigsaws.task import RATE_HZ, read_task
from viz.plots import plot_jsd_heatmap, plot_markov_graph


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--labels", default="consensus", choices=("consensus", "dsn2020"))
    ap.add_argument("--labels-path", type=Path, default=None)
    ap.add_argument("--dims", type=int, default=3, help="PCA components of the KDE space")
    ap.add_argument("--n-mc", type=int, default=2000, help="Monte Carlo draws per class")
    ap.add_argument("--max-fit", type=int, default=3000, help="frames per class KDE at most")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    repo = Path(__file__).resolve().parents[1]
    if a.out.resolve().is_relative_to(repo):
        ap.error(f"{a.out}: write outside the repository (derived data never enter it)")

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trials = [t for t in read_task(a.task_dir, a.labels, a.labels_path) if t.transcribed]
    for w in caught:
        print(f"warning: {w.message}")
    t_read = time.perf_counter() - t0
    feats = [np.hstack([t.kinematics.arms["left"], t.kinematics.arms["right"]]) for t in trials]

    t1 = time.perf_counter()
    res = distribution_analysis(
        feats,
        [t.gesture for t in trials],
        [t.erroneous for t in trials],
        np.random.default_rng(a.seed),
        labelled=[t.error_labelled for t in trials],
        dims=a.dims,
        n_mc=a.n_mc,
        max_fit=a.max_fit,
    )
    t_jsd = time.perf_counter() - t1
    chain = gesture_chain([t.gesture for t in trials], RATE_HZ)
    t_chain = time.perf_counter() - t1 - t_jsd

    a.out.mkdir(parents=True, exist_ok=True)
    task = a.task_dir.resolve().name
    title = (
        f"{task} ({a.labels} labels, {len(trials)} trials): pairwise JSD (bits) of class KDEs\n"
        f"on the first {a.dims} PCs of the 38 standardised PSM variables "
        f"({100 * res.explained.sum():.0f}% of variance)"
    )
    heat = plot_jsd_heatmap(
        res.matrix,
        res.names,
        res.counts,
        res.small,
        a.out / "jsd.png",
        title=title,
        segments=res.segments,
    )
    graph = plot_markov_graph(
        *chain.as_dicts(),
        a.out / "markov.png",
        title=f"{task}: gesture Markov chain ({len(trials)} transcriptions)",
    )
    t_total = time.perf_counter() - t0

    print(f"{len(trials)} transcribed trials read in {t_read:.1f} s")
    print(f"PCA {a.dims} components keep {np.round(100 * res.explained, 1)} % of the variance")
    print("class            frames  segments small")
    for n, c, s, f in zip(res.names, res.counts, res.segments, res.small, strict=True):
        print(f"{n:16s} {c:6d} {s:9d} {'yes' if f else ''}")
    print("JSD between normal and erroneous frames of each gesture:")
    for g in chain.gestures:
        if f"{g} normal" in res.names and f"{g} erroneous" in res.names:
            print(f"  {g}: {res.pair(f'{g} normal', f'{g} erroneous'):.3f}")
    print(
        f"JSD {len(res.names)}x{len(res.names)} in {t_jsd:.1f} s, chain in {t_chain:.3f} s, "
        f"total {t_total:.1f} s"
    )
    print(f"wrote {heat} and {graph}")
    summary = {
        "names": res.names,
        "counts": res.counts.tolist(),
        "segments": res.segments.tolist(),
        "small": res.small.tolist(),
        "explained": res.explained.tolist(),
        "jsd": [[None if np.isnan(x) else round(float(x), 4) for x in row] for row in res.matrix],
        "chain": {
            "gestures": chain.gestures,
            "transitions": chain.transitions.tolist(),
            "initial": chain.initial.tolist(),
            "mean_duration_s": chain.mean_duration_s.tolist(),
        },
        "seconds": {"read": t_read, "jsd": t_jsd, "chain": t_chain, "total": t_total},
    }
    (a.out / "analysis.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
