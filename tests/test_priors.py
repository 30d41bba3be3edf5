"""The gesture prior is selectable (duration, markov, none): trained, saved by its "kind",
loaded back (old folders without a kind as markov), and streamed == traced either way."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from monitors.context.duration import DurationPrior
from monitors.context.markov import MarkovError, MarkovPrior
from monitors.context.priors import DEFAULT_PRIOR, DEFAULTS, fit_prior, prior_from_dict, prior_kind
from monitors.learn.model_folder import load_bundle, save_bundle
from monitors.learn.recording import from_trajectory
from monitors.learn.train import TrainConfig, TrainError, train
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import parse_scenario
from twin.cli import main
from twin.logs import write_trajectory

FAULT = {
    "id": "grasper_g5",
    "faults": [
        {"id": "grasper", "target": "grasper_angle", "arm": "transfer",
         "window": {"at": "G5", "offset_ms": 200, "duration_ms": 2000},
         "value": {"ramp": [1.2, 1.3], "theta": 0.001}},
    ],
}  # fmt: skip


@pytest.fixture(scope="module")
def recordings():
    scn = parse_scenario(FAULT, "test")
    recs = []
    for s, k in ((1, 1), (2, 1), (1, 2)):
        demo = simulate_demo("raven2", s, k, demo_rng(0, s, k), rate_hz=50.0, duration_s=12, seed=0)
        recs.append(from_trajectory(label(demo), f"S{s}_T{k}"))
        recs.append(from_trajectory(label(inject(demo, scn, np.random.default_rng(k))), f"F{s}{k}"))
    return recs


def _train(recs, prior: str, **extra):
    # preset "none": the built-in settings these tests were written for (50 Hz data would get
    # the jigsaws-30hz preset: three members, F1 thresholds)
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False,
                      prior=prior, extra={"prior": extra} if extra else {},
                      preset="none")  # fmt: skip
    return train(recs[:4], recs[4:], cfg)


@pytest.fixture(scope="module")
def duration_bundle(recordings):
    return _train(recordings, "duration")


def _streamed_gestures(monitor, rec) -> list[str]:
    from monitors.monitor import Sample

    st, tr = monitor.stream(), rec.traj
    samples = (
        Sample(
            rec.t[i], {a: tr.arms[a].q[i] for a in tr.arms}, {a: tr.arms[a].jaw[i] for a in tr.arms}
        )  # fmt: skip
        for i in range(len(rec.t))
    )
    return [st.step(s).gesture for s in samples]


def test_default_is_the_duration_prior_with_the_documented_options(duration_bundle):
    assert DEFAULT_PRIOR == "duration" and TrainConfig().prior == "duration"
    p = duration_bundle.prior
    assert isinstance(p, DurationPrior) and (p.freq_power, p.temperature) == (0.5, 0.5)
    assert (p.lead_gain, p.lead_s) == (1.0, 0.2)
    assert DEFAULTS["duration"] == {
        "freq_power": 0.5, "temperature": 0.5, "lead_gain": 1.0, "lead_s": 0.2,
    }  # fmt: skip
    assert list(p.classes_) == list(duration_bundle.classifier.classes_)
    assert "duration prior" in duration_bundle.monitor("learned").describe()


def test_duration_folder_round_trips_and_streams_equal_the_trace(
    duration_bundle, recordings, tmp_path
):
    save_bundle(duration_bundle, tmp_path / "m")
    doc = json.loads((tmp_path / "m" / "monitor.json").read_text())
    assert doc["prior"]["kind"] == "duration"
    loaded = load_bundle(tmp_path / "m")
    assert isinstance(loaded.prior, DurationPrior)
    assert loaded.prior.to_dict() == duration_bundle.prior.to_dict()
    rec = recordings[5]
    tr = loaded.trace(rec, ("learned",))
    assert not np.array_equal(tr.posterior, tr.posterior_raw)  # the filter acts
    streamed = _streamed_gestures(loaded.monitor("learned"), rec)
    assert streamed == tr.estimated.tolist()
    assert streamed == _streamed_gestures(duration_bundle.monitor("learned"), rec)


def test_old_folder_without_a_kind_loads_as_markov(recordings, tmp_path):
    bundle = _train(recordings, "markov")
    assert isinstance(bundle.prior, MarkovPrior)
    save_bundle(bundle, tmp_path / "old")
    path = tmp_path / "old" / "monitor.json"
    doc = json.loads(path.read_text())
    assert doc["prior"].pop("kind") == "markov"  # as written before priors had kinds
    path.write_text(json.dumps(doc))
    loaded = load_bundle(tmp_path / "old")
    assert isinstance(loaded.prior, MarkovPrior)
    rec = recordings[5]
    np.testing.assert_array_equal(loaded.trace(rec).posterior, bundle.trace(rec).posterior)
    assert (
        _streamed_gestures(loaded.monitor("learned"), rec)
        == loaded.trace(rec, ("learned",)).estimated.tolist()
    )


def test_no_prior_and_bad_kinds(recordings):
    bundle = _train(recordings, "none")
    assert bundle.prior is None and prior_kind(bundle.prior) == "none"
    tr = bundle.trace(recordings[5], ("learned",))
    assert np.array_equal(tr.estimated, tr.estimated_raw)
    with pytest.raises(MarkovError, match="unknown prior"):
        fit_prior("semi", [np.array(["G1", "G2"])], 10.0, ["G1", "G2"])
    with pytest.raises(MarkovError, match="unknown kind"):
        prior_from_dict({"kind": "semi"})
    with pytest.raises(MarkovError, match="duration prior"):
        fit_prior("duration", [np.array(["G1", "G2"])], 10.0, ["G1", "G2"], {"power": 1})


def test_calibrated_temperature_uses_the_classifiers_validation_trials(recordings):
    bundle = _train(recordings, "duration", temperature="calibrated")
    held = bundle.classifier.val_groups_
    assert len(held) == 1 and 0 <= held[0] < 6  # refit on the 4 training + 2 validation ones
    t = bundle.prior.temperature
    assert isinstance(t, float) and 0.05 <= t <= 50.0 and t != DEFAULTS["duration"]["temperature"]


def test_calibrated_temperature_without_validation_trials_is_refused_before_training(
    recordings,
):
    base = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False,
                       preset="none")  # fmt: skip
    for over in ({"context_members": 2}, {"extra": {"context": {"val_fraction": 0.0}}}):
        extra = {**over.get("extra", {}), "prior": {"temperature": "calibrated"}}
        cfg = dataclasses.replace(base, **{**over, "extra": extra})
        with pytest.raises(TrainError, match="holds none out"):
            train(recordings[:4], recordings[4:], cfg)


def test_deployed_classifier_is_refit_on_training_and_validation(recordings):
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False,
                      preset="none")  # fmt: skip
    refit = train(recordings[:4], recordings[4:], cfg)
    once = train(recordings[:4], recordings[4:], dataclasses.replace(cfg, refit_context=False))
    with pytest.warns(UserWarning, match="no validation"):  # (so nothing to refit)
        direct = train(recordings, [], cfg)
    assert "context_refit_s" in refit.info["timings"]
    assert "context_refit_s" not in once.info["timings"]
    assert refit.policies.keys() == once.policies.keys()
    for setup, pol in once.policies.items():  # chosen before the refit, with the first classifier
        assert refit.policies[setup].thresholds_ == pol.thresholds_
    x = np.random.default_rng(0).normal(size=(40, refit.classifier.n_features_in_))
    x = x.astype(np.float32)
    p = refit.classifier.predict_proba(x)
    assert np.array_equal(p, direct.classifier.predict_proba(x))  # trained on all 6
    assert not np.allclose(p, once.classifier.predict_proba(x))  # ... not on the first 4
    assert refit.prior.to_dict() == direct.prior.to_dict()


def test_context_members_train_an_ensemble_that_streams_and_round_trips(recordings, tmp_path):
    cfg = TrainConfig(size="tiny", context_epochs=1, detector_epochs=1, progress=False,
                      context_members=2, seed=1, preset="none")  # fmt: skip
    bundle = train(recordings[:4], recordings[4:], cfg)
    ens = bundle.classifier
    assert [m.seed for m in ens.members] == [2, 3]  # seed * n + i: no member shared by seeds
    assert "2 x TCNGestureClassifier" in bundle.monitor().describe()
    save_bundle(bundle, tmp_path / "m", onnx=True)  # (the members run as "fast", no graph)
    back = load_bundle(tmp_path / "m", backend="fast")
    rec = recordings[5]
    tr = bundle.trace(rec, ("learned",))
    assert np.array_equal(back.trace(rec, ("learned",)).estimated, tr.estimated)
    assert _streamed_gestures(back.monitor("learned"), rec) == list(tr.estimated)
    with pytest.raises(TrainError, match="context_members"):
        train(recordings[:4], recordings[4:], dataclasses.replace(cfg, context_members=0))


def test_prior_flag_reaches_the_model_folder(recordings, tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for rec in recordings:
        write_trajectory(data / f"{rec.name}.mcap", rec.traj)
    out = tmp_path / "m"
    argv = ["train", str(data), "--prior", "markov", "--size", "tiny", "--context-epochs", "1",
            "--detector-epochs", "1", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert json.loads((out / "monitor.json").read_text())["prior"]["kind"] == "markov"
    assert main([*argv[:2], "--prior", "semi", "--out", str(out), "--quiet"]) == 2
    assert "--prior" in capsys.readouterr().err
