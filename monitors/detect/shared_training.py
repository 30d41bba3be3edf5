"""The shared gesture-conditioned detector as a monitor part, and how training fits it.

`GestureDetector` wraps a `SharedDetector` (monitors/detect/shared_detector.py) over the causal
"since the gesture began" features (monitors/detect/detector_inputs.py) computed at the model ticks
on the gesture the monitor acts on (the estimate, or the truth for perfect boundaries). It
has the interface the monitor needs beside the per-gesture `ErrorDetectors` library:
`predict_ticks` for the batch trace and `stream().step(kin, gesture)` for the real-time path
(the same numbers: the streaming features equal the batch ones), `save` / `load` as
`shared_detector.pt` (torch.load(weights_only=True)) + `shared_detector.json`.

`fit_gesture_detector` chooses the model from `GRID` by inner folds over the training
recordings (out-of-fold pooled AUC + mean within-gesture AUC), refits the winner on all of
them and calibrates it per gesture (Platt) on the winner's out-of-fold logits, so no
validation recording is spent on it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numba import njit

from monitors.detect.detector_inputs import (
    ARMS,
    GestureFeatureConfig,
    GestureFeatureStream,
    feature_names,
    gesture_features,
)
from monitors.detect.shared_detector import SharedDetector, SharedDetectorError
from monitors.detect.targets import MODES, TARGET_MODES, training_weights
from monitors.evaluation.metrics import roc_auc

# The most telling "since the gesture began" columns (chosen by the nested selection of
# benchmarks/detect_jigsaws.py against all columns, never on a held-out fold).
COMPACT = [
    "log_elapsed",
    "left.path",
    "right.path",
    "left.jaw_cycles",
    "right.jaw_cycles",
    "left.d0",
    "right.d0",
    "n_same",
    "pace",
    "lr.dist_rel",
]
_LOG = dict(kind="logistic", epochs=300, lr=0.05)
GRID: dict[str, dict[str, Any]] = {
    "logistic-compact": dict(_LOG, weight_decay=1e-4, cols=COMPACT),
    "logistic-compact-interact": dict(_LOG, weight_decay=1e-3, interact=True, cols=COMPACT),
    "logistic-all": dict(_LOG, weight_decay=1e-2),
    "mlp32-all": dict(kind="mlp", hidden=32, dropout=0.2, weight_decay=1e-3),
}
TRAIN_HZ = 5.0  # training samples per second of motion (neighbouring ticks are near copies)
MAX_FOLDS = 4


def has_gesture_arms(arms: Sequence[str]) -> bool:
    """Whether the gesture features can be computed (they need a left and a right arm)."""
    return set(ARMS) <= set(arms)


class GestureDetector:
    """Gesture features at the model ticks -> one shared, per-gesture calibrated model."""

    context = True  # gesture-conditioned (the monitor's "detectors", not "non-context")
    inputs = "gesture"  # what the monitor feeds it: kinematics + gesture, not windows
    window = 1
    onnx_ = None

    def __init__(self, model: SharedDetector, columns: Sequence[str] | None, rate_hz: float):
        self.model = model
        self.columns = list(columns) if columns else None
        self.feature_config = GestureFeatureConfig(rate_hz=float(rate_hz))
        names = feature_names(self.feature_config)
        self._idx = [names.index(c) for c in self.columns] if self.columns else slice(None)

    @property
    def models_(self) -> dict[str, str]:
        """The gestures it scores with a model (every gesture seen in training)."""
        return {g: "shared" for g in self.model.gestures_}

    def features(self, arms: Mapping[str, np.ndarray], gesture: np.ndarray) -> np.ndarray:
        """[n_ticks, F] model inputs of a stream of ticks ({arm: [n, 19]}, gestures [n])."""
        return gesture_features(arms, gesture, self.feature_config)[:, self._idx]

    def predict_ticks(self, arms: Mapping[str, np.ndarray], gesture: np.ndarray) -> np.ndarray:
        """Calibrated P(erroneous) at each tick of a stream of ticks (batch path)."""
        gesture = np.asarray(gesture).astype(str)
        return self.model.predict_proba(self.features(arms, gesture), gesture)

    def stream(self, backend: str = "torch") -> GestureDetectorStream:
        """Fresh streaming state (`backend` is accepted for the interface: the compiled
        step, `GestureDetectorStream`, runs on every backend)."""
        return GestureDetectorStream(self)

    def describe(self) -> str:
        return f"shared {self.model.kind} detector"

    # ---- model folder ---------------------------------------------------------------------

    def save(self, folder: str | Path, name: str = "shared_detector") -> tuple[Path, Path]:
        folder = Path(folder)
        tensors, config = self.model.to_state()
        config = {**config, "columns": self.columns, "rate_hz": self.feature_config.rate_hz}
        pt, js = folder / f"{name}.pt", folder / f"{name}.json"
        torch.save(tensors, pt)
        js.write_text(json.dumps(config, indent=1))
        return pt, js

    @classmethod
    def load(cls, folder: str | Path, name: str = "shared_detector") -> GestureDetector:
        folder = Path(folder)
        try:
            config = json.loads((folder / f"{name}.json").read_text())
            tensors = torch.load(folder / f"{name}.pt", weights_only=True)
            return cls(SharedDetector.from_state(tensors, config), config["columns"],
                       config["rate_hz"])  # fmt: skip
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise SharedDetectorError(f"{name}: damaged shared-detector files ({exc})") from None


class GestureDetectorStream:
    """One stream: the gesture-feature state, stepped once per detector tick, and the model
    in one compiled call (`_shared_score`: a few hundred flops for the logistic model, one
    hidden layer's worth for the MLP; the same inputs as `SharedDetector.predict_proba`)."""

    def __init__(self, det: GestureDetector) -> None:
        self.det = det
        self._features = GestureFeatureStream(det.feature_config)
        m = det.model
        n = len(feature_names(det.feature_config))
        self._idx = np.arange(n, dtype=np.int64)[det._idx]
        self._index = {g: i for i, g in enumerate(m.gestures_)}
        layers = [x for x in m.net_ if isinstance(x, torch.nn.Linear)]
        w = [x.weight.detach().double().numpy() for x in layers]
        b = [x.bias.detach().double().numpy() for x in layers]
        if len(layers) == 1:  # logistic: no hidden layer
            self._w1, self._b1 = np.zeros((0, w[0].shape[1])), np.zeros(0)
        else:
            self._w1, self._b1 = np.ascontiguousarray(w[0]), b[0].copy()
        self._w2, self._b2 = np.ascontiguousarray(w[-1][0]), float(b[-1][0])

    def step(self, kin: Mapping[str, np.ndarray], gesture: str) -> float:
        x = self._features.step(kin, gesture)
        m = self.det.model
        gi = self._index.get(gesture, len(m.gestures_))
        a, c = m.calib_.get(gesture, (1.0, 0.0))
        return _shared_score(x, self._idx, m.mean_[gi], m.std_[gi], float(m.clip), gi,
                             len(m.gestures_), bool(m.interact), self._w1, self._b1, self._w2,
                             self._b2, float(a), float(c))  # fmt: skip


@njit(cache=True)
def _shared_score(x, idx, mean, std, clip, gi, n_g, interact, w1, b1, w2, b2, a, c):
    """Calibrated P(erroneous) of one tick: gesture-normalised, clipped float32 inputs, the
    gesture one-hot (and gesture x feature products), then the logistic or one ReLU layer."""
    n_f = len(idx)
    z = np.empty(n_f)
    for f in range(n_f):
        v = (np.float64(x[idx[f]]) - mean[f]) / std[f]
        z[f] = np.float32(min(max(v, -clip), clip))  # the model's float32 inputs
    if w1.shape[0] == 0:
        v = b2 + _gesture_dot(w2, z, gi, n_g, interact)
    else:
        v = b2
        for k in range(w1.shape[0]):
            v += w2[k] * max(b1[k] + _gesture_dot(w1[k], z, gi, n_g, interact), 0.0)
    return 0.5 * (1.0 + math.tanh(0.5 * (a * v + c)))


@njit(cache=True)
def _gesture_dot(w, z, gi, n_g, interact):
    """w . [z, one-hot(gi), one-hot(gi) x z] without building the sparse input."""
    n_f = len(z)
    s = 0.0
    for f in range(n_f):
        s += w[f] * z[f]
    if gi < n_g:
        s += w[n_f + gi]
        if interact:
            base = n_f + n_g + gi * n_f
            for f in range(n_f):
                s += w[base + f] * z[f]
    return s


# ---- training ----------------------------------------------------------------------------


def _group_keys(names: Sequence[str]) -> np.ndarray:
    """Inner-fold groups: the trailing number of a name (a JIGSAWS super-trial) where every
    name has one, else the recordings in turn, at most MAX_FOLDS groups."""
    nums = [re.search(r"(\d+)$", n) for n in names]
    if all(nums):
        keys = [int(m.group(1)) for m in nums]
    else:
        keys = list(range(len(names)))
    uniq = sorted(set(keys))
    fold = {k: i % MAX_FOLDS for i, k in enumerate(uniq)}
    return np.array([fold[k] for k in keys])


def _model(params: Mapping[str, Any], seed: int) -> tuple[list[str] | None, SharedDetector]:
    p = dict(params)
    cols = p.pop("cols", None)
    return cols, SharedDetector(**p, seed=seed)


def within_auc(y: np.ndarray, s: np.ndarray, g: np.ndarray) -> dict[str, float]:
    """AUC inside each gesture (NaN where a gesture has one class only)."""
    return {str(k): roc_auc(y[g == k], s[g == k]) for k in np.unique(g)}


def selection_score(y: np.ndarray, s: np.ndarray, g: np.ndarray) -> float:
    """Pooled AUC + mean within-gesture AUC (what the inner selection maximises)."""
    w = [v for v in within_auc(y, s, g).values() if np.isfinite(v)]
    total = roc_auc(y, s) + (float(np.mean(w)) if w else 0.0)
    return float(total) if np.isfinite(total) else -np.inf


def fit_gesture_detector(
    arms: Sequence[Mapping[str, np.ndarray]],
    gestures: Sequence[np.ndarray],
    erroneous: Sequence[np.ndarray],
    names: Sequence[str],
    rate_hz: float,
    seed: int = 0,
    grid: Mapping[str, Mapping[str, Any]] | None = None,
    unsafe: Sequence[np.ndarray] | None = None,
    target_mode: str = "auto",
) -> tuple[GestureDetector, dict[str, Any]]:
    """Choose, fit and calibrate the shared detector on recordings at their model ticks.

    arms[i]: {arm: [n_i, 19]} kinematics at the ticks of recording i; gestures[i] the true
    gestures there; erroneous[i] the method's labels and unsafe[i] the causal ones (default:
    the erroneous ones). `target_mode` is one of `monitors.detect.targets.MODES` or "auto":
    "unsafe" and "masked" are both tried in the inner folds and the one whose out-of-fold
    scores best separate the unsafe samples from all others is kept (with no fault-free
    prefix in the data the two are the same and nothing is tried twice). Returns the
    detector and what was chosen."""
    grid = grid or GRID
    data = _TickData.build(arms, gestures, erroneous, unsafe, rate_hz)
    modes = _target_modes(target_mode, data)
    groups = _group_keys(names)
    folds = sorted(set(groups.tolist()))
    scores: dict[str, float] = {}
    logits: dict[str, np.ndarray] = {}
    if len(folds) >= 2:
        for mode in modes:
            for name, params in grid.items():
                key = _key(name, mode, len(modes))
                logits[key] = data.out_of_fold(params, mode, groups, folds, seed)
                scores[key] = selection_score(data.y_eval(mode), logits[key], data.g_all)
        best = max(scores, key=lambda k: scores[k])
    else:  # one group: nothing to choose on; the most often chosen model, self-calibrated
        best = _key("logistic-all" if "logistic-all" in grid else next(iter(grid)),
                    modes[0], len(modes))  # fmt: skip
    name, mode = _split_key(best, modes[0])
    cols, model = _model(grid[name], seed)
    x, g, y = data.stack(range(data.n), cols, mode)
    model.fit(x, g, y)
    z = logits.get(best)
    if z is None:
        z = model.decision_function(*data.stack(range(data.n), cols, None)[:2])
    keep = data.weight(mode) > 0  # calibrated on the samples its target speaks for
    model.calibrate(z[keep], data.g_all[keep], data.target(mode)[keep])
    det = GestureDetector(model, cols, rate_hz)
    info = {"chosen": name, "target_mode": mode, "inner_scores": scores,
            "inner_folds": len(folds), "train_samples": int(keep.sum())}  # fmt: skip
    return det, info


def _key(name: str, mode: str, n_modes: int) -> str:
    return f"{name}/{mode}" if n_modes > 1 else name


def _split_key(key: str, default_mode: str) -> tuple[str, str]:
    name, _, mode = key.partition("/")
    return name, mode or default_mode


def _target_modes(target_mode: str, data: _TickData) -> list[str]:
    """The target modes to try: "auto" is "unsafe" and "masked" where they differ."""
    if target_mode != "auto":
        if target_mode not in MODES:
            raise ValueError(f"unknown target mode {target_mode!r} ({', '.join(TARGET_MODES)})")
        return [target_mode]
    return ["unsafe", "masked"] if data.has_prefix else ["unsafe"]


class _TickData:
    """The training samples (5 per second of motion, inside gestures) of every recording:
    features, gestures and both label sets, per recording and pooled."""

    def __init__(self, xs, gs, errs, uns, names_all):
        self.xs, self.gs, self.errs, self.uns = xs, gs, errs, uns
        self.names_all = names_all
        self.n = len(xs)
        self.g_all = np.concatenate(gs)
        self.err_all, self.uns_all = np.concatenate(errs), np.concatenate(uns)
        self.has_prefix = bool(np.any(self.err_all & ~self.uns_all))

    @classmethod
    def build(cls, arms, gestures, erroneous, unsafe, rate_hz) -> _TickData:
        cfg = GestureFeatureConfig(rate_hz=float(rate_hz))
        stride = max(1, round(rate_hz / TRAIN_HZ))
        unsafe = erroneous if unsafe is None else unsafe
        xs, gs, errs, uns = [], [], [], []
        for a, g, e, u in zip(arms, gestures, erroneous, unsafe, strict=True):
            g = np.asarray(g).astype(str)
            keep = np.zeros(len(g), dtype=bool)
            keep[::stride] = True
            keep &= g != ""  # only samples inside a gesture teach the model
            xs.append(gesture_features(a, g, cfg)[keep])
            gs.append(g[keep])
            errs.append(np.asarray(e, dtype=bool)[keep])
            uns.append(np.asarray(u, dtype=bool)[keep])
        return cls(xs, gs, errs, uns, feature_names(cfg))

    def target(self, mode: str) -> np.ndarray:
        return training_weights(self.err_all, self.uns_all, mode)[0]

    def weight(self, mode: str) -> np.ndarray:
        return training_weights(self.err_all, self.uns_all, mode)[1]

    def y_eval(self, mode: str) -> np.ndarray:
        """What the inner selection scores against: the causal truth for the causal targets,
        the method's labels for the method's."""
        return self.err_all if mode == "method" else self.uns_all

    def stack(self, sel: Sequence[int], cols: list[str] | None, mode: str | None):
        """(x, gestures, targets) of recordings `sel`: only the samples `mode` trains on
        (every sample, and the method's labels, for mode None)."""
        idx = [self.names_all.index(c) for c in cols] if cols else slice(None)
        xs, gs, ys = [], [], []
        for i in sel:
            rows, y = self._rows(i, mode)
            xs.append(self.xs[i][rows][:, idx])
            gs.append(self.gs[i][rows])
            ys.append(y)
        return np.concatenate(xs), np.concatenate(gs), np.concatenate(ys)

    def _rows(self, i: int, mode: str | None) -> tuple[np.ndarray, np.ndarray]:
        if mode is None:
            return np.ones(len(self.gs[i]), dtype=bool), self.errs[i]
        y, w = training_weights(self.errs[i], self.uns[i], mode)
        return w > 0, y[w > 0]

    def out_of_fold(self, params, mode, groups, folds, seed) -> np.ndarray:
        """Out-of-fold logits on every sample (each fold's model trained without it)."""
        out = [np.zeros(0)] * self.n
        for k in folds:
            fit = [i for i in range(self.n) if groups[i] != k]
            cols, m = _model(params, seed)
            m.fit(*self.stack(fit, cols, mode))
            idx = [self.names_all.index(c) for c in cols] if cols else slice(None)
            for i in np.flatnonzero(groups == k):
                out[i] = m.decision_function(self.xs[i][:, idx], self.gs[i])
        return np.concatenate(out)
