"""Erroneous-gesture detectors: toy separability, no-error gestures, streaming, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monitors.detect.baseline_cnn import (
    DetectorError,
    ErrorDetectors,
    causal_windows,
    feature_names,
    select_features,
    select_sample,
)
from monitors.evaluation.metrics import roc_auc
from twin.kinematics import Twin
from twin.types import ArmJoints, Trajectory

torch.set_num_threads(1)
TINY = dict(window=5, conv=(16, 8), dense=(8, 4), epochs=25, lr=1e-2, batch_size=128, seed=0)


def toy_trial(rng: np.random.Generator, n: int = 240, f: int = 4):
    """G1 has an erroneous stretch (feature 0 shifted by +3); G2 never errs."""
    g = np.where(np.arange(n) < n // 2, "G1", "G2")
    x = rng.normal(size=(n, f)).astype(np.float32)
    y = np.zeros(n, bool)
    s = int(rng.integers(10, n // 2 - 40))
    y[s : s + 30] = True
    x[y, 0] += 3.0
    return x, y, g


def toy(seed: int, trials: int):
    rng = np.random.default_rng(seed)
    return [list(v) for v in zip(*[toy_trial(rng) for _ in range(trials)], strict=True)]


@pytest.fixture(scope="module")
def fitted() -> ErrorDetectors:
    X, Y, G = toy(0, 6)
    return ErrorDetectors(**TINY).fit(X, Y, G, feature_names=["a", "b", "c", "d"])


def test_detector_separates_toy_data(fitted):
    X, Y, G = toy(1, 3)
    P = fitted.predict_proba(X, G)
    g1 = [g == "G1" for g in G]
    auc = roc_auc(
        [y[m] for y, m in zip(Y, g1, strict=True)], [p[m] for p, m in zip(P, g1, strict=True)]
    )
    assert auc > 0.95
    assert fitted.history_["G1"]["detector"] and fitted.history_["G1"]["n_pos"] == 180


def test_gesture_without_errors_gets_no_detector_and_reports_zero(fitted):
    assert set(fitted.models_) == {"G1"} and fitted.constant_ == {"G2": 0.0}
    X, _, G = toy(1, 2)
    X[0][G[0] == "G2"] += 10.0  # whatever G2 looks like, it reports safe
    P = fitted.predict_proba(X, G)
    assert all((p[g == "G2"] == 0).all() for p, g in zip(P, G, strict=True))
    st = fitted.stream()
    assert st.step(X[0][-1], "G2") == 0.0 and st.step(X[0][-1], "G9") == 0.0


def test_non_context_baseline_is_one_classifier(fitted):
    X, Y, G = toy(0, 6)
    base = ErrorDetectors(**TINY, context=False).fit(X, Y)
    assert list(base.models_) == ["*"] and base.constant_ == {}
    Xt, Yt, Gt = toy(1, 3)
    p = base.predict_proba(Xt)
    assert roc_auc(Yt, p) > 0.9
    np.testing.assert_array_equal(base.predict_proba(Xt, Gt)[0], p[0])  # gestures ignored


def test_windows_are_causal(fitted):
    X, _, G = toy(2, 1)
    x = X[0].copy()
    p = fitted.predict_proba(x, G[0])
    x[60:] += 5.0  # change the future of sample 59
    q = fitted.predict_proba(x, G[0])
    np.testing.assert_array_equal(p[:60], q[:60])
    assert not np.allclose(p[60:65], q[60:65])
    w = causal_windows(np.arange(6.0)[:, None], 3)[:, :, 0]
    np.testing.assert_array_equal(w[:3], [[0, 0, 0], [0, 0, 1], [0, 1, 2]])


def test_window_input_fit():
    X, Y, G = toy(0, 4)
    W = np.concatenate([causal_windows(x, 5) for x in X])
    det = ErrorDetectors(**TINY).fit(W, np.concatenate(Y), np.concatenate(G))
    Xt, Yt, Gt = toy(1, 2)
    P = det.predict_proba(np.concatenate([causal_windows(x, 5) for x in Xt]), np.concatenate(Gt))
    m = np.concatenate(Gt) == "G1"
    assert roc_auc(np.concatenate(Yt)[m], P[m]) > 0.95


def test_save_load_weights_only_gives_identical_outputs(fitted, tmp_path):
    js, pt = fitted.save(tmp_path)
    state = torch.load(pt, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    loaded = ErrorDetectors.load(tmp_path)
    X, _, G = toy(3, 2)
    for a, b in zip(fitted.predict_proba(X, G), loaded.predict_proba(X, G), strict=True):
        np.testing.assert_array_equal(a, b)
    assert loaded.feature_names_ == ["a", "b", "c", "d"] and loaded.gestures_ == ["G1", "G2"]


def test_onnx_export_agrees(fitted, tmp_path):
    fitted.save(tmp_path)
    files = fitted.export_onnx(tmp_path)
    assert set(files) == {"G1"}
    onnx = ErrorDetectors.load(tmp_path, backend="onnx")
    X, _, G = toy(3, 1)
    np.testing.assert_allclose(
        onnx.predict_proba(X[0], G[0], backend="onnx"), fitted.predict_proba(X[0], G[0]), atol=1e-5
    )
    assert onnx.stream("onnx").step(X[0][0], "G1") == pytest.approx(
        fitted.predict_proba(X[0], G[0])[0], abs=1e-5
    )


def test_bad_input_raises_clearly(fitted, tmp_path):
    X, Y, G = toy(0, 2)
    with pytest.raises(DetectorError, match="trial 0: 3 features, the detectors were fit on 4"):
        fitted.predict_proba([X[0][:, :3]], [G[0]])
    bad = X[1].copy()
    bad[17, 2] = np.nan
    with pytest.raises(DetectorError, match="trial 1, sample 17: non-finite"):
        fitted.predict_proba([X[0], bad], G)
    with pytest.raises(DetectorError, match="trial 0: .* labels for 240 samples"):
        ErrorDetectors(**TINY).fit([X[0]], [Y[0][:-1]], [G[0]])
    with pytest.raises(DetectorError, match="0/1"):
        ErrorDetectors(**TINY).fit([X[0]], [Y[0] * 2.0], [G[0]])
    with pytest.raises(DetectorError, match="need the gesture labels"):
        ErrorDetectors(**TINY).fit(X, Y)
    with pytest.raises(DetectorError, match="2 trials but 1 label"):
        ErrorDetectors(**TINY).fit(X, Y[:1], G)
    with pytest.raises(DetectorError, match="not fitted"):
        ErrorDetectors().predict_proba(X[0], G[0])
    with pytest.raises(DetectorError, match=r"step: \(3,\) features"):
        fitted.stream().step(np.zeros(3), "G1")
    with pytest.raises(DetectorError, match="no such file"):
        ErrorDetectors.load(tmp_path)
    fitted.save(tmp_path)
    (tmp_path / "detectors.pt").write_bytes(b"not a torch file")
    with pytest.raises(DetectorError, match="cannot load weights"):
        ErrorDetectors.load(tmp_path)
    small = ErrorDetectors(**(TINY | {"conv": (4, 4)})).fit([X[0]], [Y[0]], [G[0]])
    torch.save(small.state_dict(), tmp_path / "detectors.pt")
    with pytest.raises(DetectorError, match="weights of detector 'G1' do not fit"):
        ErrorDetectors.load(tmp_path)


# ---- feature groups ---------------------------------------------------------------------------


def _kin_traj():
    t = np.arange(20) / 30.0
    q = np.tile([0.1, 0.2, 0.1, 0.3, 0.1, 0.2], (20, 1)) + 0.01 * t[:, None]
    arms = {
        a: ArmJoints("dvrk_psm", q + k, np.full(20, 0.3)) for k, a in enumerate(["left", "right"])
    }
    traj = Trajectory(t, arms)
    return Twin(traj.robots()).run(traj), traj


def test_feature_groups_select_the_right_columns():
    kin, traj = _kin_traj()
    x = select_features(kin, "GC", ["left", "right"])  # canonical order: C then G
    names = feature_names("GC", ["left", "right"])
    assert names[:4] == ["left.x", "left.y", "left.z", "left.grasper"] and x.shape == (20, 8)
    np.testing.assert_allclose(x[:, :3], kin.arms["left"][:, :3].astype(np.float32))
    full = select_features(kin, "CRGVJ", ["left", "right"], traj)
    assert full.shape[1] == len(feature_names("CRGVJ", ["left", "right"], 6)) == 50
    np.testing.assert_allclose(full[:, 19:25], traj.arms["left"].q.astype(np.float32))
    one = select_sample(
        {a: kin.arms[a][7] for a in kin.arms}, "CRGVJ", ["left", "right"],
        {a: traj.arms[a].q[7] for a in traj.arms},
    )  # fmt: skip
    np.testing.assert_array_equal(one, full[7])
    with pytest.raises(DetectorError, match="group J needs the joint stream"):
        select_features(kin, "CJ", ["left"])
    with pytest.raises(DetectorError, match="feature groups 'CX'"):
        select_features(kin, "CX")
