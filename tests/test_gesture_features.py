"""Tests for monitors/detect/detector_inputs.py: stream = batch, causality, resets, known values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from monitors.detect.detector_inputs import (
    GestureFeatureConfig,
    GestureFeatureError,
    GestureFeatureStream,
    feature_names,
    gesture_features,
    segment_starts,
)
from twin.types import GRIP, POS, ROT, VEL

RATE = 30.0


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).reshape(-1)


def _stream(n: int = 240, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Smooth random motion of two arms, rotation about z, an oscillating jaw, 4 gestures."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    arms = {}
    for j, arm in enumerate(("left", "right")):
        k = np.zeros((n, 19))
        k[:, POS] = np.cumsum(rng.normal(0, 1e-3, (n, 3)), axis=0) + [0.1 * j, 0.0, 0.05]
        k[:, ROT] = np.stack([_rot_z(0.3 * ti + j) for ti in t])
        k[:, VEL] = np.gradient(k[:, POS], axis=0) * RATE + rng.normal(0, 1e-3, (n, 3))
        k[:, GRIP] = 0.5 * np.sin(2 * np.pi * (0.7 + 0.2 * j) * t) + rng.normal(0, 0.01, n)
        arms[arm] = k
    gesture = np.array(["G1"] * 50 + ["G2"] * 70 + ["G3"] * 20 + ["G2"] * (n - 140))
    return arms, gesture


def _run_stream(arms: dict[str, np.ndarray], gesture: np.ndarray) -> np.ndarray:
    s = GestureFeatureStream()
    return np.stack(
        [s.step({a: v[i] for a, v in arms.items()}, str(gesture[i])) for i in range(len(gesture))]
    )


def test_stream_equals_batch() -> None:
    arms, gesture = _stream()
    x = gesture_features(arms, gesture)
    assert x.shape == (len(gesture), len(feature_names()))
    assert x.dtype == np.float32 and np.isfinite(x).all()
    np.testing.assert_allclose(_run_stream(arms, gesture), x, rtol=1e-5, atol=1e-6)


def test_causal_future_perturbation_leaves_past_unchanged() -> None:
    arms, gesture = _stream()
    x = gesture_features(arms, gesture)
    rng = np.random.default_rng(5)
    for t in (0, 49, 50, 100, 200):
        pert = {a: v.copy() for a, v in arms.items()}
        for v in pert.values():
            v[t + 1 :] += rng.normal(0, 1.0, v[t + 1 :].shape)
        g = gesture.copy()
        g[t + 1 :] = "G9"  # even the future gesture labels
        y = gesture_features(pert, g)
        np.testing.assert_array_equal(y[: t + 1], x[: t + 1])
        assert not np.array_equal(y[t + 1 :], x[t + 1 :])


def test_resets_at_gesture_change_and_known_values() -> None:
    arms, gesture = _stream()
    x = gesture_features(arms, gesture)
    col = {n: i for i, n in enumerate(feature_names())}
    # elapsed restarts at each change (ticks 50, 120, 140) and counts ticks / rate
    np.testing.assert_allclose(
        x[[0, 49, 50, 119, 120, 140], col["elapsed_s"]],
        np.array([1, 50, 1, 70, 1, 1]) / RATE,
        rtol=1e-6,
    )
    for name in (
        "left.path",
        "left.dx0",
        "left.d0",
        "left.rot0",
        "left.jaw_rel",
        "right.jaw_cycles",
        "lr.dist_rel",
    ):
        assert x[50, col[name]] == 0.0 and x[140, col[name]] == 0.0, name
    # path length = sum of position steps since the gesture started
    p = arms["left"][:, POS]
    want = np.sum(np.linalg.norm(np.diff(p[50:80], axis=0), axis=1))
    assert x[79, col["left.path"]] == pytest.approx(want, rel=1e-5)
    # rotation about z at 0.3 rad/s: the angle from the gesture start grows linearly
    assert x[79, col["left.rot0"]] == pytest.approx(0.3 * 29 / RATE, rel=1e-4)
    # translation invariance: moving both arms by one offset changes nothing
    moved = {a: v.copy() for a, v in arms.items()}
    for v in moved.values():
        v[:, POS] += [1.0, -2.0, 0.5]
    np.testing.assert_allclose(gesture_features(moved, gesture), x, rtol=1e-4, atol=1e-5)


def test_stream_level_columns() -> None:
    arms, gesture = _stream()  # G1 0..49, G2 50..119, G3 120..139, G2 140..
    x = gesture_features(arms, gesture)
    col = {n: i for i, n in enumerate(feature_names())}
    np.testing.assert_array_equal(x[[0, 50, 120, 140, 200], col["n_segments"]], [1, 2, 3, 4, 4])
    np.testing.assert_array_equal(x[[0, 50, 120, 140], col["n_same"]], [0, 0, 0, 1])
    np.testing.assert_allclose(
        x[[0, 60, 130, 150], col["prev_dur_s"]], np.array([0, 50, 70, 20]) / RATE, rtol=1e-6
    )
    off = gesture_features(arms, gesture, GestureFeatureConfig(stream=False))
    assert off.shape[1] == x.shape[1] - 5
    np.testing.assert_array_equal(off, x[:, : off.shape[1]])


def test_jaw_cycles_count_open_close_with_hysteresis() -> None:
    n = 300
    arms, _ = _stream(n)
    t = np.arange(n) / RATE
    arms["left"][:, GRIP] = 0.5 * np.sin(2 * np.pi * 1.0 * t)  # 1 Hz: one cycle per second
    arms["right"][:, GRIP] = 0.02 * np.sin(2 * np.pi * 1.0 * t)  # below the hysteresis
    x = gesture_features(arms, np.array(["G1"] * n))
    col = {n: i for i, n in enumerate(feature_names())}
    assert x[-1, col["left.jaw_cycles"]] == pytest.approx(9.5, abs=0.5)  # ~10 s -> ~10 cycles
    assert x[-1, col["right.jaw_cycles"]] == 0.0
    # the jaw range over a 0.5 s window is below the full swing, over 4 s the full swing
    assert x[-1, col["left.jaw_range_w4"]] == pytest.approx(1.0, abs=0.02)
    assert x[-1, col["left.jaw_range_w0.5"]] < 0.9


def test_window_mean_clipped_to_gesture_start() -> None:
    arms, gesture = _stream()
    speed = np.linalg.norm(arms["left"][:, VEL], axis=1)
    x = gesture_features(arms, gesture, GestureFeatureConfig(windows_s=(0.5, 2.0)))
    col = {n: i for i, n in enumerate(feature_names(GestureFeatureConfig(windows_s=(0.5, 2.0))))}
    assert x[55, col["left.speed_w2"]] == pytest.approx(speed[50:56].mean(), rel=1e-5)
    assert x[100, col["left.speed_w0.5"]] == pytest.approx(speed[86:101].mean(), rel=1e-5)


def test_segment_starts_and_errors() -> None:
    np.testing.assert_array_equal(
        segment_starts(np.array(["a", "a", "b", "b", "a"])), [0, 0, 2, 2, 4]
    )
    arms, gesture = _stream(20)
    with pytest.raises(GestureFeatureError, match="right"):
        gesture_features({"left": arms["left"]}, gesture[:20])
    with pytest.raises(GestureFeatureError, match="samples"):
        gesture_features(arms, gesture[:10])
    with pytest.raises(GestureFeatureError, match="variables"):
        GestureFeatureStream().step({"left": np.zeros(5), "right": np.zeros(19)}, "G1")
