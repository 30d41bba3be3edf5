"""The evaluation protocol as cluster tasks: the (seed, fold) trainings, and the held-out
recordings of each fold in chunks.

`run_protocols(recs, split, cfg, seeds, ..., cluster)` makes every fold of every seed one
training task and every chunk of its held-out recordings one evaluation task with that fold's
bundle, chained (`twin.cluster.map_chained`): a fold's chunks start as soon as its training
has finished, so a worker that is done training takes up held-out recordings while the last
folds still train (five folds on two workers would leave one idle for a whole fold
otherwise), and the trainings of every seed keep the workers busy. The recordings are sent
once (`shared=`: each task names its recordings by index), and the results are merged in fold
and chunk order into one `Evaluation` per seed, the same as `monitors.evaluate.run_protocol`
gives without a cluster (timings aside). The task bodies are module-level so the workers
import them by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from monitors import evaluate as E
from monitors.data import Recording
from monitors.splits import folds
from monitors.train import TrainConfig
from twin.cluster import Cluster, TaskFailures, map_chained

FoldItem = tuple[int, str, tuple[int, ...], tuple[int, ...]]  # seed, fold, train idx, test idx
CHUNK = 16  # held-out recordings per evaluation task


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


def train_task(
    item: FoldItem, recs: Sequence[Recording], split: str, cfg: TrainConfig
) -> tuple[Any, E.FoldInfo]:
    """One fold of one seed trained: (bundle, the fold's record), as the local loop trains."""
    seed, name, train_idx, test_idx = item
    part = dataclasses.replace(cfg, seed=seed)
    return E.train_fold(name, [recs[i] for i in train_idx], [recs[i] for i in test_idx],
                        split, part)  # fmt: skip


TestItem = tuple[int, str, int, tuple[int, ...]]  # seed, fold, chunk, recording indices


def heldout_task(
    item: TestItem,
    trained: tuple[Any, E.FoldInfo],
    recs: Sequence[Recording],
    setups: Sequence[str],
) -> E.Evaluation:
    """Part of a fold's held-out recordings evaluated with the fold's bundle (`trained`, its
    training task's result): an Evaluation holding those recordings only."""
    seed, name, _, idx = item
    bundle, info = trained
    ev = E.Evaluation(seed, tuple(setups))
    E.evaluate_fold(bundle, [recs[i] for i in idx], setups, info.anomaly_rate, name, ev)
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
    """run_protocol for every seed as chained tasks (on `cluster`, or here with None): the
    folds x seeds trainings, each followed by its held-out recordings in chunks of `chunk`, so
    that the workers stay busy when the folds do not divide evenly among them. TaskFailures
    names the trainings, else the chunks, that failed twice."""
    items = fold_items(recs, split, seeds, k, max_folds)
    keys = [f"seed {seed} {name}" for seed, name, _, _ in items]
    tests = [
        [(seed, name, c, idx) for c, idx in enumerate(_chunks(test_idx, chunk))]
        for seed, name, _, test_idx in items
    ]
    test_keys = [
        [f"{key} part {c + 1}" for *_, c, _ in parts]
        for key, parts in zip(keys, tests, strict=True)
    ]
    shared = {"recs": list(recs)}
    trained, tested = map_chained(
        train_task, items, heldout_task, tests, keys=keys, child_keys=test_keys,
        cluster=cluster, shared=shared | {"split": split, "cfg": cfg},
        then_shared=shared | {"setups": setups}, progress=progress,
        desc="fold trainings and held-out parts", unit="task",
    )  # fmt: skip
    if trained.failures:
        raise TaskFailures(trained.failures, "fold trainings")
    if tested.failures:
        raise TaskFailures(tested.failures, "held-out evaluations")
    per_seed: dict[int, list[E.Evaluation]] = {seed: [] for seed in seeds}
    for key, (seed, *_), parts in zip(keys, items, test_keys, strict=True):  # in fold order
        per_seed[seed].append(E.Evaluation(seed, tuple(setups), folds=[trained.results[key][1]]))
        per_seed[seed].extend(tested.results[k] for k in parts)
    return {seed: merge(evs, seed, setups) for seed, evs in per_seed.items()}
