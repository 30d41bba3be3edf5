"""The explicit-duration gesture filter: a hand-computed HMM example, deterministic
durations, streaming == batch, causality, persistence and input errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from monitors.context.duration import DurationError, DurationPrior, hazard, lognormal_pmf
from monitors.context.markov import MarkovPrior
from robots.errors import InputError


def geometric_prior(h: float) -> DurationPrior:
    """Two gestures, one duration bin: the tail loops with hazard h, i.e. a plain HMM with
    p_stay = 1 - h (the state then switches to the other gesture)."""
    return DurationPrior.from_dict(
        {
            "model_rate_hz": None,
            "smoothing": 0.1,
            "floor": 1e-9,
            "freq_power": 0.0,
            "temperature": 1.0,
            "min_sigma": 0.25,
            "min_segments": 3,
            "quantile": 0.995,
            "hazard_floor": 1e-3,
            "classes": ["G1", "G2"],
            "transition": [[0.0, 1.0], [1.0, 0.0]],
            "initial": [0.5, 0.5],
            "class_freq": [0.5, 0.5],
            "log_mu": [0.0, 0.0],
            "log_sigma": [1.0, 1.0],
            "hazard": [[h], [h]],
            "rate_hz": 10.0,
            "max_ticks": 1,
        }
    )


def test_known_hmm_forward_filter_values():
    # p_stay 0.8; by hand: t0 [.9, .1]; t1 pred [.74, .26] -> [.666, .026] / .692;
    # t2 pred [.77746, .22254] x [.2, .8] -> [.46620, .53380].
    f = geometric_prior(0.2).stream()
    out = [f.step(p) for p in ([0.9, 0.1], [0.9, 0.1], [0.2, 0.8])]
    np.testing.assert_allclose(out[0], [0.9, 0.1], atol=1e-12)
    np.testing.assert_allclose(out[1], [0.666 / 0.692, 0.026 / 0.692], atol=1e-12)
    np.testing.assert_allclose(out[2], [0.466204, 0.533796], atol=1e-6)


def test_geometric_duration_equals_the_markov_filter():
    rng = np.random.default_rng(3)
    p = rng.dirichlet(np.ones(2), size=40)
    d = geometric_prior(0.1)
    m = MarkovPrior.from_dict(
        {
            "model_rate_hz": None,
            "smoothing": 0.1,
            "floor": 1e-9,
            "freq_power": 0.0,
            "classes": ["G1", "G2"],
            "transition": [[0.9, 0.1], [0.1, 0.9]],
            "initial": [0.5, 0.5],
            "class_freq": [0.5, 0.5],
            "mean_duration_s": [1.0, 1.0],
            "rate_hz": 10.0,
        }
    )
    np.testing.assert_allclose(d.filter(p), m.filter(p), atol=1e-12)


def alternating(n_seq: int, d1: int, d2: int, reps: int) -> list[list[str]]:
    return [(["G1"] * d1 + ["G2"] * d2) * reps for _ in range(n_seq)]


def test_deterministic_duration_switches_exactly_after_d_ticks():
    prior = DurationPrior(smoothing=0.0, min_sigma=0.01, hazard_floor=0.0).fit(
        alternating(4, 5, 3, 3), 10.0
    )
    np.testing.assert_allclose(np.exp(prior.log_mu_), [5.0, 3.0])
    flat = np.full((24, 2), 0.5)  # uninformative classifier: the duration model alone
    post = prior.filter(flat)
    want = np.array((["G1"] * 5 + ["G2"] * 3) * 3)
    np.testing.assert_array_equal(prior.classes_[post.argmax(axis=1)], want)
    assert post.max(axis=1).min() > 0.999


def test_durations_are_learned_in_model_ticks():
    # 30 Hz labels, 30-frame and 90-frame gestures, model at 10 Hz: 10 and 30 ticks.
    prior = DurationPrior(model_rate_hz=10.0, min_sigma=0.01).fit(alternating(3, 30, 90, 2), 30.0)
    np.testing.assert_allclose(np.exp(prior.log_mu_), [10.0, 30.0])
    assert prior.max_ticks_ >= 30
    assert prior.rate_hz_ == 10.0


def test_hazard_of_a_pmf():
    pmf = np.array([0.5, 0.25, 0.25])
    np.testing.assert_allclose(hazard(pmf, 0.0), [0.5, 0.5, 1.0])
    assert lognormal_pmf(np.log(4.0), 0.3, 40).sum() == pytest.approx(1.0, abs=1e-6)


def fitted(seed: int = 0) -> tuple[DurationPrior, np.ndarray]:
    rng = np.random.default_rng(seed)
    seqs = [
        list(np.repeat(rng.choice(["G1", "G2", "G3"], 8), rng.integers(3, 12, 8))) for _ in range(5)
    ]
    prior = DurationPrior(freq_power=0.5, temperature=0.7).fit(seqs, 10.0)
    return prior, rng.dirichlet(np.ones(3) * 0.5, size=120)


def test_streaming_equals_batch_and_survives_json():
    prior, p = fitted()
    s = prior.stream()
    np.testing.assert_array_equal(prior.filter(p), np.stack([s.step(q) for q in p]))
    back = DurationPrior.from_dict(json.loads(json.dumps(prior.to_dict())))
    np.testing.assert_array_equal(back.filter(p), prior.filter(p))
    s.reset()
    np.testing.assert_array_equal(s.step(p[0]), prior.filter(p[:1])[0])


def test_filter_is_causal():
    prior, p = fitted(1)
    q = p.copy()
    q[60:] = np.roll(q[60:], 1, axis=1)
    a, b = prior.filter(p), prior.filter(q)
    np.testing.assert_array_equal(a[:60], b[:60])
    assert not np.allclose(a[60:], b[60:])
    np.testing.assert_allclose(a.sum(axis=1), 1.0)


def test_the_duration_model_removes_flicker():
    # The classifier is right but flips to the other gesture for one tick now and then.
    prior = DurationPrior(smoothing=0.0, min_sigma=0.1).fit(alternating(4, 20, 20, 3), 10.0)
    truth = np.array((["G1"] * 20 + ["G2"] * 20) * 3)
    p = np.where((truth == "G1")[:, None], [0.7, 0.3], [0.3, 0.7])
    p[5::9] = p[5::9, ::-1]
    raw = prior.classes_[p.argmax(axis=1)]
    filt = prior.classes_[prior.filter(p).argmax(axis=1)]
    assert (filt == truth).mean() > (raw == truth).mean()
    assert (filt[1:] != filt[:-1]).sum() == 5  # the five true boundaries only


def test_bad_input_is_a_clear_input_error():
    prior, p = fitted()
    with pytest.raises(DurationError, match="3 classes, prior has 3|4 classes"):
        prior.filter(np.ones((2, 4)) / 4)
    bad = p[:3].copy()
    bad[1, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        prior.stream().step(bad[1])
    with pytest.raises(DurationError, match="no labelled frames"):
        DurationPrior().fit([["", ""]], 10.0)
    with pytest.raises(DurationError, match="lacks key"):
        DurationPrior.from_dict({"classes": ["G1"]})


def lagging_classifier(truth: np.ndarray, ramp: int) -> np.ndarray:
    """Probabilities of a causal classifier that moves to each new gesture over `ramp` ticks
    (its argmax switches half way, like the JIGSAWS TCN's posteriors at a boundary)."""
    is_g1 = (truth == "G1").astype(float)
    k = np.ones(ramp) / ramp
    w = np.convolve(np.concatenate([np.full(ramp - 1, is_g1[0]), is_g1]), k, mode="valid")
    w = 0.1 + 0.8 * w  # never fully sure
    return np.stack([w, 1.0 - w], axis=1)


def first_switch(prior: DurationPrior, p: np.ndarray, after: int) -> int:
    g = prior.filter(p).argmax(axis=1)
    return int(np.flatnonzero(g[after:] != g[after - 1])[0])


def test_lag_compensation_switches_sooner_and_keeps_stream_equal_batch():
    truth = np.array((["G1"] * 30 + ["G2"] * 30) * 2)
    p = lagging_classifier(truth, 6)
    seqs = [list(truth)] * 4
    plain = DurationPrior(min_sigma=0.3, temperature=0.5).fit(seqs, 10.0)
    lead = DurationPrior(min_sigma=0.3, temperature=0.5, lead_gain=1.0, lead_s=0.2).fit(seqs, 10.0)
    assert lead.lead_ticks_ == 2 and plain.lead_gain == 0.0
    assert first_switch(lead, p, 30) < first_switch(plain, p, 30)  # ticks after the boundary
    s = lead.stream()
    np.testing.assert_array_equal(lead.filter(p), np.stack([s.step(q) for q in p]))
    back = DurationPrior.from_dict(json.loads(json.dumps(lead.to_dict())))
    np.testing.assert_array_equal(back.filter(p), lead.filter(p))
    s.reset()  # the compensation's history restarts too
    np.testing.assert_array_equal(s.step(p[0]), lead.filter(p[:1])[0])


def test_lead_span_follows_the_model_rate_and_old_records_load_without_it():
    seqs = alternating(3, 30, 90, 2)
    assert DurationPrior(model_rate_hz=20.0, lead_gain=1.0).fit(seqs, 30.0).lead_ticks_ == 4
    old = {k: v for k, v in fitted()[0].to_dict().items() if not k.startswith("lead")}
    assert DurationPrior.from_dict(old).lead_gain == 0.0
    with pytest.raises(DurationError, match="lead_gain"):
        DurationPrior(lead_gain=-1.0).fit(seqs, 30.0)
