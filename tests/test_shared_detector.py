"""Tests for monitors/detect/shared_detector.py (real torch training on data built here)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from monitors.detect.shared_detector import (
    SharedDetector,
    SharedDetectorError,
    identity_scores,
    platt_fit,
)
from monitors.evaluation.metrics import roc_auc
from monitors.evaluation.safety_metrics import weighted_f1


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three gestures with different base rates and offsets; feature 0 shifts with an error
    in every gesture (in its own units: per-gesture scale); "G3" is rare."""
    rng = np.random.default_rng(seed)
    g = rng.choice(["G1", "G2", "G3"], size=n, p=[0.5, 0.45, 0.05])
    rate = {"G1": 0.1, "G2": 0.5, "G3": 0.3}
    y = rng.random(n) < np.array([rate[k] for k in g])
    scale = np.array([{"G1": 1.0, "G2": 5.0, "G3": 0.2}[k] for k in g])
    offset = np.array([{"G1": 0.0, "G2": 10.0, "G3": -3.0}[k] for k in g])
    x = rng.normal(0, 1, (n, 4))
    x[:, 0] = offset + scale * (x[:, 0] + 1.5 * y)
    return x, g, y


@pytest.mark.parametrize("kind", ["logistic", "mlp"])
def test_learns_within_gesture_signal_and_rare_gesture_borrows(kind: str) -> None:
    x, g, y = _data(4000, 0)
    m = SharedDetector(kind=kind, epochs=150, min_normal=20, seed=0).fit(x, g, y)
    xt, gt, yt = _data(4000, 1)
    p = m.predict_proba(xt, gt)
    assert p.shape == (4000,) and np.all((p > 0) & (p < 1))
    for k in ("G1", "G2", "G3"):
        assert roc_auc(yt[gt == k], p[gt == k]) > 0.8, k  # G3 has ~ 60 erroneous samples
    # no class weighting: the mean output follows each gesture's base rate
    assert p[gt == "G1"].mean() < 0.25 < 0.35 < p[gt == "G2"].mean()


def test_deterministic_with_seed_and_state_round_trip(tmp_path) -> None:
    x, g, y = _data(1500, 2)
    a = SharedDetector(kind="mlp", epochs=60, seed=3).fit(x, g, y)
    b = SharedDetector(kind="mlp", epochs=60, seed=3).fit(x, g, y)
    c = SharedDetector(kind="mlp", epochs=60, seed=4).fit(x, g, y)
    np.testing.assert_array_equal(a.decision_function(x, g), b.decision_function(x, g))
    assert not np.array_equal(a.decision_function(x, g), c.decision_function(x, g))
    a.calibrate(a.decision_function(x, g), g, y)
    tensors, config = a.to_state()
    torch.save(tensors, tmp_path / "w.pt")
    (tmp_path / "c.json").write_text(json.dumps(config))
    back = SharedDetector.from_state(
        torch.load(tmp_path / "w.pt", weights_only=True),
        json.loads((tmp_path / "c.json").read_text()),
    )
    gg = g.copy()
    gg[:5] = "G99"  # a gesture never seen in training: global statistics, no one-hot
    np.testing.assert_array_equal(back.predict_proba(x, gg), a.predict_proba(x, gg))
    with pytest.raises(SharedDetectorError, match="damaged"):
        SharedDetector.from_state({"mean": tensors["mean"]}, config)
    with pytest.raises(SharedDetectorError, match="format"):
        SharedDetector.from_state(tensors, {**config, "format": "x"})


def test_platt_recovers_scaling_keeps_base_rate_and_never_flips() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, 20000)
    y = rng.random(len(z)) < 1 / (1 + np.exp(-(0.5 * z - 1.0)))
    a, b = platt_fit(z, y, shrink=0.0)
    assert a == pytest.approx(0.5, abs=0.05) and b == pytest.approx(-1.0, abs=0.07)
    # a model that ranks backwards gets slope 0: every sample scores the base rate
    y_rev = rng.random(len(z)) < 1 / (1 + np.exp(0.8 * z))
    a, b = platt_fit(z, y_rev, shrink=0.0)
    assert a == 0.0 and 1 / (1 + np.exp(-b)) == pytest.approx(y_rev.mean(), abs=1e-6)
    # per gesture through the detector: calibrated means match each gesture's validation rate
    x, g, yy = _data(3000, 5)
    m = SharedDetector(kind="logistic", epochs=100, seed=0).fit(x, g, yy)
    xv, gv, yv = _data(3000, 6)
    yv = yv | ((gv == "G1") & (np.arange(3000) % 4 == 0))  # validation has more G1 errors
    m.calibrate(m.decision_function(xv, gv), gv, yv)
    p = m.predict_proba(xv, gv)
    for k in ("G1", "G2"):
        assert p[gv == k].mean() == pytest.approx(yv[gv == k].mean(), abs=0.01)


def test_input_errors() -> None:
    x, g, y = _data(200, 0)
    with pytest.raises(SharedDetectorError, match="kind"):
        SharedDetector(kind="svm")
    with pytest.raises(SharedDetectorError, match="need"):
        SharedDetector().fit(x, g[:10], y)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(SharedDetectorError, match="finite"):
        SharedDetector().fit(bad, g, y)
    m = SharedDetector(epochs=2).fit(x, g, y)
    with pytest.raises(SharedDetectorError, match="fitted on 4"):
        m.predict_proba(x[:, :3], g)


def test_identity_scores_and_the_weighted_f1() -> None:
    ident = identity_scores(["a", "a", "b", "b"], np.array([1, 0, 0, 0]), ["b", "a", "c"])
    np.testing.assert_allclose(ident, [0.0, 0.5, 0.25])
    y = np.array([1, 1, 0, 0, 0, 0], bool)
    p = np.array([1, 0, 0, 0, 0, 1], bool)
    # F1(err) = 2*1/(2+2) = 0.5 (support 2); F1(normal) = 2*3/(4+4) = 0.75 (support 4)
    assert weighted_f1(y, p) == pytest.approx((0.5 * 2 + 0.75 * 4) / 6)
