"""Nearest-reference scores: how the current gesture compares with normal executions of it.

After the idea of Li, Hutchinson and Alemzadeh (ICRA 2022, a comparison with normal
demonstrations of the same gesture), without DTW: every normal training segment of a gesture
is a reference trajectory of "since the gesture began" features (path, jaw cycles, distance
from the start, ...). At a tick that is e seconds into a gesture, each reference is read at
the same elapsed time (or at its end, if it was shorter), and the distance of the current
features to it is taken in units of that gesture's normal spread. Two columns per tick:
log(1 + mean distance to the k nearest references) and the share of the gesture's normal
references that had already ended by e (one minus the empirical survival of normal
durations). Segments are recovered from the features themselves: a new one starts where the
gesture changes or the elapsed time does not grow.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

REF_COLS = (
    "left.path",
    "right.path",
    "left.jaw_cycles",
    "right.jaw_cycles",
    "left.d0",
    "right.d0",
    "lr.dist_rel",
)


def segment_ids(elapsed: np.ndarray, gesture: np.ndarray) -> np.ndarray:
    """Segment index of each sample of a stacked set (resets: gesture change, elapsed drop)."""
    new = np.r_[True, (gesture[1:] != gesture[:-1]) | (elapsed[1:] <= elapsed[:-1])]
    return np.cumsum(new) - 1


class NearestReference:
    """Distances to normal reference segments of the same gesture (see the module doc)."""

    def __init__(self, names: Sequence[str], columns: Sequence[str] = REF_COLS, k: int = 3):
        self.k = k
        self._e = list(names).index("elapsed_s")
        self._cols = [list(names).index(c) for c in columns]

    def fit(self, x: np.ndarray, gesture: np.ndarray, y: np.ndarray) -> NearestReference:
        gesture, y = np.asarray(gesture).astype(str), np.asarray(y, bool)
        e, f = x[:, self._e], x[:, self._cols].astype(np.float64)
        seg = segment_ids(e, gesture)
        self.refs_: dict[str, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        self.scale_: dict[str, np.ndarray] = {}
        for g in np.unique(gesture):
            m = (gesture == g) & ~y
            if m.sum() < 2:
                continue
            self.scale_[g] = np.maximum(f[m].std(0), 1e-6)
            refs = []
            for s in np.unique(seg[m]):
                r = seg == s
                if not y[r].any():
                    refs.append((int(s), e[r], f[r]))
            self.refs_[g] = refs
        self._seg = seg
        return self

    def transform(self, x: np.ndarray, gesture: np.ndarray, own: np.ndarray | None = None):
        """[N, 2] columns; `own` (segment ids of the fit data) leaves each sample's own
        segment out of its references (scores of the training samples themselves)."""
        gesture = np.asarray(gesture).astype(str)
        e, f = x[:, self._e], x[:, self._cols].astype(np.float64)
        out = np.zeros((len(x), 2))
        for g, refs in self.refs_.items():
            m = np.flatnonzero(gesture == g)
            if not len(m) or not refs:
                continue
            d = np.full((len(m), len(refs)), np.inf)
            ended = np.zeros((len(m), len(refs)))
            for j, (s, re_, rf) in enumerate(refs):
                at = np.clip(np.searchsorted(re_, e[m], side="right") - 1, 0, len(re_) - 1)
                d[:, j] = np.sqrt((((f[m] - rf[at]) / self.scale_[g]) ** 2).sum(1))
                ended[:, j] = e[m] > re_[-1]
                if own is not None:
                    mine = own[m] == s
                    d[mine, j], ended[mine, j] = np.inf, np.nan
            k = min(self.k, len(refs))
            near = np.sort(d, axis=1)[:, :k]
            near = np.where(np.isfinite(near), near, np.nan)
            out[m, 0] = np.log1p(np.nan_to_num(np.nanmean(near, axis=1), nan=0.0))
            out[m, 1] = np.nan_to_num(np.nanmean(ended, axis=1), nan=0.0)
        return out

    def fit_transform(self, x: np.ndarray, gesture: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.fit(x, gesture, y).transform(x, gesture, own=self._seg)
