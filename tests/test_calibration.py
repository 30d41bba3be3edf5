"""Temperature scaling recovers a known temperature; class priors count training frames."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.context.calibration import (
    CalibrationError,
    LeadCompensator,
    TemperatureScaler,
    class_prior,
)


def softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def synthetic(t0: float, n: int = 20000, seed: int = 0):
    """Labels drawn from softmax(z); the 'classifier' reports softmax(t0 * z)."""
    rng = np.random.default_rng(seed)
    z = rng.normal(0.0, 2.0, (n, 4))
    p = softmax(z)
    y = np.array([rng.choice(4, p=q) for q in p])
    classes = ["G1", "G2", "G3", "G4"]
    return softmax(t0 * z), np.array(classes)[y], classes, p


@pytest.mark.parametrize("t0", [0.5, 2.5])
def test_recovers_a_known_temperature(t0):
    reported, labels, classes, true_p = synthetic(t0)
    half = len(labels) // 2
    s = TemperatureScaler().fit(
        [reported[:half], reported[half:]], [labels[:half], labels[half:]], classes
    )
    assert s.temperature_ == pytest.approx(t0, rel=0.06)
    assert s.nll_ < s.nll_uncalibrated_
    np.testing.assert_allclose(s.transform(reported), true_p, atol=0.05)
    np.testing.assert_array_equal(s.transform(reported).argmax(1), reported.argmax(1))


def test_unlabelled_frames_are_ignored_and_bad_shapes_refused():
    reported, labels, classes, _ = synthetic(2.0, n=4000)
    labels = labels.copy()
    labels[::3] = ""
    s = TemperatureScaler().fit([reported], [labels], classes)
    assert s.temperature_ == pytest.approx(2.0, rel=0.15)
    with pytest.raises(CalibrationError, match="probabilities"):
        TemperatureScaler().fit([reported[:, :3]], [labels], classes)
    with pytest.raises(CalibrationError, match="no labelled frames"):
        TemperatureScaler().fit([reported[:2]], [np.array(["", ""])], classes)


def test_class_prior_counts_frames():
    np.testing.assert_allclose(
        class_prior([["G1", "G1", ""], ["G2", "G1"]], ["G1", "G2"], smoothing=0.0), [0.75, 0.25]
    )


def test_lead_compensation_extrapolates_log_probabilities():
    # gain 1 over 2 ticks: q_t ~ p_t**2 / p_{t-2}; a steady input passes unchanged.
    lead = LeadCompensator(1.0, 2)
    p = np.array([[0.5, 0.5], [0.6, 0.4], [0.8, 0.2], [0.8, 0.2], [0.8, 0.2]])
    q = lead.transform(p)
    np.testing.assert_allclose(q[0], [0.5, 0.5])
    np.testing.assert_allclose(q[1], [0.36, 0.16] / np.float64(0.52))  # from p_0 (the start)
    np.testing.assert_allclose(q[2], [0.64 / 0.5, 0.04 / 0.5] / np.float64(1.36))
    np.testing.assert_allclose(q[4], [0.8, 0.2])  # p_2 == p_4: no change once steady
    s = LeadCompensator(1.0, 2)
    np.testing.assert_array_equal(np.stack([s.step(x) for x in p]), q)  # stream == batch


def test_lead_compensation_is_causal_and_checks_its_span():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=30)
    r = p.copy()
    r[20:] = r[20:, ::-1]
    a, b = LeadCompensator(0.7, 3).transform(p), LeadCompensator(0.7, 3).transform(r)
    np.testing.assert_array_equal(a[:20], b[:20])
    assert not np.allclose(a[20:], b[20:])
    with pytest.raises(CalibrationError, match="ticks >= 1"):
        LeadCompensator(1.0, 0)
    lead = LeadCompensator(0.7, 3)
    lead.step(p[0])
    with pytest.raises(CalibrationError, match="non-finite"):
        lead.step(np.array([np.nan, 0.5, 0.5]))
    np.testing.assert_array_equal(lead.step(p[1]), a[1])  # the bad tick left no trace
