"""The gesture classifiers' networks and their one-sample streaming forms.

Networks: `_LSTMNet` (stacked LSTM -> BatchNorm -> dense) and `_TCNNet` (MS-TCN style causal
dilated stages). Streams (per-stream state, made by the fitted classifier's `stream()`):
`TorchStream` (eager torch step module), `OnnxStream` (the exported step graph under
onnxruntime) and `NumpyTCNStream` (the TCN step compiled with numba, float32).
`monitors.context.classifier` holds the estimators that train them.
"""

from __future__ import annotations

import copy
from collections.abc import Generator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from numba import njit
from torch import nn

from robots.errors import InputError

if TYPE_CHECKING:
    from monitors.context.classifier import TCNGestureClassifier


SLICE_LAYERS = 1  # residual layers per piece of a sliced step (`NumpyTCNStream.slices`)


class ContextError(InputError):
    """Bad input to a gesture classifier (feature count, non-finite values, labels) or a bad
    model file; the message names the trial / sample / file."""


# ---------------------------------------------------------------------------- networks
class _LSTMNet(nn.Module):
    """Stacked LSTM -> BatchNorm -> dense ReLU -> logits."""

    def __init__(
        self, n_in: int, hidden: Sequence[int], dense: int, n_out: int, dropout: float
    ) -> None:
        super().__init__()
        sizes = [n_in, *hidden]
        self.lstms = nn.ModuleList(
            nn.LSTM(sizes[i], sizes[i + 1], batch_first=True) for i in range(len(hidden))
        )
        self.drop = nn.Dropout(dropout)
        self.bn = nn.BatchNorm1d(hidden[-1])
        self.dense = nn.Linear(hidden[-1], dense)
        self.out = nn.Linear(dense, n_out)

    def encode(self, x: torch.Tensor, state: list | None = None) -> tuple[torch.Tensor, list]:
        new = []
        for i, lstm in enumerate(self.lstms):
            x, s = lstm(x, None if state is None else state[i])
            x = self.drop(x)
            new.append(s)
        return x, new

    def head(self, h: torch.Tensor) -> torch.Tensor:
        """Logits [M, C] from encodings [M, H]."""
        return self.out(self.drop(F.relu(self.dense(self.bn(h)))))


class TCNStage(nn.Module):
    """Input 1x1 conv, L residual layers (causal dilated conv, ReLU, 1x1, dropout), output."""

    def __init__(
        self, n_in: int, channels: int, layers: int, kernel: int, n_out: int, dropout: float
    ) -> None:
        super().__init__()
        self.kernel = kernel
        self.dilations = [2**i for i in range(layers)]
        self.inp = nn.Conv1d(n_in, channels, 1)
        self.dil = nn.ModuleList(
            nn.Conv1d(channels, channels, kernel, dilation=d) for d in self.dilations
        )
        self.pw = nn.ModuleList(nn.Conv1d(channels, channels, 1) for _ in self.dilations)
        self.drop = nn.Dropout(dropout)
        self.out = nn.Linear(channels, n_out)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """[B, T, n_in] -> [B, T, C]."""
        z = self.inp(x.transpose(1, 2))
        for d, conv, pw in zip(self.dilations, self.dil, self.pw, strict=True):
            y = F.relu(conv(F.pad(z, ((self.kernel - 1) * d, 0))))  # left pad only: causal
            z = z + self.drop(pw(y))
        return z.transpose(1, 2)

    def step(self, x: torch.Tensor, state: list[torch.Tensor]):
        """One tick: x [1, n_in] -> (logits [1, n_out], new layer buffers)."""
        z = self.inp(x[:, :, None])  # [1, C, 1]
        new: list[torch.Tensor] = []
        for buf, d, conv, pw in zip(state, self.dilations, self.dil, self.pw, strict=True):
            taps = torch.cat([buf[:, :, ::d], z], dim=2)  # inputs at t-(k-1)d, ..., t-d, t
            y = F.relu(F.conv1d(taps, conv.weight, conv.bias))
            new.append(torch.cat([buf[:, :, 1:], z], dim=2))
            z = z + pw(y)
        return self.out(z[:, :, 0]), new


