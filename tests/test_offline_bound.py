"""benchmarks/context_cache.py --offline: the centred-convolution TCN that bounds what the
causal classifiers can reach (docs/context_prior.md "How far a classifier that sees the
future gets"). Its outputs must see as far ahead as behind, and nothing else may change."""

from __future__ import annotations

import importlib.util
import sys
from argparse import Namespace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from monitors.context import ContextError, TCNGestureClassifier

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


def _one_hot(ys, classes, shift: int = 0) -> list[np.ndarray]:
    idx = {g: i for i, g in enumerate(classes)}
    return [np.eye(len(classes), dtype=np.float32)[[(idx[g] + shift) % 3 for g in y]] for y in ys]


@pytest.mark.parametrize("phase_weight", [0.0, 1.0])
def test_distilled_tcn_is_the_product_tcn_plus_the_teacher_term(phase_weight):
    torch.set_num_threads(1)
    Xs, ys = _trials()
    opts = dict(channels=4, layers=3, epochs=2, val_fraction=0.0, seed=0, chunk=50,
                time_warp=0.1, noise_std=0.05, smooth_weight=0.15)  # fmt: skip
    opts["phase_weight"] = phase_weight
    plain = TCNGestureClassifier(**opts).fit(Xs, ys)
    classes = list(plain.classes_)
    # weight 0: the same pieces, augmentation and random draws as the product's TCN
    zero = _bench().DistilledTCN(0.0, **opts).fit(Xs, ys, soft=_one_hot(ys, classes))
    np.testing.assert_array_equal(zero.predict_proba(Xs[0]), plain.predict_proba(Xs[0]))
    # a teacher that says the next gesture everywhere pulls the student towards it
    wrong = _one_hot(ys, classes, shift=1)
    opts |= dict(epochs=10, lr=2e-2)
    plain = TCNGestureClassifier(**opts).fit(Xs, ys)
    taught = _bench().DistilledTCN(5.0, **opts).fit(Xs, ys, soft=wrong)
    agree = [
        np.mean(m.predict(Xs[0]) == np.array(classes)[wrong[0].argmax(1)]) for m in (plain, taught)
    ]
    assert agree[1] > agree[0] + 0.1
    with pytest.raises(ContextError, match="teacher posteriors"):
        _bench().DistilledTCN(1.0, **opts).fit(Xs, ys, soft=wrong[:-1])


def test_cross_fitted_teachers_never_see_their_trial_and_keep_the_students_columns():
    torch.set_num_threads(1)
    Xs, ys = _trials(n=6)
    ys = [y.astype("<U3") for y in ys]
    ys[0][:10] = "G10"  # a gesture only super-trial 1 has: its own teacher never learns it
    train = [SimpleNamespace(trial=1 + i // 2) for i in range(6)]  # super-trials 1, 1, 2, ...
    a = Namespace(seed=0, smooth=0.15, opts='{"channels": 4, "epochs": 1, "chunk": 0}')
    soft = _bench().cross_fitted(train, Xs, ys, a)
    assert [q.shape for q in soft] == [(len(x), 4) for x in Xs]  # G1 G2 G3 G10 (gesture order)
    np.testing.assert_allclose([q.sum(1) for q in soft], 1.0, atol=1e-5)
    assert not soft[0][:, 3].any() and not soft[1][:, 3].any()  # trials of super-trial 1
    assert soft[2][:, 3].any()  # the teachers of super-trials 2 and 3 learnt G10
    with pytest.raises(ValueError, match="arrays for"):
        _bench().cross_fitted(train[:-1], Xs, ys, a)
