"""The evaluation protocol as cluster tasks: one task per (seed, fold) training.

`run_protocols(recs, split, cfg, seeds, ..., cluster)` makes every fold of every seed one
task of a single `twin.cluster.map_tasks` (so the workers stay busy across seeds), sends the
recordings once (`shared=`: each task names its training and held-out recordings by index)
and merges the per-fold results in fold order into one `Evaluation` per seed, the same as
`monitors.evaluate.run_protocol` gives without a cluster (timings aside: each task trains
on its own worker). `fold_task` is the body of the local per-fold loop, module-level so the
workers import it by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from monitors import evaluate as E
from monitors.data import Recording
from monitors.splits import folds
from monitors.train import TrainConfig
from twin.cluster import Cluster, TaskFailures, map_tasks

FoldItem = tuple[int, str, tuple[int, ...], tuple[int, ...]]  # seed, fold, train idx, test idx


def fold_items(
    recs: Sequence[Recording], split: str, seeds: Sequence[int], k: int = 5,
    max_folds: int | None = None,
) -> list[FoldItem]:  # fmt: skip
    """Every (seed, fold) of the protocol, folds in `monitors.splits.folds` order per seed;
    recordings by their index in `recs`."""
    index = {id(r): i for i, r in enumerate(recs)}
    parts = list(folds(recs, split, k))
    if max_folds:
        parts = parts[:max_folds]
    return [
        (seed, name, tuple(index[id(r)] for r in tr), tuple(index[id(r)] for r in te))
        for seed in seeds
        for name, tr, te in parts
    ]


def fold_task(
    item: FoldItem,
    recs: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    setups: Sequence[str],
) -> E.Evaluation:
    """One fold of one seed: validation split, training, held-out evaluation (as the local
    loop of run_protocol), returned as an Evaluation holding that fold only."""
    seed, name, train_idx, test_idx = item
    ev = E.Evaluation(seed, tuple(setups))
    part = dataclasses.replace(cfg, seed=seed)
    E.evaluate_one_fold(ev, name, [recs[i] for i in train_idx], [recs[i] for i in test_idx],
                        split, part)  # fmt: skip
    return ev


def merge(evs: Sequence[E.Evaluation], seed: int, setups: Sequence[str]) -> E.Evaluation:
    """Per-fold Evaluations (in fold order) -> one seed's Evaluation."""
    out = E.Evaluation(seed, tuple(setups))
    for ev in evs:
        out.truths.extend(ev.truths)
        out.folds.extend(ev.folds)
        for setup, outputs in ev.outputs.items():
            out.outputs.setdefault(setup, []).extend(outputs)
    return out


def run_protocols(
    recs: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    seeds: Sequence[int],
    setups: Sequence[str] = E.SETUPS,
    k: int = 5,
    max_folds: int | None = None,
    progress: bool = False,
    cluster: Cluster | None = None,
) -> dict[int, E.Evaluation]:
    """run_protocol for every seed, folds x seeds as one map of tasks (on `cluster`, or here
    with None). TaskFailures names the (seed, fold) trainings that failed twice."""
    items = fold_items(recs, split, seeds, k, max_folds)
    keys = [f"seed {seed} {name}" for seed, name, _, _ in items]
    mapped = map_tasks(
        fold_task, items, keys=keys, cluster=cluster, progress=progress, desc="fold trainings",
        unit="fold", shared={"recs": list(recs), "split": split, "cfg": cfg, "setups": setups},
    )  # fmt: skip
    if mapped.failures:
        raise TaskFailures(mapped.failures, "fold trainings")
    per_seed: dict[int, list[E.Evaluation]] = {seed: [] for seed in seeds}
    for key, (seed, *_) in zip(keys, items, strict=True):  # the items' (fold) order
        per_seed[seed].append(mapped.results[key])
    return {seed: merge(evs, seed, setups) for seed, evs in per_seed.items()}
