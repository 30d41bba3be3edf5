"""The one cross-validation fold implementation: hold out groups of keys.

Items (JIGSAWS trials, monitor Recordings) carry a key (user, supertrial, source
demonstration); a fold holds out every item whose key is in one group, so that nothing of a
held-out group is trained on. `twin.jigsaws.task` and `monitors.learn.splits` name their folds on
top.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterator, Sequence
from typing import TypeVar

T = TypeVar("T")


def holdout(
    items: Sequence[T], key: Callable[[T], Hashable], held: Sequence[Hashable]
) -> tuple[list[T], list[T]]:
    """(kept, held out): the items whose key is not / is in `held`, in their order."""
    held = set(held)
    return [x for x in items if key(x) not in held], [x for x in items if key(x) in held]


def group_folds(
    items: Sequence[T], key: Callable[[T], Hashable], groups: Sequence[Sequence[Hashable]]
) -> Iterator[tuple[int, list[T], list[T]]]:
    """(fold index, train, test) holding out each group of keys in turn."""
    for i, group in enumerate(groups):
        train, test = holdout(items, key, group)
        yield i, train, test


def one_key_groups(items: Sequence[T], key: Callable[[T], Hashable]) -> list[list[Hashable]]:
    """One group per distinct key, sorted: leave-one-<key>-out."""
    return [[k] for k in sorted({key(x) for x in items})]