class _TCNNet(nn.Module):
    """MS-TCN style stages: stage 1 reads the features, each later stage refines the
    previous stage's probabilities. `aux_logits` keeps the earlier stages' outputs of the
    last `encode` for the training loss."""

    def __init__(
        self,
        n_in: int,
        channels: int,
        layers: int,
        kernel: int,
        n_out: int,
        dropout: float,
        stages: int = 1,
    ) -> None:
        super().__init__()
        self.stages = nn.ModuleList(
            TCNStage(n_in if k == 0 else n_out, channels, layers, kernel, n_out, dropout)
            for k in range(stages)
        )
        self.aux_logits: list[torch.Tensor] = []

    def encode(self, x: torch.Tensor, state: list | None = None) -> tuple[torch.Tensor, list]:
        h = self.stages[0].encode(x)
        self.aux_logits = []
        for st, prev in zip(self.stages[1:], self.stages[:-1], strict=True):
            logits = prev.out(h)
            self.aux_logits.append(logits)
            h = st.encode(torch.softmax(logits, dim=-1))
        return h, []

    def head(self, h: torch.Tensor) -> torch.Tensor:
        return self.stages[-1].out(h)


# ---------------------------------------------------------------------------- one step
class _LSTMStep(nn.Module):
    """One tick: (x [1, F], h0, c0, h1, c1, ...) -> (probs [1, C], new states...)."""

    def __init__(self, net: _LSTMNet, mean: np.ndarray, scale: np.ndarray) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("mean", torch.as_tensor(mean))
        self.register_buffer("scale", torch.as_tensor(scale))

    def initial_state(self) -> list[torch.Tensor]:
        return [torch.zeros(1, 1, lstm.hidden_size) for lstm in self.net.lstms for _ in range(2)]

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        h = ((x - self.mean) / self.scale)[:, None, :]
        new: list[torch.Tensor] = []
        for i, lstm in enumerate(self.net.lstms):
            h, (hn, cn) = lstm(h, (state[2 * i], state[2 * i + 1]))
            new += [hn, cn]
        return (torch.softmax(self.net.head(h[:, 0]), dim=-1), *new)


