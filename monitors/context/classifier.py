"""Causal gesture classifiers (the context estimator's learned part), in torch.

Two strictly causal models behind one scikit-learn style estimator contract (configuration
in the constructor, `fit(X_list, y_list)` on per-trial [N_i, F] arrays and per-trial gesture
labels, "" frames ignored; `predict_proba(X) -> [N, C]`; learned state in `classes_`,
`mean_`, `scale_`, `model_`, `history_`):

- `LSTMGestureClassifier`: the baseline of Yasar & Alemzadeh (DSN 2020) — stacked LSTM
  (512 -> 96), batch normalisation, dense 64 ReLU, softmax, one sample per step; Adam with
  step decay, dropout, early stopping on held-out validation trials.
- `TCNGestureClassifier`: a single-stage MS-TCN style network whose dilated convolutions are
  padded on the left only, so output t sees inputs <= t; receptive field 1 + (k-1)(2^L - 1)
  samples (2047 = 68 s at 30 Hz with the defaults).

`model.stream(backend)` gives per-stream state with `.step(x_t) -> probs` (recurrent state,
or one ring buffer per TCN layer) that matches `predict_proba` to float precision; the fitted
model never holds stream state. Backends: "torch" (eager), "onnx" (the step graph
`export_onnx()` wrote, loaded by `attach_onnx`, run by `OnnxStream`) and "fast" (the TCN's
step in numpy, else ONNX when attached, else torch). Networks and streams live in
`monitors.context.nets`.
`save(prefix)` writes `prefix.json` (configuration, classes) + `prefix.pt` (tensors only);
`load_classifier(prefix)` reads them back with `torch.load(weights_only=True)`.
"""

from __future__ import annotations

import copy
import inspect
import json
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from monitors.context.ensemble import GestureEnsemble
from monitors.context.nets import (
    ContextError,
    NumpyTCNStream,
    OnnxStream,
    TorchStream,
    _LSTMNet,
    _LSTMStep,
    _TCNNet,
    _TCNStep,
    model_paths,
)
from twin.progress import Meter
from twin.types import gesture_key, runs

__all__ = [
    "BACKENDS", "ContextError", "GestureEnsemble", "LSTMGestureClassifier", "NumpyTCNStream",
    "OnnxStream", "TCNGestureClassifier", "TorchStream", "load_classifier",
]  # fmt: skip

BACKENDS = ("torch", "onnx", "fast")  # inference backends a stream can run on


