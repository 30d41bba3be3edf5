"""Tests of the context estimator: causal gesture classifiers, streaming, persistence, Markov
prior and the feature function, on small synthetic data built here (tiny models, seconds)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monitors.context.classifier import (
    ContextError,
    GestureEnsemble,
    LSTMGestureClassifier,
    NumpyTCNStream,
    OnnxStream,
    TCNGestureClassifier,
    _segment_phase,
    load_classifier,
)
from monitors.context.classifier_inputs import (
    FeatureConfig,
    FeatureError,
    FeatureStream,
    feature_names,
    features,
)
from monitors.context.markov import MarkovError, MarkovPrior
from twin.types import Kinematics

torch.set_num_threads(1)
F_IN = 5


def synthetic(rng: np.random.Generator, n_trials: int, seg: int = 25):
    """Trials of 8 gesture segments; gesture k lifts feature k (separable), some "" frames."""
    Xs, ys = [], []
    for _ in range(n_trials):
        g = np.repeat(rng.integers(0, 3, 8), seg)
        x = rng.normal(0.0, 0.3, (len(g), F_IN)).astype(np.float32)
        x[np.arange(len(g)), g] += 2.0
        y = np.array([f"G{k + 1}" for k in g])
        y[:5] = ""
        Xs.append(x)
        ys.append(y)
    return Xs, ys


def tiny(kind: str, **kw):
    common = dict(epochs=20, lr=2e-2, lr_step=10, batch_size=4, dropout=0.0, seed=0) | kw
    if kind == "lstm":
        return LSTMGestureClassifier(hidden=(16, 8), dense=8, **common)
    return TCNGestureClassifier(channels=8, layers=4, stages=2, **common)


@pytest.fixture(scope="module", params=["lstm", "tcn"])
def fitted(request):
    rng = np.random.default_rng(1)
    Xs, ys = synthetic(rng, 8)
    model = tiny(request.param).fit(Xs, ys)
    Xt, yt = synthetic(rng, 2)
    return model, Xt, yt


def test_fit_reaches_high_accuracy_on_separable_data(fitted):
    model, Xt, yt = fitted
    lab = yt[0] != ""
    assert list(model.classes_) == ["G1", "G2", "G3"]
    assert np.mean(model.predict(Xt[0])[lab] == yt[0][lab]) > 0.9
    assert model.history_ and "val_acc" in model.history_[0]
    p = model.predict_proba(Xt[0])
    assert p.shape == (len(Xt[0]), 3)
    assert np.allclose(p.sum(axis=1), 1.0, atol=1e-5)


def test_future_inputs_do_not_change_past_outputs(fitted):
    model, Xt, _ = fitted
    x = Xt[0]
    changed = x.copy()
    changed[120:] = np.random.default_rng(5).normal(0, 3, changed[120:].shape)
    p, q = model.predict_proba(x), model.predict_proba(changed)
    assert np.array_equal(p[:120], q[:120])
    assert np.abs(p[120:] - q[120:]).max() > 1e-3  # the change does reach the future


def test_stream_equals_batch(fitted):
    model, Xt, _ = fitted
    p = model.predict_proba(Xt[1])
    s = model.stream()
    assert np.abs(np.stack([s.step(x) for x in Xt[1]]) - p).max() < 1e-5
    s.reset()
    assert np.abs(s.step(Xt[1][0]) - p[0]).max() < 1e-5


def test_onnx_stream_equals_batch(fitted, tmp_path):
    model, Xt, _ = fitted
    o = OnnxStream(model.export_onnx(tmp_path / "step.onnx"))
    p = model.predict_proba(Xt[1][:60])
    assert np.abs(np.stack([o.step(x) for x in Xt[1][:60]]) - p).max() < 1e-5


def test_numpy_stream_equals_batch(fitted):
    model, Xt, _ = fitted
    s = model.stream("fast")
    if not isinstance(s, NumpyTCNStream):
        pytest.skip("numpy streaming is for the TCN")
    p = model.predict_proba(Xt[1][:60])
    assert np.abs(np.stack([s.step(x) for x in Xt[1][:60]]) - p).max() < 1e-5
    s.reset()
    assert np.abs(s.step(Xt[1][0]) - p[0]).max() < 1e-5


def test_save_load_roundtrip_weights_only(fitted, tmp_path):
    model, Xt, _ = fitted
    jp, pp = model.save(tmp_path / "ctx")
    assert torch.load(pp, weights_only=True)  # tensors only, nothing to unpickle
    back = load_classifier(tmp_path / "ctx")
    assert type(back) is type(model) and list(back.classes_) == list(model.classes_)
    assert np.array_equal(back.predict_proba(Xt[0]), model.predict_proba(Xt[0]))
    assert back.get_params() == model.get_params()


def test_bad_input_raises_clear_error(fitted, tmp_path):
    model, Xt, _ = fitted
    with pytest.raises(ContextError, match="6 features, model expects 5"):
        model.predict_proba(np.zeros((10, 6), np.float32))
    bad = Xt[0].copy()
    bad[7, 2] = np.nan
    with pytest.raises(ContextError, match="non-finite feature 2 at sample 7"):
        model.predict_proba(bad)
    with pytest.raises(ContextError, match="features"):
        model.stream().step(np.zeros(4))
    with pytest.raises(ContextError, match="missing"):
        load_classifier(tmp_path / "nothing")
    with pytest.raises(ContextError, match="trial 1"):
        tiny("tcn").fit([Xt[0], Xt[0][:, :3]], [np.array(["G1"] * len(Xt[0]))] * 2)


def test_ensemble_streams_saves_and_loads(tmp_path):
    rng = np.random.default_rng(6)
    Xs, ys = synthetic(rng, 6)
    ens = GestureEnsemble([tiny("tcn", seed=0), tiny("lstm", seed=1)]).fit(Xs, ys)
    x = Xs[0]
    p = ens.predict_proba(x)
    parts = [m.predict_proba(x) for m in ens.members]
    assert np.allclose(p, (parts[0] + parts[1]) / 2)
    s = ens.stream()
    assert np.abs(np.stack([s.step(v) for v in x]) - p).max() < 1e-5
    ens.save(tmp_path / "ens")
    back = load_classifier(tmp_path / "ens.json")
    assert isinstance(back, GestureEnsemble)
    assert np.array_equal(back.predict_proba(x), p)


def test_no_validation_fraction_trains_every_epoch_on_every_trial():
    # the jigsaws-30hz preset's setting: no early stopping, the last epoch's weights
    rng = np.random.default_rng(3)
    Xs, ys = synthetic(rng, 6)
    m = tiny("tcn", epochs=5, val_fraction=0.0, patience=0).fit(Xs, ys)
    assert m.val_groups_ == [] and len(m.history_) == 5
    assert all("val_acc" not in h for h in m.history_)
    held = tiny("tcn", epochs=5, patience=0).fit(Xs, ys)  # 15 % of 6 trials: one held out
    assert len(held.val_groups_) == 1 and "val_acc" in held.history_[0]
    assert not np.allclose(m.predict_proba(Xs[0]), held.predict_proba(Xs[0]))


def test_segment_phase_runs_from_0_to_1_within_each_run():
    y = np.array([-1, -1, 0, 0, 0, 1, 2, 2])
    assert np.allclose(_segment_phase(y), [0, 1, 0, 0.5, 1, 0, 0, 1])


def test_phase_head_learns_progress_and_stays_out_of_inference(tmp_path):
    rng = np.random.default_rng(4)
    Xs, ys = synthetic(rng, 8)
    m = tiny("tcn", val_fraction=0.0, phase_weight=5.0).fit(Xs, ys)
    plain = tiny("tcn", val_fraction=0.0).fit(Xs, ys)
    assert hasattr(m.model_, "phase") and not hasattr(plain.model_, "phase")
    # the head reads the encoding: its output rises through a gesture (early vs late frames)
    y = np.array([m.classes_.tolist().index(g) if g else -1 for g in ys[0]])
    target = _segment_phase(y)[y >= 0]
    with torch.inference_mode():
        h, _ = m.model_.encode(torch.from_numpy((Xs[0] - m.mean_) / m.scale_)[None])
        pred = torch.sigmoid(m.model_.phase(h[0]))[:, 0].numpy()[y >= 0]
    assert pred[target > 0.7].mean() > pred[target < 0.3].mean() + 0.2
    # the auxiliary loss shapes the classifier, which streams and loads as before
    assert not np.allclose(m.predict_proba(Xs[0]), plain.predict_proba(Xs[0]))
    s = m.stream()
    np.testing.assert_allclose(
        np.stack([s.step(x) for x in Xs[1]]), m.predict_proba(Xs[1]), atol=1e-5
    )
    m.save(tmp_path / "c")
    loaded = load_classifier(tmp_path / "c")
    assert loaded.phase_weight == 5.0 and hasattr(loaded.model_, "phase")
    np.testing.assert_array_equal(loaded.predict_proba(Xs[0]), m.predict_proba(Xs[0]))
    # the tiny LSTM did not learn the phase (tried): it has no head, and says so
    with pytest.raises(ContextError, match="phase_weight: the lstm classifier"):
        tiny("lstm", phase_weight=1.0).fit(Xs, ys)


def test_receptive_field_of_tcn():
    rng = np.random.default_rng(2)
    Xs, ys = synthetic(rng, 4)
    m = TCNGestureClassifier(channels=4, layers=3, epochs=1, val_fraction=0.0).fit(Xs, ys)
    rf = m.receptive_field  # 1 + 2 * (1 + 2 + 4) = 15
    assert TCNGestureClassifier(layers=3, stages=2).receptive_field == 29
    x = Xs[0].copy()
    p = m.predict_proba(x)
    x[50] += 10.0
    q = m.predict_proba(x)
    changed = np.flatnonzero(np.abs(p - q).max(axis=1) > 0)
    assert rf == 15 and changed.min() == 50 and changed.max() <= 50 + rf - 1


# ---------------------------------------------------------------------------- Markov prior
def labels(spec: list[tuple[str, int]]) -> np.ndarray:
    return np.concatenate([np.full(n, g) for g, n in spec])


@pytest.fixture()
def prior():
    seqs = [
        labels([("", 3), ("G1", 30), ("G2", 60), ("G3", 30)]),
        labels([("G1", 30), ("G2", 60), ("", 2), ("G3", 30), ("G2", 60)]),
    ]
    return MarkovPrior(smoothing=0.1).fit(seqs, rate_hz=30.0)


def test_markov_matrix_rows_and_durations(prior):
    T = prior.transition_
    assert list(prior.classes_) == ["G1", "G2", "G3"]
    assert np.allclose(T.sum(axis=1), 1.0)
    # mean durations 1 s, 2 s, 1 s at 30 Hz -> p_stay = 1 - 1/ticks
    assert np.allclose(np.diag(T), [1 - 1 / 30, 1 - 1 / 60, 1 - 1 / 30])
    # G1 -> G2 seen twice, G1 -> G3 never: smoothed counts 2.1 and 0.1 share 1 - p_stay
    assert np.isclose(T[0, 1], (1 / 30) * 2.1 / 2.2) and np.isclose(T[0, 2], (1 / 30) * 0.1 / 2.2)
    assert prior.initial_.argmax() == 0
    assert np.isclose(prior.class_freq_.sum(), 1.0)


def test_markov_model_rate_rescales_self_transitions():
    seqs = [labels([("G1", 30), ("G2", 60)])]
    m = MarkovPrior(model_rate_hz=10.0).fit(seqs, rate_hz=30.0)
    assert np.allclose(np.diag(m.transition_), [1 - 1 / 10, 1 - 1 / 20])


def test_markov_removes_single_sample_flicker(prior):
    p = np.tile([0.8, 0.1, 0.1], (40, 1))
    p[20] = [0.1, 0.8, 0.1]  # one-frame flip to G2
    raw = p.argmax(axis=1)
    post = prior.filter(p).argmax(axis=1)
    assert raw[20] == 1 and (post == 0).all()
    # a lasting change does get through
    p[20:] = [0.05, 0.9, 0.05]
    assert prior.filter(p).argmax(axis=1)[-1] == 1


def test_markov_stream_equals_batch_and_roundtrip(prior):
    p = np.random.default_rng(3).dirichlet(np.ones(3), size=50)
    f = prior.stream()
    s = np.stack([f.step(x) for x in p])
    assert np.array_equal(s, prior.filter(p))
    back = MarkovPrior.from_dict(prior.to_dict())
    assert np.array_equal(back.filter(p), s)
    with pytest.raises(MarkovError, match="4 classes, prior has 3"):
        prior.filter(np.ones((2, 4)) / 4)
    with pytest.raises(MarkovError, match="non-finite"):
        prior.stream().step(np.array([np.nan, 0.5, 0.5]))


# ---------------------------------------------------------------------------- features
def kinematics(rng: np.random.Generator, n: int = 20) -> Kinematics:
    t = np.arange(n) / 30.0
    return Kinematics(t, {a: rng.normal(size=(n, 19)) for a in ("left", "right")})


def test_features_names_stream_and_errors():
    rng = np.random.default_rng(4)
    kin = kinematics(rng)
    cfg = FeatureConfig()
    x = features(kin, cfg)
    names = feature_names(cfg)
    assert x.shape == (20, len(names)) and len(names) == 2 * (19 + 5) + 4
    assert np.allclose(
        x[:, names.index("left.dx0")], kin.arms["left"][:, 0] - kin.arms["left"][0, 0], atol=1e-6
    )
    s = FeatureStream(cfg)
    xs = np.stack([s.step({a: kin.arms[a][i] for a in kin.arms}) for i in range(20)])
    assert np.allclose(xs, x, atol=1e-6)
    assert features(kin, FeatureConfig(derived=False)).shape == (20, 38)
    with pytest.raises(FeatureError, match="joints"):
        features(kin, FeatureConfig(joints=6))
    q = {a: rng.normal(size=(20, 6)) for a in kin.arms}
    assert features(kin, FeatureConfig(joints=6), joints=q).shape[1] == len(names) + 12
    kin.arms["left"][3, 18] = np.inf
    with pytest.raises(FeatureError, match="left.grasper.*sample 3"):
        features(kin, cfg)
    with pytest.raises(FeatureError, match="lack arm 'right'"):
        features(Kinematics(kin.t, {"left": kin.arms["left"]}), cfg)
