"""The evaluation protocol as cluster tasks: the (seed, fold) trainings, then the held-out
recordings in chunks.

`run_protocols(recs, split, cfg, seeds, ..., cluster)` makes every fold of every seed one
training task of a `twin.cluster.map_tasks` (so the workers stay busy across seeds), then
every chunk of each fold's held-out recordings one evaluation task with that fold's bundle
(five folds on two workers would leave one idle for a whole fold otherwise). The recordings
are sent once per map (`shared=`: each task names its recordings by index), and the results
are merged in fold and chunk order into one `Evaluation` per seed, the same as
`monitors.evaluation.evaluate.run_protocol` gives without a cluster (timings aside). The task
bodies are
module-level so the workers import them by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from monitors.evaluation import evaluate as E
from monitors.learn.recording import Recording
from monitors.learn.splits import folds
from monitors.learn.train import TrainConfig
from twin.cluster import Cluster, TaskFailures, map_tasks

FoldItem = tuple[int, str, tuple[int, ...], tuple[int, ...]]  # seed, fold, train idx, test idx
CHUNK = 16  # held-out recordings per evaluation task


def fold_items(
    recs: Sequence[Recording], split: str, seeds: Sequence[int], k: int = 5,
    max_folds: int | None = None,
) -> list[FoldItem]:  # fmt: skip
    """Every (seed, fold) of the protocol, folds in `monitors.learn.splits.folds` order per seed;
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


def train_task(
    item: FoldItem,
    recs: Sequence[Recording],
    split: str,
    cfg: TrainConfig,
    setups: Sequence[str] = E.SETUPS,
) -> tuple[Any, E.FoldInfo]:
    """One fold of one seed trained: (bundle, the fold's record), as the local loop trains."""
    seed, name, train_idx, test_idx = item
    part = dataclasses.replace(cfg, seed=seed)
    return E.train_fold(name, [recs[i] for i in train_idx], [recs[i] for i in test_idx],
                        split, part, setups)  # fmt: skip


TestItem = tuple[int, str, int, tuple[int, ...], Any, dict]  # seed, fold, chunk, idx, bundle, rates


def heldout_task(item: TestItem, recs: Sequence[Recording], setups: Sequence[str]) -> E.Evaluation:
    """Part of a fold's held-out recordings evaluated with the fold's bundle (an Evaluation
    holding those recordings only)."""
    seed, name, _, idx, bundle, rates = item
    ev = E.Evaluation(seed, tuple(setups))
    E.evaluate_fold(bundle, [recs[i] for i in idx], setups, rates, name, ev)
    return ev


def _chunks(idx: tuple[int, ...], size: int) -> list[tuple[int, ...]]:
    return [idx[i : i + size] for i in range(0, len(idx), size)] or [()]


def merge(evs: Sequence[E.Evaluation], seed: int, setups: Sequence[str]) -> E.Evaluation:
    """Per-fold (or per-chunk) Evaluations, in order -> one seed's Evaluation."""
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
    chunk: int = CHUNK,
) -> dict[int, E.Evaluation]:
    """run_protocol for every seed as two maps of tasks (on `cluster`, or here with None):
    the folds x seeds trainings, then their held-out recordings in chunks of `chunk`, so that
    the workers stay busy when the folds do not divide evenly among them. TaskFailures names
    the trainings or chunks that failed twice."""
    items = fold_items(recs, split, seeds, k, max_folds)
    keys = [f"seed {seed} {name}" for seed, name, _, _ in items]
    shared = {"recs": list(recs)}
    trained = map_tasks(
        train_task, items, keys=keys, cluster=cluster, progress=progress,
        desc="fold trainings", unit="fold",
        shared=shared | {"split": split, "cfg": cfg, "setups": setups},
    )  # fmt: skip
    if trained.failures:
        raise TaskFailures(trained.failures, "fold trainings")
    tests: list[TestItem] = []
    for key, (seed, name, _, test_idx) in zip(keys, items, strict=True):
        bundle, info = trained.results[key]
        for c, idx in enumerate(_chunks(test_idx, chunk)):
            tests.append((seed, name, c, idx, bundle, info.anomaly_rate))
    test_keys = [f"seed {seed} {name} part {c + 1}" for seed, name, c, *_ in tests]
    tested = map_tasks(
        heldout_task, tests, keys=test_keys, cluster=cluster, progress=progress,
        desc="held-out recordings", unit="part", shared=shared | {"setups": setups},
    )  # fmt: skip
    if tested.failures:
        raise TaskFailures(tested.failures, "held-out evaluations")
    per_seed: dict[int, list[E.Evaluation]] = {seed: [] for seed in seeds}
    for key, (seed, *_) in zip(keys, items, strict=True):  # the fold records, in fold order
        info = trained.results[key][1]
        per_seed[seed].append(E.Evaluation(seed, tuple(setups), folds=[info]))
        for tkey, (tseed, tname, *_) in zip(test_keys, tests, strict=True):
            if (tseed, tname) == (seed, info.name):
                per_seed[seed].append(tested.results[tkey])
    return {seed: merge(evs, seed, setups) for seed, evs in per_seed.items()}
