"""benchmarks/context_cache.py --offline: the centred-convolution TCN that bounds what the
causal classifiers can reach (docs/context_prior.md "How far a classifier that sees the
future gets"). Its outputs must see as far ahead as behind, and nothing else may change."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from monitors.context.classifier import ContextError, TCNGestureClassifier

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "context_cache.py"


def _bench():
    if "context_cache" not in sys.modules:
        spec = importlib.util.spec_from_file_location("context_cache", _PATH)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["context_cache"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["context_cache"]


def _trials(n: int = 4, length: int = 120):
    rng = np.random.default_rng(3)
    ys = [np.repeat(np.array(["G1", "G2", "G3"]), length // 3) for _ in range(n)]
    Xs = [rng.normal(0, 1, (length, 5)).astype(np.float32) for _ in range(n)]
    for x in Xs:  # gesture k lifts feature k
        x[np.arange(length), np.arange(length) // (length // 3)] += 2.0
    return Xs, ys


def _changed_by_one_input(model, x: np.ndarray, t: int) -> np.ndarray:
    p = model.predict_proba(x)
    x = x.copy()
    x[t] += 10.0
    return np.flatnonzero(np.abs(model.predict_proba(x) - p).max(axis=1) > 0)


def test_offline_tcn_sees_as_far_ahead_as_behind():
    torch.set_num_threads(1)
    Xs, ys = _trials()
    opts = dict(channels=4, layers=3, epochs=1, val_fraction=0.0, seed=0)
    offline = _bench().OfflineTCN(**opts).fit(Xs, ys)
    causal = TCNGestureClassifier(**opts).fit(Xs, ys)
    half = (offline.receptive_field - 1) // 2  # 1 + 2 (1 + 2 + 4) = 15 samples: 7 each side
    # (a unit a ReLU zeroes can cut the farthest taps: inside the field, not at its edge)
    changed = _changed_by_one_input(offline, Xs[0], 50)
    assert half == 7 and 50 - half <= changed.min() < 50 < changed.max() <= 50 + half
    changed = _changed_by_one_input(causal, Xs[0], 50)  # the product's stays causal
    assert changed.min() == 50 and changed.max() <= 50 + 2 * half
    for run_tick_by_tick in (offline.stream, lambda: offline.save("unused")):
        with pytest.raises(ContextError, match="offline classifier"):
            run_tick_by_tick()
    with pytest.raises(ContextError, match="odd kernel"):
        _bench().OfflineTCN(**opts, kernel=2).fit(Xs, ys)


def test_make_tcn_builds_the_preset_either_way():
    bench = _bench()
    assert type(bench.make_tcn(0)) is TCNGestureClassifier
    off = bench.make_tcn(0, offline=True, channels=96)
    assert isinstance(off, bench.OfflineTCN) and off.channels == 96 and off.layers == 6
