"""The shared detector as a monitor part: inner-fold selection and calibration on built
streams, streaming equals batch, model files round-trip (weights_only) and fail clearly."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.detect.shared_detector import SharedDetectorError
from monitors.detect.shared_training import (
    GRID,
    GestureDetector,
    _group_keys,
    fit_gesture_detector,
    has_gesture_arms,
)
from monitors.evaluation.metrics import roc_auc
from twin.types import N_KIN

RATE = 10.0
SMALL_GRID = {k: GRID[k] for k in ("logistic-compact", "logistic-all")}


def _trial(seed: int):
    """One stream of ticks: gestures G1..G3 in turn; erroneous segments run 2-3x longer."""
    rng = np.random.default_rng(seed)
    gs, ys = [], []
    for k in range(12):
        bad = rng.random() < 0.35
        n = int(rng.integers(25, 40) if bad else rng.integers(8, 16))
        gs += [f"G{k % 3 + 1}"] * n
        ys += [bad] * n
    n = len(gs)
    arms = {a: np.cumsum(rng.normal(0, 0.01, (n, N_KIN)), axis=0) for a in ("left", "right")}
    return arms, np.array(gs), np.array(ys)


@pytest.fixture(scope="module")
def fitted():
    trials = [_trial(s) for s in range(8)]
    names = [f"task_T{s % 4 + 1}" for s in range(8)]
    det, info = fit_gesture_detector(
        [t[0] for t in trials], [t[1] for t in trials], [t[2] for t in trials], names, RATE,
        seed=0, grid=SMALL_GRID,
    )  # fmt: skip
    return det, info


def test_selects_on_inner_folds_and_calibrates_per_gesture(fitted):
    det, info = fitted
    assert info["inner_folds"] == 4 and info["chosen"] in SMALL_GRID
    assert set(info["inner_scores"]) == set(SMALL_GRID)
    assert set(det.model.calib_) == {"G1", "G2", "G3"}
    arms, g, y = _trial(100)
    p = det.predict_ticks(arms, g)
    assert p.shape == y.shape and np.all((p > 0) & (p < 1))
    assert roc_auc(y, p) > 0.75  # "this gesture is taking long" is learnable
    for k in ("G1", "G2", "G3"):
        m = g == k
        if y[m].any() and not y[m].all():
            assert roc_auc(y[m], p[m]) > 0.6, k


def test_stream_equals_batch_and_files_round_trip(fitted, tmp_path):
    det = fitted[0]
    arms, g, _ = _trial(101)
    batch = det.predict_ticks(arms, g)
    st = det.stream()
    streamed = [st.step({a: arms[a][i] for a in arms}, g[i]) for i in range(len(g))]
    np.testing.assert_allclose(streamed, batch, atol=1e-5)
    det.save(tmp_path)
    loaded = GestureDetector.load(tmp_path)  # torch.load(weights_only=True) inside
    np.testing.assert_array_equal(loaded.predict_ticks(arms, g), batch)
    (tmp_path / "shared_detector.json").write_text("{not json")
    with pytest.raises(SharedDetectorError, match="damaged"):
        GestureDetector.load(tmp_path)


def test_mlp_stream_equals_batch():
    from monitors.detect.detector_inputs import gesture_features
    from monitors.detect.shared_detector import SharedDetector

    arms, g, y = _trial(5)
    x = gesture_features(arms, g, GestureDetector(None, None, RATE).feature_config)
    det = GestureDetector(SharedDetector(kind="mlp", epochs=20).fit(x, g, y), None, RATE)
    st = det.stream()
    streamed = [st.step({a: arms[a][i] for a in arms}, g[i]) for i in range(len(g))]
    np.testing.assert_allclose(streamed, det.predict_ticks(arms, g), atol=1e-5)


def test_inner_groups_and_arm_check():
    keys = _group_keys(["Needle_Passing_B001", "Needle_Passing_C001", "Needle_Passing_B002"])
    assert keys[0] == keys[1] != keys[2]  # the super-trial is the group
    assert len(set(_group_keys([f"r{i}x" for i in range(9)]).tolist())) == 4
    assert has_gesture_arms(("left", "right")) and not has_gesture_arms(("psm1",))