# ---------------------------------------------------------------------------- estimator
class _CausalGestureClassifier:
    """Shared training loop, inference, streaming and persistence (subclasses build nets)."""

    kind = ""

    def __init__(
        self,
        *,
        epochs: int = 60,
        lr: float = 1e-3,
        lr_step: int = 20,
        lr_gamma: float = 0.5,
        batch_size: int = 4,
        dropout: float = 0.2,
        weight_decay: float = 0.0,
        patience: int = 15,
        val_fraction: float = 0.15,
        label_smoothing: float = 0.0,  # > 0 flattens p, which the Markov prior then divides by f
        smooth_weight: float = 0.0,
        phase_weight: float = 0.0,
        noise_std: float = 0.0,
        time_warp: float = 0.0,
        chunk: int = 0,
        seed: int = 0,
        verbose: bool = False,
        progress: bool = False,
    ) -> None:
        self.epochs = epochs
        self.lr = lr
        self.lr_step = lr_step
        self.lr_gamma = lr_gamma
        self.batch_size = batch_size
        self.dropout = dropout
        self.weight_decay = weight_decay
        self.patience = patience
        self.val_fraction = val_fraction
        self.label_smoothing = label_smoothing
        self.smooth_weight = smooth_weight
        # > 0: an auxiliary loss, the weight of the squared error of a regression of how far
        # into its gesture each frame is (0 at the onset, 1 at the end: `_segment_phase`), read
        # from the classifier's encoding. A causal network cannot see the gesture's end, so it
        # learns the expected progress, which is how long the gesture has run against its usual
        # length (after van Amsterdam et al., "Multi-task recurrent neural network for surgical
        # gesture recognition and progress prediction", ICRA 2020)
        self.phase_weight = phase_weight
        self.noise_std = noise_std
        self.time_warp = time_warp
        self.chunk = chunk
        self.seed = seed
        self.verbose = verbose
        self.progress = progress  # epoch lines (twin.progress): loss, val_acc, ETA

    # -- configuration ------------------------------------------------------------
    def get_params(self) -> dict[str, Any]:
        names = [
            p
            for c in type(self).__mro__
            if "__init__" in c.__dict__ and c is not object
            for p in inspect.signature(c.__init__).parameters
            if p not in ("self", "kwargs")
        ]
        return {n: getattr(self, n) for n in dict.fromkeys(names)}

    def _build(self, n_in: int, n_out: int) -> nn.Module:
        raise NotImplementedError

    def _step_module(self) -> nn.Module:
        raise NotImplementedError

    # -- validation ---------------------------------------------------------------
    def _check_X(self, X: np.ndarray, where: str) -> np.ndarray:
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 2:
            raise ContextError(f"{where}: features must be [N, F], got shape {X.shape}")
        n = getattr(self, "n_features_in_", X.shape[1])
        if X.shape[1] != n:
            raise ContextError(f"{where}: {X.shape[1]} features, model expects {n}")
        if not np.isfinite(X).all():
            i, j = np.argwhere(~np.isfinite(X))[0]
            raise ContextError(f"{where}: non-finite feature {j} at sample {i}")
        return X

    def _encode_labels(self, y: Sequence[str], n: int, where: str) -> np.ndarray:
        y = np.asarray(y).astype(str)
        if y.shape != (n,):
            raise ContextError(f"{where}: {y.shape} labels for {n} samples")
        idx = {g: i for i, g in enumerate(self.classes_)}
        return np.array([idx.get(g, -1) for g in y], dtype=np.int64)

    # -- training -----------------------------------------------------------------
    def fit(
        self,
        X_list: Sequence[np.ndarray],
        y_list: Sequence[Sequence[str]],
        feature_names: Sequence[str] | None = None,
        groups: Sequence[Any] | None = None,
    ) -> _CausalGestureClassifier:
        """Train on per-trial features and labels ("" = unlabelled, ignored in the loss).

        `groups` (one id per array) keeps arrays of one recording together when the
        validation trials are drawn (e.g. the phases of a subsampled trial).
        """
        if len(X_list) != len(y_list) or not len(X_list):
            raise ContextError(f"{len(X_list)} feature arrays for {len(y_list)} label arrays")
        self.__dict__.pop("_stream_proto", None)  # made from the old weights
        self.n_features_in_ = int(np.shape(X_list[0])[-1])  # every trial must match trial 0
        Xs = [self._check_X(X, f"trial {i}") for i, X in enumerate(X_list)]
        if feature_names is not None and len(feature_names) != self.n_features_in_:
            raise ContextError(
                f"{len(feature_names)} feature names for {self.n_features_in_} features"
            )
        labels = {str(g) for y in y_list for g in np.asarray(y).astype(str)} - {""}
        if len(labels) < 2:
            raise ContextError(f"need at least 2 gesture classes, got {sorted(labels)}")
        self.classes_ = np.array(sorted(labels, key=gesture_key))
        ys = [
            self._encode_labels(y, len(X), f"trial {i}")
            for i, (X, y) in enumerate(zip(Xs, y_list, strict=True))
        ]
        self.feature_names_in_ = None if feature_names is None else list(feature_names)
        allx = np.concatenate(Xs)
        self.mean_ = allx.mean(axis=0).astype(np.float32)
        self.scale_ = np.maximum(allx.std(axis=0), 1e-6).astype(np.float32)
        Xs = [(X - self.mean_) / self.scale_ for X in Xs]
        rng = np.random.default_rng(self.seed)
        torch.manual_seed(self.seed)  # weight init and dropout draw from torch's generator
        val, train = self._split(len(Xs), groups, rng)
        self.val_groups_ = [int(i) for i in val]  # arrays held out for early stopping
        self.model_ = self._build(self.n_features_in_, len(self.classes_))
        if self.phase_weight > 0 and not hasattr(self.model_, "phase"):
            raise ContextError(f"phase_weight: the {self.kind} classifier has no phase head")
        self._train(Xs, ys, train, val, rng)
        return self

    def _split(self, n: int, groups, rng: np.random.Generator):
        """Validation / training array indices; whole groups (recordings) go to one side."""
        g = np.arange(n) if groups is None else np.asarray(groups)
        if len(g) != n:
            raise ContextError(f"{len(g)} groups for {n} trials")
        uniq = rng.permutation(np.unique(g))
        n_val = int(round(self.val_fraction * len(uniq))) if len(uniq) >= 3 else 0
        n_val = max(n_val, 1) if self.val_fraction > 0 and len(uniq) >= 3 else n_val
        is_val = np.isin(g, uniq[:n_val])
        return np.flatnonzero(is_val), np.flatnonzero(~is_val)

    def _augment(self, x: np.ndarray, y: np.ndarray, rng: np.random.Generator):
        """(x, y) time-warped and x noised."""
        if self.time_warp > 0 and len(x) > 2:
            r = rng.uniform(1 - self.time_warp, 1 + self.time_warp)
            m = max(2, int(round(len(x) * r)))
            src = np.linspace(0, len(x) - 1, m)
            lo = np.floor(src).astype(int)
            hi = np.minimum(lo + 1, len(x) - 1)
            w = (src - lo)[:, None].astype(np.float32)
            near = np.rint(src).astype(int)
            x, y = x[lo] * (1 - w) + x[hi] * w, y[near]
        if self.noise_std > 0:
            x = x + rng.normal(0, self.noise_std, x.shape).astype(np.float32)
        return x, y

    def _epoch_pieces(self, Xs, ys, train, rng: np.random.Generator) -> list:
        """Augmented training trials in random order, cut into `chunk`-long pieces at a
        random offset when `chunk` > 0 (more, smaller gradient steps for recurrent nets)."""
        pieces = []
        for i in rng.permutation(train):
            x, y = self._augment(Xs[i], ys[i], rng)
            whole = (x, y, _segment_phase(y)) if self.phase_weight > 0 else (x, y)
            if self.chunk <= 0 or len(x) <= self.chunk:
                pieces.append(whole)
                continue
            starts = range(int(rng.integers(0, self.chunk)) - self.chunk, len(x), self.chunk)
            pieces += [
                tuple(v[max(a, 0) : a + self.chunk] for v in whole)
                for a in starts
                if a + self.chunk > 0
            ]
        order = rng.permutation(len(pieces))
        return [pieces[k] for k in order]

    def _batch_loss(
        self, xs: list[np.ndarray], ys: list[np.ndarray], phases: list[np.ndarray] | None = None
    ) -> torch.Tensor:
        n = max(len(x) for x in xs)
        xb = torch.zeros(len(xs), n, self.n_features_in_)
        yb = torch.full((len(xs), n), -1, dtype=torch.long)
        valid = torch.zeros(len(xs), n, dtype=torch.bool)
        pb = None if phases is None else torch.zeros(len(xs), n)
        for i, (x, y) in enumerate(zip(xs, ys, strict=True)):
            xb[i, : len(x)] = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
            yb[i, : len(y)] = torch.from_numpy(y)
            valid[i, : len(x)] = True
            if pb is not None:
                pb[i, : len(y)] = torch.from_numpy(phases[i])
        h, _ = self.model_.encode(xb)
        logits = torch.zeros(len(xs), n, len(self.classes_))
        logits[valid] = self.model_.head(h[valid])  # padding never enters BatchNorm
        aux = getattr(self.model_, "aux_logits", [])
        loss = sum((self._seq_loss(lg, yb, valid) for lg in aux), self._seq_loss(logits, yb, valid))
        lab = yb >= 0
        if pb is not None and lab.any():  # the gesture-phase regression, on labelled frames
            pred = torch.sigmoid(self.model_.phase(h[lab]))[:, 0]
            loss = loss + self.phase_weight * F.mse_loss(pred, pb[lab])
        return loss

    def _seq_loss(
        self, logits: torch.Tensor, yb: torch.Tensor, valid: torch.Tensor
    ) -> torch.Tensor:
        """Cross-entropy on labelled frames (+ smoothing loss) of one output [B, T, C]."""
        lab = yb >= 0
        if lab.any():
            loss = F.cross_entropy(logits[lab], yb[lab], label_smoothing=self.label_smoothing)
        else:  # a piece without labelled frames: only the smoothing term
            loss = logits[valid].sum() * 0.0
        if self.smooth_weight > 0:
            # MS-TCN smoothing loss: truncated squared change of log-probabilities.
            lp = F.log_softmax(logits, dim=-1)
            d = (lp[:, 1:] - lp[:, :-1].detach()).pow(2).clamp(max=16.0)
            both = valid[:, 1:] & valid[:, :-1]
            loss = loss + self.smooth_weight * d[both].mean()
        return loss

    def _train(self, Xs, ys, train, val, rng: np.random.Generator) -> None:
        opt = torch.optim.Adam(self.model_.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        sched = torch.optim.lr_scheduler.StepLR(opt, self.lr_step, self.lr_gamma)
        self.history_: list[dict[str, float]] = []
        best, best_state, since = -1.0, None, 0
        t0 = time.perf_counter()
        meter = Meter(f"context {self.kind}", self.epochs, "epoch", self.progress)
        for epoch in range(self.epochs):
            self.model_.train()
            losses = []
            pairs = self._epoch_pieces(Xs, ys, train, rng)
            for b in range(0, len(pairs), self.batch_size):
                batch = pairs[b : b + self.batch_size]
                loss = self._batch_loss(*map(list, zip(*batch, strict=True)))
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(loss.item())
            sched.step()
            rec = {"epoch": epoch, "loss": float(np.mean(losses)), "lr": opt.param_groups[0]["lr"]}
            if len(val):
                rec["val_acc"] = self._accuracy([Xs[i] for i in val], [ys[i] for i in val])
                if rec["val_acc"] > best:
                    best, best_state, since = (
                        rec["val_acc"],
                        copy.deepcopy(self.model_.state_dict()),
                        0,
                    )
                else:
                    since += 1
            rec["time_s"] = time.perf_counter() - t0
            self.history_.append(rec)
            meter.step(**{k: rec[k] for k in ("loss", "val_acc") if k in rec})
            if self.verbose:
                print(rec, flush=True)
            if len(val) and since > self.patience:
                break
        meter.close()
        if best_state is not None:
            self.model_.load_state_dict(best_state)
        self.model_.eval()

    def _accuracy(self, Xs, ys) -> float:
        hit = tot = 0
        for x, y in zip(Xs, ys, strict=True):
            p = self._proba_normalised(x).argmax(axis=1)
            hit += int((p[y >= 0] == y[y >= 0]).sum())
            tot += int((y >= 0).sum())
        return hit / max(tot, 1)

    # -- inference ----------------------------------------------------------------
    def _proba_normalised(self, x: np.ndarray) -> np.ndarray:
        self.model_.eval()
        with torch.inference_mode():
            h, _ = self.model_.encode(torch.from_numpy(np.ascontiguousarray(x))[None])
            return torch.softmax(self.model_.head(h[0]), dim=-1).numpy().astype(np.float64)

    def _fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise ContextError(f"{type(self).__name__} is not fitted")

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Causal per-frame class probabilities [N, C] (columns follow `classes_`)."""
        self._fitted()
        X = self._check_X(X, "predict_proba")
        return self._proba_normalised((X - self.mean_) / self.scale_)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Most probable gesture per frame [N] (str)."""
        return self.classes_[self.predict_proba(X).argmax(axis=1)]

    def stream(self, backend: str = "torch") -> TorchStream | OnnxStream | NumpyTCNStream:
        """Streaming form of `predict_proba` (same numbers, one sample per `step`) on an
        inference backend: "torch", "onnx" (needs `attach_onnx`) or "fast"."""
        self._fitted()
        if backend not in BACKENDS:
            raise ContextError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
        onnx = getattr(self, "onnx_", None)
        if backend == "fast":
            fast = self._fast_stream()
            if fast is not None:
                return fast
            backend = "onnx" if onnx is not None else "torch"
        if backend == "onnx":
            if onnx is None:
                raise ContextError("backend 'onnx': no step graph attached (attach_onnx)")
            return onnx.fork()
        return TorchStream(self._step_module(), self.n_features_in_)

    def _fast_stream(self) -> NumpyTCNStream | None:
        return None

    def attach_onnx(self, path: str | Path, n_threads: int = 1) -> None:
        """Load the step graph `export_onnx` wrote (onnxruntime) for `stream("onnx")`."""
        self._fitted()
        path = Path(path)
        if not path.is_file():
            raise ContextError(f"{path}: no such file (export_onnx writes it)")
        onnx = OnnxStream(path, n_threads)
        if onnx.n_features != self.n_features_in_:
            raise ContextError(
                f"{path}: graph takes {onnx.n_features} features, model {self.n_features_in_}"
            )
        self.onnx_ = onnx

    def export_onnx(self, path: str | Path) -> Path:
        """Write the streaming step as ONNX (inputs x, state...; outputs probs, state...)."""
        self._fitted()
        step = self._step_module().eval()
        state = step.initial_state()
        names = [f"s{i}" for i in range(len(state))]
        path = Path(path)
        with warnings.catch_warnings():  # the legacy exporter's deprecation/tracer notes
            warnings.simplefilter("ignore")
            self._export(step, state, names, path)
        return path

    def _export(self, step: nn.Module, state: list, names: list[str], path: Path) -> None:
        torch.onnx.export(
            step,
            (torch.zeros(1, self.n_features_in_), *state),
            str(path),
            input_names=["x", *names],
            output_names=["probs", *[n + "_out" for n in names]],
            opset_version=17,
            dynamo=False,  # the torch.export-based exporter needs onnxscript (not installed)
        )

    # -- persistence --------------------------------------------------------------
    def save(self, prefix: str | Path) -> tuple[Path, Path]:
        """Write `prefix.json` (kind, parameters, classes, features) and `prefix.pt`."""
        self._fitted()
        prefix = Path(prefix)
        cfg = {
            "kind": self.kind,
            "params": self.get_params(),
            "classes": [str(c) for c in self.classes_],
            "n_features": int(self.n_features_in_),
            "feature_names": self.feature_names_in_,
            "history": self.history_,
        }
        state = dict(self.model_.state_dict())
        state["mean_"] = torch.from_numpy(self.mean_)
        state["scale_"] = torch.from_numpy(self.scale_)
        jp, pp = model_paths(prefix)
        jp.write_text(json.dumps(cfg, indent=1))
        torch.save(state, pp)
        return jp, pp


class LSTMGestureClassifier(_CausalGestureClassifier):
    """The DSN 2020 baseline: stacked LSTM `hidden` -> BatchNorm -> dense `dense` ReLU."""

    kind = "lstm"

    def __init__(self, hidden: Sequence[int] = (512, 96), dense: int = 64, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.hidden = tuple(int(h) for h in hidden)
        self.dense = dense

    def _build(self, n_in: int, n_out: int) -> nn.Module:
        return _LSTMNet(n_in, self.hidden, self.dense, n_out, self.dropout)  # no phase head

    def _step_module(self) -> nn.Module:
        return _LSTMStep(copy.deepcopy(self.model_).eval(), self.mean_, self.scale_)


class TCNGestureClassifier(_CausalGestureClassifier):
    """Causal dilated TCN: `stages` stages of `layers` layers of `channels`, kernel `kernel`
    (stages > 1: MS-TCN style refinement of the previous stage's probabilities)."""

    kind = "tcn"

    def __init__(
        self,
        channels: int = 64,
        layers: int = 10,
        kernel: int = 3,
        stages: int = 1,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.channels = channels
        self.layers = layers
        self.kernel = kernel
        self.stages = stages

    @property
    def receptive_field(self) -> int:
        """Samples that output t depends on (t itself included)."""
        return 1 + self.stages * (self.kernel - 1) * (2**self.layers - 1)

    def _build(self, n_in: int, n_out: int) -> nn.Module:
        net = _TCNNet(
            n_in, self.channels, self.layers, self.kernel, n_out, self.dropout, self.stages
        )
        if self.phase_weight > 0:  # read by the training loss only, never by inference
            net.phase = nn.Linear(self.channels, 1)
        return net

    def _step_module(self) -> nn.Module:
        return _TCNStep(copy.deepcopy(self.model_).eval(), self.mean_, self.scale_)

    def _fast_stream(self) -> NumpyTCNStream:
        """The step in numpy (`NumpyTCNStream`, the fastest on one core)."""
        return NumpyTCNStream(self)


KINDS: dict[str, type[_CausalGestureClassifier]] = {
    "lstm": LSTMGestureClassifier,
    "tcn": TCNGestureClassifier,
}


def _segment_phase(y: np.ndarray) -> np.ndarray:
    """Per frame, how far into its run of equal labels it is: 0 at the run's first frame,
    1 at its last (float32; a one-frame run is 0)."""
    out = np.zeros(len(y), np.float32)
    for a, b in runs(y):
        out[a:b] = np.arange(b - a) / max(b - a - 1, 1)
    return out


def load_classifier(prefix: str | Path) -> _CausalGestureClassifier | GestureEnsemble:
    """Read a classifier written by `save(prefix)` (no unpickling: weights_only=True)."""
    jp, pp = model_paths(prefix)
    prefix = jp.with_name(jp.name[: -len(".json")])
    try:
        cfg = json.loads(jp.read_text())
        if cfg.get("kind") == "ensemble":
            ens = GestureEnsemble([load_classifier(prefix.with_name(n)) for n in cfg["members"]])
            ens._adopt()
            return ens
        cls = KINDS[cfg["kind"]]
        model = cls(**cfg["params"])
        model.classes_ = np.array(cfg["classes"])
        model.n_features_in_ = int(cfg["n_features"])
        model.feature_names_in_ = cfg.get("feature_names")
        model.history_ = cfg.get("history", [])
        state = torch.load(pp, weights_only=True)
        model.mean_ = state.pop("mean_").numpy()
        model.scale_ = state.pop("scale_").numpy()
        model.model_ = model._build(model.n_features_in_, len(model.classes_))
        model.model_.load_state_dict(state)
    except FileNotFoundError as exc:
        raise ContextError(f"gesture model file missing: {exc.filename}") from None
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ContextError(
            f"gesture model {prefix}: unreadable ({type(exc).__name__}: {exc})"
        ) from None
    model.model_.eval()
    return model
