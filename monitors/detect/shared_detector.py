"""One erroneous-gesture detector shared across gestures, with per-gesture calibration.

Per-gesture networks split scarce data (3 erroneous G5 segments in a whole JIGSAWS task) and
balanced class weights erase each gesture's base rate. This model is one classifier over all
gestures: the input is the feature vector normalised with its gesture's statistics of normal
samples, plus the gesture one-hot, so rare gestures borrow strength from common ones. It is
trained with plain (unweighted) binary cross-entropy, so its output keeps the base rates, and
calibrated per gesture afterwards (Platt scaling on held-apart predictions, shrunk towards the
identity so a gesture with few validation samples keeps the shared model's scores).

`kind="logistic"` is a linear model, `kind="mlp"` one hidden layer (ReLU, dropout);
`interact=True` adds gesture x feature products (a slope per gesture, shrunk by the weight
decay towards the shared one). Training
is full-batch Adam with weight decay, deterministic for a given `seed` on CPU.

scikit-learn contract: configuration in the constructor, `fit`, `decision_function` (logits
before calibration), `calibrate` (per-gesture Platt on held-apart logits), `predict_proba`
(calibrated P(erroneous)), learned state in attributes ending in `_`. `to_state()` gives
(tensors, JSON-able config) for `torch.save` / `torch.load(weights_only=True)`;
`from_state` rebuilds the model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from robots.errors import InputError
from twin.types import gesture_key

FORMAT = "twin.shared_detector/1"
KINDS = ("logistic", "mlp")


class SharedDetectorError(InputError):
    """Input or state the shared detector cannot use; the message says what."""


def _net(kind: str, n_in: int, hidden: int, dropout: float) -> nn.Module:
    if kind == "logistic":
        return nn.Sequential(nn.Linear(n_in, 1))
    return nn.Sequential(
        nn.Linear(n_in, hidden), nn.ReLU(), nn.Dropout(dropout), nn.Linear(hidden, 1)
    )


def _sigmoid(v: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * v))  # no overflow for large |v|


def _platt_loss(z: np.ndarray, y: np.ndarray, a: float, b: float, shrink: float) -> float:
    v = a * z + b
    nll = np.sum(np.logaddexp(0.0, v) - y * v)  # BCE of sigmoid(v), stable
    return float(nll + shrink * ((a - 1.0) ** 2 + b * b))


def _newton(z, y, shrink: float, fit_a: bool, iters: int) -> tuple[float, float]:
    """Damped Newton on (a, b) (or on b alone with a = 0), halving steps that do not help."""
    a, b = (1.0 if fit_a else 0.0), 0.0
    loss = _platt_loss(z, y, a, b, shrink)
    for _ in range(iters):
        p = _sigmoid(a * z + b)
        r, w = p - y, p * (1 - p)
        if fit_a:
            grad = np.array([r @ z + 2 * shrink * (a - 1.0), r.sum() + 2 * shrink * b])
            hess = np.array([[w @ (z * z), w @ z], [w @ z, w.sum()]]) + (
                2 * shrink + 1e-9
            ) * np.eye(2)
            step = np.linalg.solve(hess, grad)
        else:
            step = np.array([0.0, (r.sum() + 2 * shrink * b) / (w.sum() + 2 * shrink + 1e-9)])
        t = 1.0
        while t > 1e-6:
            new = _platt_loss(z, y, a - t * step[0], b - t * step[1], shrink)
            if new <= loss:
                break
            t /= 2
        a, b, loss = a - t * step[0], b - t * step[1], new
        if np.abs(t * step).max() < 1e-9:
            break
    return float(a), float(b)


def platt_fit(
    z: np.ndarray, y: np.ndarray, shrink: float = 1.0, iters: int = 100
) -> tuple[float, float]:
    """(a, b) minimising the BCE of sigmoid(a z + b) + shrink ((a - 1)^2 + b^2), a >= 0.

    A slope that comes out negative (the model ranks this gesture's samples backwards on
    held-apart data) is replaced by a = 0, so the gesture scores its base rate.
    """
    z, y = np.asarray(z, float), np.asarray(y, float)
    a, b = _newton(z, y, shrink, True, iters)
    return (a, b) if a >= 0 else _newton(z, y, shrink, False, iters)


class SharedDetector:
    """Gesture-conditioned binary classifier over per-tick features (see the module doc)."""

    def __init__(
        self,
        kind: str = "mlp",
        hidden: int = 32,
        dropout: float = 0.2,
        weight_decay: float = 1e-3,
        lr: float = 1e-2,
        epochs: int = 200,
        min_normal: int = 30,
        clip: float = 8.0,
        shrink: float = 10.0,
        interact: bool = False,
        seed: int = 0,
    ) -> None:
        if kind not in KINDS:
            raise SharedDetectorError(f"kind {kind!r}: use one of {KINDS}")
        self.kind, self.hidden, self.dropout = kind, hidden, dropout
        self.weight_decay, self.lr, self.epochs = weight_decay, lr, epochs
        self.min_normal, self.clip, self.shrink, self.seed = min_normal, clip, shrink, seed
        self.interact = interact

    def get_params(self) -> dict[str, Any]:
        keys = ("kind", "hidden", "dropout", "weight_decay", "lr", "epochs", "min_normal")
        return {k: getattr(self, k) for k in (*keys, "clip", "shrink", "interact", "seed")}

    # ---- input ----------------------------------------------------------------------------

    def _check(self, x: np.ndarray, gesture: np.ndarray, y: np.ndarray | None = None) -> None:
        if x.ndim != 2 or len(x) != len(gesture) or (y is not None and len(y) != len(x)):
            raise SharedDetectorError(
                f"X {x.shape}, gesture {len(gesture)}"
                + ("" if y is None else f", y {len(y)}")
                + ": need [N, F] and N labels"
            )
        if not np.isfinite(x).all():
            raise SharedDetectorError("features must be finite")
        if hasattr(self, "mean_") and x.shape[1] != self.mean_.shape[1]:
            raise SharedDetectorError(f"{x.shape[1]} features, fitted on {self.mean_.shape[1]}")

    def _gidx(self, gesture: np.ndarray) -> np.ndarray:
        """Row of each sample's gesture; unknown gestures get the last row (global stats)."""
        idx = {g: i for i, g in enumerate(self.gestures_)}
        return np.array([idx.get(str(g), len(self.gestures_)) for g in gesture], dtype=np.int64)

    def _inputs(self, x: np.ndarray, gi: np.ndarray) -> torch.Tensor:
        z = np.clip((x - self.mean_[gi]) / self.std_[gi], -self.clip, self.clip)
        onehot = np.zeros((len(x), len(self.gestures_)), dtype=np.float32)
        known = gi < len(self.gestures_)
        onehot[np.flatnonzero(known), gi[known]] = 1.0
        cols = [z.astype(np.float32), onehot]
        if self.interact:  # gesture x feature products: a slope per gesture and feature
            prod = onehot[:, :, None] * cols[0][:, None, :]
            cols.append(prod.reshape(len(x), prod.shape[1] * prod.shape[2]))  # (N may be 0)
        return torch.from_numpy(np.concatenate(cols, axis=1))

    def _normaliser(self, x: np.ndarray, gesture: np.ndarray, y: np.ndarray) -> None:
        normal = x[~y] if (~y).sum() >= 2 else x
        g_mean, g_std = normal.mean(0), normal.std(0)
        means, stds = [], []
        for g in self.gestures_:
            xs = x[(gesture == g) & ~y]
            if len(xs) >= self.min_normal:
                means.append(xs.mean(0))
                stds.append(xs.std(0))
            else:  # too few normal samples of this gesture: the global normal statistics
                means.append(g_mean)
                stds.append(g_std)
        means.append(g_mean)
        stds.append(g_std)
        self.mean_ = np.stack(means).astype(np.float64)
        self.std_ = np.maximum(np.stack(stds), 1e-6 + 1e-3 * g_std).astype(np.float64)

    # ---- fit / predict --------------------------------------------------------------------

    def fit(
        self,
        x: np.ndarray,
        gesture: np.ndarray,
        y: np.ndarray,
        sample_weight: np.ndarray | None = None,
    ) -> SharedDetector:
        """Fit normalisation and network on labelled samples; calibration stays the identity
        until `calibrate` is called on held-apart logits."""
        x, gesture = np.asarray(x, np.float64), np.asarray(gesture).astype(str)
        y = np.asarray(y, dtype=bool)
        self._check(x, gesture, y)
        self.gestures_ = sorted(set(gesture.tolist()), key=gesture_key)
        self._normaliser(x, gesture, y)
        inp = self._inputs(x, self._gidx(gesture))
        torch.manual_seed(self.seed)
        self.net_ = _net(self.kind, inp.shape[1], self.hidden, self.dropout)
        opt = torch.optim.Adam(self.net_.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        target = torch.from_numpy(y.astype(np.float32))
        w = None if sample_weight is None else torch.as_tensor(sample_weight, dtype=torch.float32)
        loss_fn = nn.BCEWithLogitsLoss(weight=w)
        self.net_.train()
        for _ in range(self.epochs):
            opt.zero_grad()
            loss = loss_fn(self.net_(inp).squeeze(1), target)
            loss.backward()
            opt.step()
        self.net_.eval()
        self.calib_: dict[str, tuple[float, float]] = {}
        return self

    def decision_function(self, x: np.ndarray, gesture: np.ndarray) -> np.ndarray:
        """Uncalibrated logits [N]."""
        x, gesture = np.asarray(x, np.float64), np.asarray(gesture).astype(str)
        self._check(x, gesture)
        with torch.no_grad():
            return self.net_(self._inputs(x, self._gidx(gesture))).squeeze(1).double().numpy()

    def calibrate(self, logits: np.ndarray, gesture: np.ndarray, y: np.ndarray) -> SharedDetector:
        """Per-gesture Platt scaling fitted on held-apart logits (validation or out-of-fold)."""
        gesture, y = np.asarray(gesture).astype(str), np.asarray(y, dtype=bool)
        logits = np.asarray(logits, float)
        self.calib_ = {
            g: platt_fit(logits[gesture == g], y[gesture == g], self.shrink)
            for g in self.gestures_
            if np.any(gesture == g)
        }
        return self

    def calibrated(self, logits: np.ndarray, gesture: np.ndarray) -> np.ndarray:
        """P(erroneous) from logits with each gesture's (a, b) (identity where none)."""
        gesture = np.asarray(gesture).astype(str)
        ab = np.array([self.calib_.get(g, (1.0, 0.0)) for g in gesture]).reshape(-1, 2)
        return _sigmoid(ab[:, 0] * np.asarray(logits, float) + ab[:, 1])

    def predict_proba(self, x: np.ndarray, gesture: np.ndarray) -> np.ndarray:
        """Calibrated P(erroneous) [N]."""
        return self.calibrated(self.decision_function(x, gesture), gesture)

    # ---- state ----------------------------------------------------------------------------

    def to_state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """(tensors for torch.save, JSON-able config) of a fitted model."""
        tensors = {f"net.{k}": v.detach().clone() for k, v in self.net_.state_dict().items()}
        tensors["mean"] = torch.from_numpy(self.mean_.copy())
        tensors["std"] = torch.from_numpy(self.std_.copy())
        config = {
            "format": FORMAT,
            "params": self.get_params(),
            "gestures": list(self.gestures_),
            "n_features": int(self.mean_.shape[1]),
            "calibration": {g: list(ab) for g, ab in self.calib_.items()},
        }
        return tensors, config

    @classmethod
    def from_state(
        cls, tensors: Mapping[str, torch.Tensor], config: Mapping[str, Any]
    ) -> SharedDetector:
        """The model of `to_state()` (tensors as loaded with torch.load(weights_only=True))."""
        if config.get("format") != FORMAT:
            raise SharedDetectorError(f"state format {config.get('format')!r}, need {FORMAT!r}")
        try:
            m = cls(**config["params"])
            m.gestures_ = list(config["gestures"])
            m.mean_ = tensors["mean"].double().numpy().copy()
            m.std_ = tensors["std"].double().numpy().copy()
            n_f, n_g = int(config["n_features"]), len(m.gestures_)
            n_in = n_f + n_g + (n_f * n_g if m.interact else 0)
            m.net_ = _net(m.kind, n_in, m.hidden, m.dropout)
            m.net_.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
            m.calib_ = {g: (float(a), float(b)) for g, (a, b) in config["calibration"].items()}
        except (KeyError, TypeError, RuntimeError, ValueError) as exc:
            raise SharedDetectorError(f"damaged shared-detector state: {exc}") from exc
        m.net_.eval()
        return m


def identity_scores(gesture_train: Sequence, y_train: np.ndarray, gesture: Sequence) -> np.ndarray:
    """The gesture-identity baseline: each sample scored with its gesture's training error
    rate (the overall rate for a gesture not seen in training)."""
    gt, y = np.asarray(gesture_train).astype(str), np.asarray(y_train, bool)
    rates = {g: float(y[gt == g].mean()) for g in np.unique(gt)}
    overall = float(y.mean()) if len(y) else 0.0
    return np.array([rates.get(str(g), overall) for g in gesture])
