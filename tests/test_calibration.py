"""Temperature scaling recovers a known temperature; class priors count training frames."""

from __future__ import annotations

import numpy as np
import pytest

from monitors.calibration import CalibrationError, TemperatureScaler, class_prior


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
