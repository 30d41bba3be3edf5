"""Cross-validation splits over Recordings, so that nothing seen in training is tested.

- `loso`: leave one supertrial out (JIGSAWS): fold k holds out trial k of every user;
- `louo`: leave one user (subject) out;
- `kfold`: k folds by fault-free source demonstration (simulated campaigns): a
  demonstration and all its injected variants stay on one side.
`validation_split` takes a validation group out of a training set the same way (for early
stopping and alarm thresholds), so the held-out fold is never used for any choice. The
holding-out itself is `twin.folds` (shared with `twin.jigsaws.task`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from monitors.learn.recording import DataError, Recording
from twin.folds import group_folds, holdout

KINDS = ("loso", "louo", "kfold")


def _key(rec: Recording, kind: str) -> str:
    if kind == "loso":
        return f"trial {rec.trial}"
    if kind == "louo":
        return f"user {rec.subject}"
    return rec.source or rec.name


def _groups(recs: Sequence[Recording], kind: str, k: int) -> list[list[str]]:
    """The fold groups: one key per fold for loso/louo, k bins of source keys for kfold."""
    if kind not in KINDS:
        raise DataError(f"unknown split {kind!r} (one of {', '.join(KINDS)})")
    keys = sorted({_key(r, kind) for r in recs})
    if kind != "kfold":
        return [[key] for key in keys]
    k = min(k, len(keys))
    return [keys[i::k] for i in range(k)]


def folds(
    recs: Sequence[Recording], kind: str, k: int = 5
) -> Iterator[tuple[str, list[Recording], list[Recording]]]:
    """(fold name, train, test) for every fold of the split."""
    groups = _groups(recs, kind, k)
    if len(groups) < 2:
        raise DataError(f"split {kind!r} needs at least 2 groups, the data has {len(groups)}")
    for i, train, test in group_folds(recs, lambda r: _key(r, kind), groups):
        name = groups[i][0] if kind != "kfold" else f"fold {i + 1}/{len(groups)}"
        yield name.replace(" ", "-"), train, test


def validation_split(
    recs: Sequence[Recording], kind: str, k: int = 5
) -> tuple[list[Recording], list[Recording]]:
    """(fit, validation): the last group of the split held out of a training set."""
    groups = _groups(recs, kind, k)
    if len(groups) < 2:
        return list(recs), []  # nothing to hold out: train() says so
    return holdout(recs, lambda r: _key(r, kind), groups[-1])
