"""Temperature scaling of a classifier's probabilities, fitted on validation frames.

A network trained with cross-entropy is usually over-confident; dividing its log-probabilities
by one temperature T (Guo et al., "On Calibration of Modern Neural Networks", ICML 2017)
fixes most of it without changing the argmax. `TemperatureScaler.fit(probs, labels, classes)`
finds T by minimising the negative log-likelihood of the labels (bounded 1-D search over
log T); `transform(p)` gives softmax(log p / T). Fit it on trials the classifier was not
trained on and that are not the test fold (e.g. its early-stopping validation trials).

`class_prior(label_sequences, classes)` gives the frame frequencies that turn a calibrated
posterior into the hybrid NN/HMM scaled likelihood p / prior (monitors/context/duration.py).

`LeadCompensator(gain, ticks)` undoes part of a causal classifier's lag before a filter adds
its own: a causal network's posterior trails the true gesture by about a tick at every
boundary (its output at t still leans on the old gesture's history), so the filter is fed
the first-order extrapolation of the log-posterior over `ticks`,
log q_t = log p_t + gain * (log p_t - log p_{t-ticks}), renormalised. Inside a gesture p is
steady and q = p; at a boundary the rising class is boosted. Causal (uses p <= t only);
`step` streams, `transform` is the batch form (the same numbers).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit
from scipy.optimize import minimize_scalar

from robots.errors import InputError


class CalibrationError(InputError):
    """Bad calibration input: mismatched lengths, unknown labels, nothing labelled."""


def _log(p: np.ndarray, floor: float) -> np.ndarray:
    return np.log(np.maximum(np.asarray(p, dtype=np.float64), floor))


def _log_softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


class TemperatureScaler:
    """One temperature for all classes; `bounds` on T, `floor` on the input probabilities."""

    def __init__(self, bounds: tuple[float, float] = (0.05, 50.0), floor: float = 1e-6) -> None:
        self.bounds = bounds
        self.floor = floor

    def fit(
        self,
        probs: Sequence[np.ndarray],
        labels: Sequence[Sequence[str]],
        classes: Sequence[str],
    ) -> TemperatureScaler:
        """Per-trial probabilities [N_i, C] and labels [N_i] ("" and unknown labels ignored)."""
        if len(probs) != len(labels) or not len(probs):
            raise CalibrationError(f"{len(probs)} probability arrays for {len(labels)} labels")
        idx = {g: i for i, g in enumerate(classes)}
        zs, ys = [], []
        for i, (p, y) in enumerate(zip(probs, labels, strict=True)):
            p, y = np.asarray(p), np.asarray(y).astype(str)
            if p.ndim != 2 or p.shape != (len(y), len(idx)):
                raise CalibrationError(f"trial {i}: probabilities {p.shape}, labels {y.shape}")
            keep = np.array([g in idx for g in y], dtype=bool)
            zs.append(_log(p[keep], self.floor))
            ys.append(np.array([idx[g] for g in y[keep]], dtype=np.int64))
        z, y = np.concatenate(zs), np.concatenate(ys)
        if not len(y):
            raise CalibrationError("no labelled frames to calibrate on")
        self.classes_ = np.array(list(classes))
        self.temperature_ = self._search(z, y)
        self.nll_ = self._nll(np.log(self.temperature_), z, y)
        self.nll_uncalibrated_ = self._nll(0.0, z, y)
        return self

    @staticmethod
    def _nll(log_t: float, z: np.ndarray, y: np.ndarray) -> float:
        lp = _log_softmax(z / np.exp(log_t))
        return float(-lp[np.arange(len(y)), y].mean())

    def _search(self, z: np.ndarray, y: np.ndarray) -> float:
        lo, hi = np.log(self.bounds[0]), np.log(self.bounds[1])
        r = minimize_scalar(self._nll, bounds=(lo, hi), args=(z, y), method="bounded")
        return float(np.exp(r.x))

    def transform(self, probs: np.ndarray) -> np.ndarray:
        """Calibrated probabilities of the same shape ([C] or [N, C])."""
        return np.exp(_log_softmax(_log(probs, self.floor) / self.temperature_))


def class_prior(
    label_sequences: Sequence[Sequence[str]], classes: Sequence[str], smoothing: float = 0.1
) -> np.ndarray:
    """Training frame frequency of each class (+ `smoothing` counts), in `classes` order."""
    idx = {g: i for i, g in enumerate(classes)}
    n = np.full(len(idx), float(smoothing))
    for s in label_sequences:
        for g in np.asarray(s).astype(str):
            if g in idx:
                n[idx[g]] += 1
    return n / n.sum()


class LeadCompensator:
    """Streaming log-probability extrapolation q_t ~ p_t**(1 + gain) / p_{t-ticks}**gain;
    the first `ticks` steps extrapolate from the first input (no change there)."""

    def __init__(self, gain: float, ticks: int, floor: float = 1e-4) -> None:
        if ticks < 1 or not np.isfinite(gain):
            raise CalibrationError(f"lead compensation needs ticks >= 1, got {ticks}, {gain}")
        self.gain, self.ticks, self.floor = float(gain), int(ticks), float(floor)
        self.reset()

    def reset(self) -> None:
        self._ring: np.ndarray | None = None  # [ticks, C] past log-probabilities
        self._i = 0
        self._first = True  # the ring is filled with the first input's log-probabilities

    def step(self, p: np.ndarray) -> np.ndarray:
        """Compensated probabilities [C] for one tick's probabilities [C]; a non-finite input
        is refused before it can enter the history. One compiled call (`_lead_step`)."""
        p = np.asarray(p, dtype=np.float64)
        if self._ring is None:
            self._ring = np.empty((self.ticks, len(p)))
        out = np.empty(len(p))
        if not _lead_step(p, self.floor, self.gain, self._ring, self._i, self._first, out):
            raise CalibrationError("non-finite classifier probabilities")
        self._first = False
        self._i = (self._i + 1) % self.ticks
        return out

    def transform(self, probs: np.ndarray) -> np.ndarray:
        """The batch form [N, C] from a fresh state (what `step` gives tick by tick)."""
        self.reset()
        out = np.stack([self.step(p) for p in np.asarray(probs)]) if len(probs) else probs
        self.reset()
        return np.asarray(out)


@njit(cache=True)
def _lead_step(p, floor, gain, ring, i, first, out) -> bool:
    """`LeadCompensator.step` into `out`: z = (1 + gain) log p - gain * ring[i], ring[i] =
    log p, out = softmax(z). False (nothing written) when `p` holds a non-finite value."""
    c = p.shape[0]
    for g in range(c):
        if not np.isfinite(p[g]):
            return False
    for g in range(c):
        lp = np.log(max(p[g], floor))
        if first:
            ring[:, g] = lp
        out[g] = (1.0 + gain) * lp - gain * ring[i, g]
        ring[i, g] = lp  # becomes p_{t-ticks} `ticks` steps from now
    m = out.max()
    s = 0.0
    for g in range(c):
        out[g] = np.exp(out[g] - m)
        s += out[g]
    out /= s
    return True