class _TCNStep(nn.Module):
    """One tick with one buffer per layer (stage by stage) holding that layer's last
    (k-1)*d inputs [1, C, (k-1)d]."""

    def __init__(self, net: _TCNNet, mean: np.ndarray, scale: np.ndarray) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("mean", torch.as_tensor(mean))
        self.register_buffer("scale", torch.as_tensor(scale))

    def initial_state(self) -> list[torch.Tensor]:
        return [
            torch.zeros(1, st.inp.out_channels, (st.kernel - 1) * d)
            for st in self.net.stages
            for d in st.dilations
        ]

    def forward(self, x: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        inp = (x - self.mean) / self.scale
        new: list[torch.Tensor] = []
        k = 0
        for st in self.net.stages:
            n = len(st.dilations)
            logits, bufs = st.step(inp, list(state[k : k + n]))
            new += bufs
            k += n
            inp = torch.softmax(logits, dim=-1)  # the next stage refines these
        return (inp, *new)


class TorchStream:
    """Streaming inference in eager torch: `step(x_t [F]) -> probs [C]`; `reset()`."""

    def __init__(self, step: nn.Module, n_features: int) -> None:
        self._step = step.eval()
        self.n_features = n_features
        self.reset()

    def reset(self) -> None:
        self._state = self._step.initial_state()

    def step(self, x: np.ndarray) -> np.ndarray:
        x = _check_sample(x, self.n_features)
        with torch.inference_mode():
            out = self._step(torch.from_numpy(x)[None], *self._state)
        self._state = list(out[1:])
        return out[0][0].numpy().astype(np.float64)


class OnnxStream:
    """Streaming inference of an exported step graph with onnxruntime (1 thread default)."""

    def __init__(self, path: str | Path, n_threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = n_threads
        opts.inter_op_num_threads = 1
        self._sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        ins = self._sess.get_inputs()
        self._names = [i.name for i in ins]
        self._shapes = [tuple(i.shape) for i in ins[1:]]
        self.n_features = int(ins[0].shape[1])
        self.reset()

    def reset(self) -> None:
        self._state = [np.zeros(s, dtype=np.float32) for s in self._shapes]

    def fork(self) -> OnnxStream:
        """A new stream (fresh state) sharing this one's session (sessions are costly)."""
        other = copy.copy(self)
        other.reset()
        return other

    def step(self, x: np.ndarray) -> np.ndarray:
        x = _check_sample(x, self.n_features)[None]
        out = self._sess.run(None, dict(zip(self._names, [x, *self._state], strict=True)))
        self._state = out[1:]
        return out[0][0].astype(np.float64)


class NumpyTCNStream:
    """The TCN's streaming step compiled with numba (`TCNGestureClassifier.use_numpy`, backend
    "fast"): per layer a ring of its last (k-1)d inputs (cached per-layer state, so a step
    costs one output position, not the receptive field) and the dilated conv as k x C
    axpys over contiguous weight rows, the ReLU's zeros skipped. One compiled call per stage
    (`_tcn_stage`); the same numbers as the torch step to float32 rounding. The arithmetic
    floor is ~2 (k + 1) C^2 L flops a stage (docs/performance.md)."""

    def __init__(self, model: TCNGestureClassifier) -> None:
        self.n_features = int(model.n_features_in_)
        self._mean = np.asarray(model.mean_, dtype=np.float32)
        self._scale = np.asarray(model.scale_, dtype=np.float32)
        self._stages = [self._weights(st) for st in model.model_.stages]
        self.reset()

    @staticmethod
    def _weights(st: TCNStage) -> tuple:
        """Weights stacked per layer for `_tcn_stage`: conv [L, k*C, C] (tap-major rows,
        oldest tap first), pointwise [L, C, C], biases [L, C]; ring offsets and lengths."""

        def arr(t: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().numpy(), dtype=np.float32)

        wd = np.stack([arr(c.weight).transpose(2, 1, 0).reshape(-1, c.weight.shape[0])
                       for c in st.dil])  # fmt: skip
        wp = np.stack([arr(p.weight)[:, :, 0].T for p in st.pw])
        bd, bp = np.stack([arr(c.bias) for c in st.dil]), np.stack([arr(p.bias) for p in st.pw])
        lengths = np.array([(st.kernel - 1) * d for d in st.dilations], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        dil = np.array(st.dilations, dtype=np.int64)
        w_in, w_out = arr(st.inp.weight)[:, :, 0].T.copy(), arr(st.out.weight).T.copy()
        return (w_in, arr(st.inp.bias), np.ascontiguousarray(wd), bd, np.ascontiguousarray(wp),
                bp, w_out, arr(st.out.bias), offsets, lengths, dil)  # fmt: skip

    def reset(self) -> None:
        self._rings = [np.zeros((int(w[9].sum()), w[0].shape[1]), np.float32) for w in self._stages]
        self._pos = [np.zeros(len(w[9]), np.int64) for w in self._stages]  # oldest input per ring

    def fork(self) -> NumpyTCNStream:
        """A new stream (fresh state) sharing the weights."""
        other = copy.copy(self)
        other.reset()
        return other

    def step(self, x: np.ndarray) -> np.ndarray:
        return self.step_checked(_check_sample(x, self.n_features))

    def step_checked(self, x: np.ndarray) -> np.ndarray:
        """`step` on a sample `_check_sample` already passed (an ensemble checks once)."""
        h = (x - self._mean) / self._scale
        for w, ring, pos in zip(self._stages, self._rings, self._pos, strict=True):
            h = _tcn_stage(h, *w, ring, pos)  # the next stage refines these probabilities
        return h.astype(np.float64)

    def slices(
        self, x: np.ndarray, layers: int = SLICE_LAYERS
    ) -> Generator[None, None, np.ndarray]:
        """`step` cut into pieces of at most `layers` residual layers (a generator: each
        `next` runs one piece; its return value is `step`'s). The same bits as `step`."""
        h = (_check_sample(x, self.n_features) - self._mean) / self._scale
        for w, ring, pos in zip(self._stages, self._rings, self._pos, strict=True):
            z = _tcn_in(h, w[0], w[1])
            n = w[2].shape[0]
            for lo in range(0, n, layers):
                yield  # the first piece: the checks, the scaling and the input layer
                _tcn_layers(z, *w[2:6], *w[8:11], ring, pos, lo, min(lo + layers, n))
            h = _tcn_out(z, w[6], w[7])
        return h.astype(np.float64)

    def n_slices(self, layers: int = SLICE_LAYERS) -> int:
        """How many pieces `slices` runs in."""
        return 1 + sum(-(-w[2].shape[0] // layers) for w in self._stages)


@njit(cache=True, fastmath=True)
def _axpy_rows(x: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:
    """out += x @ w for w [K, C]: one contiguous row of w per input (vectorised axpys;
    fastmath lets LLVM assume no aliasing and fuse multiply-adds)."""
    n = out.shape[0]
    for i in range(x.shape[0]):
        xi = x[i]
        for o in range(n):
            out[o] += xi * w[i, o]


@njit(cache=True, fastmath=True)
def _tcn_in(h, w_in, b_in):
    """A stage's input 1x1 conv: z = b_in + h @ w_in."""
    z = b_in.copy()
    _axpy_rows(h, w_in, z)
    return z


@njit(cache=True, fastmath=True)
def _tcn_layers(z, wd, bd, wp, bp, offsets, lengths, dil, ring, pos, lo, hi):
    """Residual layers lo..hi-1 of a stage on z in place (causal dilated conv over each
    layer's ring, ReLU, 1x1). Updates `ring` and `pos` of those layers."""
    c = z.shape[0]
    k = wd.shape[1] // c
    y = np.empty(c, np.float32)
    for layer in range(lo, hi):
        n, off, p, d = lengths[layer], offsets[layer], pos[layer], dil[layer]
        w = wd[layer]
        y[:] = bd[layer]
        for m in range(k - 1):  # the taps at t-(k-1)d, ..., t-d come from the ring
            _axpy_rows(ring[off + (p + m * d) % n], w[m * c : (m + 1) * c], y)
        _axpy_rows(z, w[(k - 1) * c :], y)  # and the tap at t
        if n:
            ring[off + p] = z
            pos[layer] = (p + 1) % n
        for o in range(c):
            y[o] = max(y[o], 0.0)
        for o in range(c):
            z[o] += bp[layer, o]
        _axpy_rows(y, wp[layer], z)


@njit(cache=True, fastmath=True)
def _tcn_out(z, w_out, b_out):
    """A stage's output layer and softmax."""
    logits = b_out.copy()
    _axpy_rows(z, w_out, logits)
    e = np.exp(logits - logits.max())
    return e / e.sum()


@njit(cache=True, fastmath=True)
def _tcn_stage(h, w_in, b_in, wd, bd, wp, bp, w_out, b_out, offsets, lengths, dil, ring, pos):
    """One stage's whole step in one call: `_tcn_in`, every layer, `_tcn_out` (the same
    kernels a sliced step calls one by one, so both give the same bits)."""
    z = _tcn_in(h, w_in, b_in)
    _tcn_layers(z, wd, bd, wp, bp, offsets, lengths, dil, ring, pos, 0, wd.shape[0])
    return _tcn_out(z, w_out, b_out)


def _check_sample(x: np.ndarray, n_features: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32).reshape(-1)
    if x.shape[0] != n_features:
        raise ContextError(f"sample has {x.shape[0]} features, model expects {n_features}")
    if not np.isfinite(x).all():
        raise ContextError(f"non-finite feature(s) at index {np.flatnonzero(~np.isfinite(x))}")
    return x


def model_paths(prefix: str | Path) -> tuple[Path, Path]:
    """`prefix.json`, `prefix.pt` (a trailing .json / .pt on `prefix` is dropped)."""
    p = Path(prefix)
    if p.suffix in (".json", ".pt"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".json"), p.with_name(p.name + ".pt")
