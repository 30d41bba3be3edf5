"""Training shows progress (twin.progress.Meter): off a terminal, the gesture classifier
prints one plain line per epoch with its loss and an ETA, the detectors one per gesture."""

from __future__ import annotations

import re

import numpy as np
import torch

from monitors.context.classifier import TCNGestureClassifier
from monitors.detect.baseline_cnn import ErrorDetectors

torch.set_num_threads(1)
NUM = r"\d+\.\d"


def _gesture_trials(rng: np.random.Generator, n_trials: int = 6, seg: int = 20):
    Xs, ys = [], []
    for _ in range(n_trials):
        g = np.repeat(rng.integers(0, 2, 6), seg)
        x = rng.normal(0.0, 0.3, (len(g), 3)).astype(np.float32)
        x[np.arange(len(g)), g] += 2.0
        Xs.append(x)
        ys.append(np.array([f"G{k + 1}" for k in g]))
    return Xs, ys


def test_context_epoch_lines_off_a_terminal(capsys):
    Xs, ys = _gesture_trials(np.random.default_rng(0))
    TCNGestureClassifier(channels=4, layers=2, epochs=3, patience=10, progress=True).fit(Xs, ys)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 3, lines  # one line per epoch, no carriage returns or escapes
    pattern = (
        rf"context tcn: (\d)/3 epoch, {NUM} s, ETA \d+ s, loss \d+\.\d{{3}}, val_acc [01]\.\d{{3}}"
    )
    for k, line in enumerate(lines, start=1):
        m = re.fullmatch(pattern, line)
        assert m and int(m.group(1)) == k, line
    assert "\r" not in "".join(lines) and "\x1b" not in "".join(lines)


def test_quiet_training_prints_nothing(capsys):
    Xs, ys = _gesture_trials(np.random.default_rng(0))
    TCNGestureClassifier(channels=4, layers=2, epochs=2).fit(Xs, ys)
    assert capsys.readouterr().err == ""


def test_detector_lines_per_gesture(capsys):
    rng = np.random.default_rng(1)
    X, Y, G = [], [], []
    for _ in range(4):
        x = rng.normal(size=(120, 3)).astype(np.float32)
        y = np.zeros(120, bool)
        y[20:50] = True
        x[y, 0] += 3.0
        X.append(x)
        Y.append(y)
        G.append(np.where(np.arange(120) < 60, "G1", "G2"))
    ErrorDetectors(window=3, conv=(4, 2), dense=(4, 2), epochs=2, progress=True).fit(X, Y, G)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2, lines
    assert re.fullmatch(
        rf"detectors: 1/2 gesture, {NUM} s, ETA \d+ s, epochs [12], val_loss \d+\.\d{{3}}", lines[0]
    ), lines[0]
    assert re.fullmatch(rf"detectors: 2/2 gesture, {NUM} s, ETA 0 s", lines[1]), lines[
        1
    ]  # G2: no errors
