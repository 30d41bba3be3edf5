"""Gesture-specific erroneous-gesture detectors: a library of small 1D-CNN binary classifiers.

The method of Yasar & Alemzadeh (DSN 2020): for each gesture, a classifier that looks at a
short causal window of kinematic features (w samples at the model rate, ending at the
current sample, stride 1) and says whether the gesture is being performed erroneously. The
current gesture (from the context estimator, or the truth for perfect boundaries) picks the
classifier. Architecture per gesture: Conv1d(F -> 512) -> ReLU -> Conv1d(512 -> 128) -> ReLU
-> Dropout -> Flatten -> Dense 32 -> ReLU -> Dense 16 -> ReLU -> Dense 1 -> sigmoid (sizes
configurable; tests use tiny ones). Trained with Adam, class-weighted binary cross-entropy
(weights balanced per gesture) and early stopping on a validation split.

A gesture with no erroneous example in training gets no detector and always reports safe
(p_unsafe = 0), as the method does; so does a gesture never seen in training. (A gesture with
only erroneous examples gets the constant 1.) `context=False` gives the method's non-context
baseline: one classifier of the same kind over all gestures.

Feature groups (`select_features`, in `monitors.detect.feature_groups`): C tool position,
R rotation matrix, G grasper angle, V linear + angular velocity, J joint positions.

scikit-learn contract: configuration in the constructor, `fit`, `predict_proba`, learned
state in attributes ending in `_`. The fitted library holds no stream state: `stream(backend)`
gives a `DetectorStream` whose `step(x_t, gesture)` keeps the ring buffer of the last w
samples and agrees with the batch path (tested). Weights save as a flat state dict
(`torch.save`, loaded with `torch.load(weights_only=True)`) next to a JSON config; optional
ONNX graphs (`export_onnx`, loaded by `attach_onnx`) run under onnxruntime with one thread
when a stream or `predict_proba` asks for backend "onnx".
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from monitors.detect.feature_groups import (
    CNN,
    GROUPS,
    DetectorError,
    _Proba,
    causal_windows,
    feature_names,
    select_features,
    select_sample,
)
from twin.progress import Meter
from twin.types import gesture_key

__all__ = [
    "ALL", "GROUPS", "CNN", "DetectorError", "DetectorStream", "ErrorDetectors",
    "causal_windows", "feature_names", "select_features", "select_sample",
]  # fmt: skip

ALL = "*"  # key of the non-context classifier
FORMAT = "twin.detectors/1"


# ---- the detector library ------------------------------------------------------------------


class ErrorDetectors:
    """Library of gesture-specific (or, with context=False, one global) error classifiers."""

    def __init__(
        self,
        window: int = 5,
        conv: Sequence[int] = (512, 128),
        dense: Sequence[int] = (32, 16),
        kernel_size: int = 3,
        dropout: float = 0.2,
        context: bool = True,
        epochs: int = 30,
        batch_size: int = 256,
        lr: float = 1e-3,
        patience: int = 5,
        val_fraction: float = 0.2,
        class_weight: str | None = "balanced",
        min_errors: int = 1,
        seed: int = 0,
        progress: bool = False,
    ) -> None:
        self.window = window
        self.conv = tuple(conv)
        self.dense = tuple(dense)
        self.kernel_size = kernel_size
        self.dropout = dropout
        self.context = context
        self.epochs = epochs
        self.batch_size = batch_size
        self.lr = lr
        self.patience = patience
        self.val_fraction = val_fraction
        self.class_weight = class_weight
        self.min_errors = min_errors
        self.seed = seed
        self.progress = progress
        self.onnx_: dict[str, Any] | None = None  # ONNX sessions (attach_onnx), per gesture

    _PARAMS = (
        "window", "conv", "dense", "kernel_size", "dropout", "context", "epochs", "batch_size",
        "lr", "patience", "val_fraction", "class_weight", "min_errors", "seed", "progress",
    )  # fmt: skip

    def get_params(self) -> dict[str, Any]:
        return {
            k: (list(v) if isinstance(v, tuple) else v)
            for k in self._PARAMS
            for v in [getattr(self, k)]
        }

    # ---- inputs ----------------------------------------------------------------------------

    def _check_params(self) -> None:
        if not (isinstance(self.window, int) and self.window >= 1):
            raise DetectorError(f"window must be a positive integer, got {self.window!r}")
        if self.class_weight not in (None, "balanced"):
            raise DetectorError(
                f"class_weight must be None or 'balanced', not {self.class_weight!r}"
            )

    def _as_trials(self, X, y=None, gestures=None, fitting=False):
        """Normalise the accepted inputs to (list of [N_i, w, F] windows, ys, gestures)."""
        w = self.window
        if isinstance(X, np.ndarray) and X.ndim == 3:
            if X.shape[1] != w:
                raise DetectorError(f"windows of length {X.shape[1]}, detector window is {w}")
            Xs, ys, gs, windowed = [X], [y], [gestures], True
        elif isinstance(X, np.ndarray) and X.ndim == 2:
            Xs, ys, gs, windowed = [X], [y], [gestures], False
        elif isinstance(X, Sequence) and not isinstance(X, str | bytes):
            Xs, windowed = list(X), False
            ys = [None] * len(Xs) if y is None else list(y)
            gs = [None] * len(Xs) if gestures is None else list(gestures)
            if len(ys) != len(Xs) or len(gs) != len(Xs):
                raise DetectorError(
                    f"{len(Xs)} trials but {len(ys)} label and {len(gs)} gesture arrays"
                )
        else:
            raise DetectorError(
                "X must be windows [M, w, F], one trial [N, F] or a list of [N_i, F] arrays"
            )
        out_x, out_y, out_g = [], [], []
        for i, (x, yy, g) in enumerate(zip(Xs, ys, gs, strict=True)):
            x = np.asarray(x, dtype=np.float32)
            if x.ndim != (3 if windowed else 2):
                raise DetectorError(f"trial {i}: features of shape {x.shape}, expected [N, F]")
            n, f = len(x), x.shape[-1]
            expected = getattr(self, "n_features_in_", None) if not fitting else None
            if expected is not None and f != expected:
                raise DetectorError(
                    f"trial {i}: {f} features, the detectors were fit on {expected}"
                )
            bad = np.argwhere(~np.isfinite(x.reshape(n, -1)))
            if len(bad):
                raise DetectorError(f"trial {i}, sample {bad[0][0]}: non-finite feature value")
            if fitting:
                if yy is None:
                    raise DetectorError(f"trial {i}: no labels y")
                yy = np.asarray(yy)
                if yy.shape != (n,):
                    raise DetectorError(f"trial {i}: {yy.shape} labels for {n} samples")
                if not np.isin(yy, (0, 1)).all():
                    raise DetectorError(f"trial {i}: labels must be 0/1 or bool")
                out_y.append(yy.astype(bool))
            if self.context:
                if g is None:
                    raise DetectorError(f"trial {i}: context detectors need the gesture labels")
                g = np.asarray(g).astype(str)
                if g.shape != (n,):
                    raise DetectorError(f"trial {i}: {g.shape} gesture labels for {n} samples")
            else:
                g = np.full(n, ALL)
            out_x.append(x if windowed else causal_windows(x, self.window))
            out_g.append(g)
        return out_x, out_y, out_g, windowed

    # ---- fitting ---------------------------------------------------------------------------

    def fit(
        self,
        X: np.ndarray | Sequence[np.ndarray],
        y: np.ndarray | Sequence[np.ndarray],
        gestures: np.ndarray | Sequence[np.ndarray] | None = None,
        feature_names: Sequence[str] | None = None,
        sample_weight: np.ndarray | Sequence[np.ndarray] | None = None,
    ) -> ErrorDetectors:
        """Fit one classifier per gesture (or one over all with context=False).

        `sample_weight` (shaped like y) multiplies each window's loss; weight 0 leaves a
        window out of the loss and of the class counts (monitors.detect.targets.training_weights).

        X: windows [M, w, F] with y [M] / gestures [M] (the label of a window is that of its
        last sample), or per-trial features [N_i, F] with per-sample labels (windows are made
        causally, stride 1). Per-trial input holds out whole trials for early stopping.
        """
        self._check_params()
        Xw, ys, gs, _ = self._as_trials(X, y, gestures, fitting=True)
        rng = np.random.default_rng(self.seed)
        flat = np.concatenate([x[:, -1] for x in Xw]) if Xw else np.zeros((0, 0))
        if len(flat) == 0:
            raise DetectorError("fit: no samples")
        self.n_features_in_ = int(flat.shape[1])
        if feature_names is not None and len(feature_names) != self.n_features_in_:
            raise DetectorError(
                f"{len(feature_names)} feature names for {self.n_features_in_} features"
            )
        self.feature_names_ = list(feature_names) if feature_names is not None else None
        self.mean_ = flat.astype(np.float64).mean(0)
        sd = flat.astype(np.float64).std(0)
        self.scale_ = np.where(sd > 1e-12, sd, 1.0)  # constant features: leave unscaled
        val_trial = self._val_trials(len(Xw), rng)
        W = np.concatenate(Xw)
        Y = np.concatenate(ys)
        G = np.concatenate(gs)
        T = np.concatenate([np.full(len(x), val_trial[i]) for i, x in enumerate(Xw)])
        S = _weights(sample_weight, [len(x) for x in Xw])
        keep = S > 0  # weight 0: in neither class (e.g. a fault-free prefix, docs/alarms.md)
        W, Y, G, T, S = W[keep], Y[keep], G[keep], T[keep], S[keep]
        W = self._standardise(W)
        names = sorted({str(g) for g in G}, key=gesture_key)
        self.gestures_ = names
        self.models_: dict[str, CNN] = {}
        self.constant_: dict[str, float] = {}
        self.class_weights_: dict[str, list[float]] = {}
        self.history_: dict[str, dict[str, Any]] = {}
        desc = "detectors" if self.context else "non-context detector"
        meter = Meter(desc, len(names), "gesture", self.progress)
        for g in names:
            m = G == g
            self._fit_one(g, W[m], Y[m], T[m], rng, S[m])
            meter.step(**_epoch_values(self.history_[g]))
        meter.close()
        self.onnx_ = None  # graphs of earlier weights never score these
        return self

    def _val_trials(self, n_trials: int, rng: np.random.Generator) -> np.ndarray:
        """Per trial: True = validation. Fewer than 2 trials: windows are split instead."""
        out = np.zeros(n_trials, bool)
        if n_trials >= 2 and self.val_fraction > 0:
            k = max(1, int(round(self.val_fraction * n_trials)))
            out[rng.permutation(n_trials)[:k]] = True
        return out

    def _fit_one(self, g: str, W: np.ndarray, Y: np.ndarray, V: np.ndarray, rng, S=None) -> None:
        n_pos, n_neg = int(Y.sum()), int((~Y).sum())
        hist = {"n_pos": n_pos, "n_neg": n_neg}
        if n_pos < self.min_errors or n_neg == 0:
            self.constant_[g] = 0.0 if n_pos < self.min_errors else 1.0
            self.history_[g] = hist | {"detector": False}
            return
        tr, va = self._split(Y, V, rng)
        if self.class_weight == "balanced":
            wts = [len(Y) / (2.0 * n_neg), len(Y) / (2.0 * n_pos)]
        else:
            wts = [1.0, 1.0]
        self.class_weights_[g] = wts
        torch.manual_seed(int(rng.integers(2**31)))
        net = self._new_net()
        epochs, best = self._train(net, W, Y, tr, va, wts, rng, S)
        self.models_[g] = net.eval()
        self.history_[g] = hist | {"detector": True, "epochs": epochs, "best_val_loss": best}

    def _split(self, Y: np.ndarray, V: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
        """Train/validation indices: the held-out trials if both classes stay in training,
        else a random stratified split of the windows."""
        idx = np.arange(len(Y))
        if V.any() and (~V).any() and Y[~V].any() and (~Y[~V]).any():
            return idx[~V], idx[V]
        if self.val_fraction <= 0:
            return idx, idx[:0]
        va = []
        for cls in (True, False):
            c = rng.permutation(idx[Y == cls])
            va.append(c[: int(math.floor(self.val_fraction * len(c)))])
        va = np.concatenate(va)
        return np.setdiff1d(idx, va), va

    def _new_net(self) -> CNN:
        return CNN(
            self.n_features_in_, self.window, self.conv, self.dense, self.kernel_size,
            self.dropout,
        )  # fmt: skip

    def _train(self, net, W, Y, tr, va, wts, rng, S=None) -> tuple[int, float]:
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        Xt = torch.from_numpy(np.ascontiguousarray(W))
        Yt = torch.from_numpy(Y.astype(np.float32))
        Wt = torch.where(Yt > 0.5, wts[1], wts[0])
        if S is not None:
            Wt = Wt * torch.from_numpy(np.asarray(S, dtype=np.float32))
        best, best_state, stale, done = math.inf, None, 0, 0
        for epoch in range(1, self.epochs + 1):
            done = epoch
            net.train()
            for b in np.array_split(rng.permutation(tr), max(1, len(tr) // self.batch_size)):
                bi = torch.from_numpy(b)
                loss = nn.functional.binary_cross_entropy_with_logits(
                    net(Xt[bi]), Yt[bi], weight=Wt[bi]
                )
                opt.zero_grad()
                loss.backward()
                opt.step()
            if len(va) == 0:
                continue
            vl = self._loss(net, Xt, Yt, Wt, va)
            if vl < best - 1e-6:
                best, stale = vl, 0
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
            else:
                stale += 1
                if stale >= self.patience:
                    break
        if best_state is not None:
            net.load_state_dict(best_state)
        return done, (float(best) if math.isfinite(best) else float("nan"))

    @staticmethod
    def _loss(net, Xt, Yt, Wt, idx) -> float:
        net.eval()
        bi = torch.from_numpy(idx)
        with torch.inference_mode():
            return float(
                nn.functional.binary_cross_entropy_with_logits(
                    net(Xt[bi]), Yt[bi], weight=Wt[bi], reduction="sum"
                )
                / Wt[bi].sum()
            )

    def _standardise(self, W: np.ndarray) -> np.ndarray:
        return ((W - self.mean_) / self.scale_).astype(np.float32)

    # ---- prediction ------------------------------------------------------------------------

    def _fitted(self) -> None:
        if not hasattr(self, "gestures_"):
            raise DetectorError("the detectors are not fitted (call fit or load)")

    def predict_proba(
        self,
        X: np.ndarray | Sequence[np.ndarray],
        gestures: np.ndarray | Sequence[np.ndarray] | None = None,
        backend: str = "torch",
    ) -> np.ndarray | list[np.ndarray]:
        """p_unsafe per window / sample: [M] for windows or one trial, a list for trials.

        Gestures without a detector (no errors in training, or unseen) score 0. `backend`:
        "torch", or "onnx" (the graphs `attach_onnx` loaded).
        """
        self._fitted()
        onnx = self._sessions(backend)
        Xw, _, gs, windowed = self._as_trials(X, None, gestures)
        out = [self._score(self._standardise(x), g, onnx) for x, g in zip(Xw, gs, strict=True)]
        single = isinstance(X, np.ndarray)
        return out[0] if single else out

    def _sessions(self, backend: str) -> dict[str, Any] | None:
        """The ONNX sessions for backend "onnx", None for "torch"; DetectorError otherwise."""
        if backend == "torch":
            return None
        if backend != "onnx":
            raise DetectorError(f"backend must be 'torch' or 'onnx', not {backend!r}")
        if self.onnx_ is None:
            raise DetectorError("backend 'onnx': no ONNX graphs attached (attach_onnx)")
        return self.onnx_

    def _score(self, W: np.ndarray, G: np.ndarray, onnx=None) -> np.ndarray:
        p = np.zeros(len(W))
        for g in np.unique(G):
            m = G == g
            if g in self.constant_:
                p[m] = self.constant_[g]
            elif g in self.models_:
                p[m] = self._forward(g, W[m], onnx)
        return p

    def _forward(self, g: str, W: np.ndarray, onnx=None) -> np.ndarray:
        if onnx is not None:
            return onnx[g].run(None, {"window": np.ascontiguousarray(W)})[0].astype(float)
        net = self.models_[g]
        out = []
        with torch.inference_mode():
            for i in range(0, len(W), 4096):
                out.append(torch.sigmoid(net(torch.from_numpy(W[i : i + 4096]))).numpy())
        return np.concatenate(out).astype(float)

    # ---- streaming -------------------------------------------------------------------------

    def stream(self, backend: str = "torch") -> DetectorStream:
        """Fresh per-stream state (the window ring); `backend` "torch" or "onnx"."""
        self._fitted()
        return DetectorStream(self, self._sessions(backend))

    # ---- persistence -----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable configuration and non-tensor learned state."""
        self._fitted()
        return {
            "format": FORMAT,
            "params": self.get_params(),
            "n_features_in_": self.n_features_in_,
            "feature_names_": self.feature_names_,
            "gestures_": list(self.gestures_),
            "detectors": sorted(self.models_, key=gesture_key),
            "constant_": dict(self.constant_),
            "class_weights_": dict(self.class_weights_),
            "mean_": self.mean_.tolist(),
            "scale_": self.scale_.tolist(),
            "history_": self.history_,
        }

    def state_dict(self) -> dict[str, torch.Tensor]:
        """All weights as one flat {"<gesture>/<param>": tensor} dict (weights_only-safe)."""
        return {
            f"{g}/{k}": v for g, net in self.models_.items() for k, v in net.state_dict().items()
        }

    @classmethod
    def from_state(cls, d: Mapping[str, Any], state: Mapping[str, torch.Tensor]) -> ErrorDetectors:
        """Rebuild from `to_dict()` and `state_dict()`; DetectorError names what is wrong."""
        if d.get("format") != FORMAT:
            raise DetectorError(f"detector config: format {d.get('format')!r}, expected {FORMAT!r}")
        try:
            det = cls(**d["params"])
            det.n_features_in_ = int(d["n_features_in_"])
            det.feature_names_ = d["feature_names_"]
            det.gestures_ = [str(g) for g in d["gestures_"]]
            det.constant_ = {str(k): float(v) for k, v in d["constant_"].items()}
            det.class_weights_ = dict(d.get("class_weights_", {}))
            det.mean_ = np.asarray(d["mean_"], dtype=float)
            det.scale_ = np.asarray(d["scale_"], dtype=float)
            det.history_ = dict(d.get("history_", {}))
            wanted = list(d["detectors"])
        except (KeyError, TypeError) as e:
            raise DetectorError(f"detector config: missing or bad key {e}") from None
        det.models_ = {}
        for g in wanted:
            net = det._new_net()
            prefix = f"{g}/"
            sd = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
            try:
                net.load_state_dict(sd)
            except RuntimeError as e:
                first = str(e).splitlines()[0]
                raise DetectorError(f"weights of detector {g!r} do not fit: {first}") from None
            det.models_[g] = net.eval()
        return det

    def save(self, folder: str | Path, name: str = "detectors") -> tuple[Path, Path]:
        """Write `<name>.json` (config) and `<name>.pt` (weights) into folder."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        js, pt = folder / f"{name}.json", folder / f"{name}.pt"
        js.write_text(json.dumps(self.to_dict(), indent=1))
        torch.save(self.state_dict(), pt)
        return js, pt

    @classmethod
    def load(cls, folder: str | Path, name: str = "detectors", backend: str = "torch"):
        """Read what `save` wrote (`torch.load(weights_only=True)`; nothing is unpickled).

        backend="onnx" also attaches the graphs `export_onnx` wrote (`attach_onnx`), so
        that streams and `predict_proba` can run them under onnxruntime.
        """
        folder = Path(folder)
        js, pt = folder / f"{name}.json", folder / f"{name}.pt"
        for p in (js, pt):
            if not p.is_file():
                raise DetectorError(f"{p}: no such file")
        try:
            d = json.loads(js.read_text())
        except json.JSONDecodeError as e:
            raise DetectorError(f"{js}: not valid JSON ({e})") from None
        try:
            state = torch.load(pt, weights_only=True, map_location="cpu")
        except Exception as e:  # noqa: BLE001 - torch raises many types for a bad file
            raise DetectorError(f"{pt}: cannot load weights ({type(e).__name__}: {e})") from None
        det = cls.from_state(d, state)
        if backend == "onnx":
            det.attach_onnx(folder, name)
        elif backend != "torch":
            raise DetectorError(f"backend must be 'torch' or 'onnx', not {backend!r}")
        return det

    def export_onnx(self, folder: str | Path, name: str = "detectors") -> dict[str, Path]:
        """One `<name>.<gesture>.onnx` per detector (input "window" [B, w, F] -> p_unsafe)."""
        self._fitted()
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        dummy = torch.zeros(1, self.window, self.n_features_in_)
        out = {}
        with warnings.catch_warnings():
            # The torch.export-based exporter needs onnxscript (not installed): use the
            # TorchScript one, which warns that it is deprecated.
            warnings.simplefilter("ignore", DeprecationWarning)
            for g, net in self.models_.items():
                out[g] = self._export_one(g, net, dummy, folder, name)
        return out

    def _export_one(self, g: str, net: CNN, dummy: torch.Tensor, folder: Path, name: str) -> Path:
        path = folder / f"{name}.{_file_key(g)}.onnx"
        torch.onnx.export(
            _Proba(net).eval(), (dummy,), str(path), input_names=["window"],
            output_names=["p_unsafe"], dynamic_axes={"window": {0: "batch"}}, dynamo=False,
        )  # fmt: skip
        return path

    def attach_onnx(self, folder: str | Path, name: str = "detectors") -> None:
        """Load the graphs `export_onnx` wrote (onnxruntime, 1 thread) for backend "onnx";
        which backend runs is chosen per call (`stream`, `predict_proba`)."""
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        sessions = {}
        for g in self.models_:
            path = Path(folder) / f"{name}.{_file_key(g)}.onnx"
            if not path.is_file():
                raise DetectorError(f"{path}: no such file (run export_onnx first)")
            sessions[g] = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.onnx_ = sessions


class DetectorStream:
    """One stream through a fitted detector library: `step(x_t, gesture) -> p_unsafe`."""

    def __init__(self, det: ErrorDetectors, onnx: dict[str, Any] | None = None) -> None:
        self.det, self._onnx = det, onnx
        self._mean, self._scale = det.mean_, det.scale_
        self.reset()

    def reset(self) -> None:
        """Forget the stream's past (the next sample fills the whole window)."""
        self._ring: np.ndarray | None = None
        self._pos = 0

    def step(self, x_t: np.ndarray, gesture: str | None = None) -> float:
        """One model-rate sample's features [F] and the current gesture -> p_unsafe."""
        det = self.det
        x = np.asarray(x_t, dtype=np.float32)
        if x.shape != (det.n_features_in_,):
            raise DetectorError(f"step: {x.shape} features, expected ({det.n_features_in_},)")
        if not np.isfinite(x).all():
            raise DetectorError("step: non-finite feature value")
        xs = ((x - self._mean) / self._scale).astype(np.float32)
        w = det.window
        if self._ring is None:
            self._ring = np.repeat(xs[None], 2 * w, axis=0)  # doubled: the window is one slice
            self._pos = 0
        # Write each sample twice so that ring[pos+1 : pos+1+w] is always the ordered window.
        p = self._pos = (self._pos + 1) % w
        self._ring[p + w - 1] = xs
        if p >= 1:
            self._ring[p - 1] = xs
        else:
            self._ring[2 * w - 1] = xs
        g = ALL if not det.context else str(gesture or "")
        if g in det.constant_:
            return det.constant_[g]
        if g not in det.models_:
            return 0.0
        return float(det._forward(g, self._ring[None, p : p + w], self._onnx)[0])


def _file_key(g: str) -> str:
    return "all" if g == ALL else "".join(c if c.isalnum() else "_" for c in g)


def _weights(sample_weight, lengths: list[int]) -> np.ndarray:
    """Per-window weights, concatenated over trials (1 everywhere without weights)."""
    n = sum(lengths)
    if sample_weight is None:
        return np.ones(n)
    parts = [sample_weight] if isinstance(sample_weight, np.ndarray) else list(sample_weight)
    w = np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts]) if parts else []
    if len(w) != n or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise DetectorError(f"sample_weight: {len(w)} finite weights >= 0 needed for {n} windows")
    return np.asarray(w)


def _epoch_values(hist: dict[str, Any]) -> dict[str, float | int]:
    """What a detector's progress line shows: epochs trained and the best validation loss."""
    if not hist.get("detector"):
        return {}
    return {"epochs": int(hist["epochs"]), "val_loss": float(hist["best_val_loss"])}
