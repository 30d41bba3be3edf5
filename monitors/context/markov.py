"""The Markov-chain gesture prior that smooths a causal classifier's per-frame output.

`MarkovPrior` follows the scikit-learn contract: `fit(label_sequences, rate_hz)` learns from
training transcriptions a transition matrix at the model rate — self-transitions from the
mean gesture durations (p_stay = 1 - 1/mean duration in model ticks), off-diagonals from the
segment-to-segment transition counts with additive smoothing — the initial distribution
(first gestures) and the training frame frequencies of the gestures.

Filtering is a forward (HMM) filter: prior = T^T · belief, posterior = likelihood x prior,
normalised (`filterpy.discrete_bayes.update`) with likelihood = classifier probabilities /
class frequencies (a posterior turned into a scaled likelihood, as in hybrid HMM
recognisers). `filter(probs)` is the batch form, `stream().step(p)` the streaming one; they
agree exactly.

`GesturePrior` (likelihood, input check, batch filter) and `segment_counts` (what a prior
learns from the transcriptions) are shared with the explicit-duration prior
(monitors/context/duration.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.discrete_bayes import update

from robots.errors import InputError
from twin.types import gesture_key, runs

__all__ = [
    "GesturePrior",
    "MarkovError",
    "MarkovFilter",
    "MarkovPrior",
    "SegmentCounts",
    "gesture_key",
    "segment_counts",
    "segments",
]


class MarkovError(InputError):
    """Bad input to the prior: probabilities of the wrong width, non-finite values."""


def segments(labels: Sequence[str]) -> list[tuple[str, int]]:
    """Runs of equal non-empty labels as (label, length); "" frames split nothing and count
    for nothing (a gap between two equal labels joins them)."""
    kept = [str(g) for g in labels if str(g) != ""]
    return [(kept[s], e - s) for s, e in runs(kept)]


@dataclass(frozen=True)
class SegmentCounts:
    """What a gesture prior learns from: the transcriptions' segments, counted per gesture."""

    classes: np.ndarray  # [C] the state order
    lengths: list[list[int]]  # per gesture, its segments' lengths in frames
    transitions: np.ndarray  # [C, C] segment-to-segment transition counts
    first: np.ndarray  # [C] how often each gesture opens a trial
    frames: np.ndarray  # [C] labelled frames per gesture

    def smoothed(self, counts: np.ndarray, smoothing: float) -> np.ndarray:
        """Additively smoothed counts, normalised to sum to one."""
        x = counts + smoothing
        return x / x.sum()


def segment_counts(
    label_sequences: Sequence[Sequence[str]],
    classes: Sequence[str] | None,
    error: type[InputError] = InputError,
) -> SegmentCounts:
    """Segments of per-trial label sequences counted per gesture; `classes` fixes the state
    order (default: the gestures seen, in `gesture_key` order); labels outside it are
    dropped. `error` is raised when no frame is labelled."""
    segs = [segments(list(s)) for s in label_sequences]
    seen = {g for s in segs for g, _ in s}
    if not seen:
        raise error("no labelled frames in the training transcriptions")
    order = np.array(list(classes) if classes is not None else sorted(seen, key=gesture_key))
    idx = {g: i for i, g in enumerate(order)}
    c = len(order)
    lengths: list[list[int]] = [[] for _ in range(c)]
    counts, first, frames = np.zeros((c, c)), np.zeros(c), np.zeros(c)
    for s in segs:
        s = [(g, n) for g, n in s if g in idx]
        for k, (g, n) in enumerate(s):
            lengths[idx[g]].append(n)
            frames[idx[g]] += n
            if k:
                counts[idx[s[k - 1][0]], idx[g]] += 1
        if s:
            first[idx[s[0][0]]] += 1
    return SegmentCounts(order, lengths, counts, first, frames)


class GesturePrior:
    """What the gesture priors share once fitted (`classes_`, `class_freq_`, `floor`,
    `freq_power`): the scaled likelihood, the input check and the batch form of `stream()`."""

    error: type[InputError] = InputError  # what `check` raises
    temperature: float = 1.0  # likelihood = max(p, floor)**(1/T) / class_freq**freq_power
    classes_: np.ndarray
    class_freq_: np.ndarray
    floor: float
    freq_power: float

    def likelihood(self, p: np.ndarray) -> np.ndarray:
        """The scaled likelihood of one tick's classifier probabilities [C]."""
        q = np.maximum(p, self.floor)
        if self.temperature != 1.0:
            q = q ** (1.0 / self.temperature)
        return q / self.class_freq_**self.freq_power

    def check(self, probs: np.ndarray) -> np.ndarray:
        """Probabilities as float64, with a clear error for a wrong width or non-finite value."""
        probs = np.asarray(probs, dtype=np.float64)
        c = len(self.classes_)
        if probs.shape[-1] != c:
            raise self.error(f"probabilities have {probs.shape[-1]} classes, prior has {c}")
        if not np.isfinite(probs).all():
            raise self.error("non-finite classifier probabilities")
        return probs

    def filter(self, probs: np.ndarray) -> np.ndarray:
        """Posterior over gestures [N, C] for one trial's probabilities [N, C] (causal)."""
        probs = self.check(probs)
        f = self.stream()
        return np.stack([f.step(p) for p in probs]) if len(probs) else probs.copy()

    def stream(self) -> Any:
        """A streaming filter (`step(probs [C]) -> posterior [C]`) from the initial state."""
        raise NotImplementedError


class MarkovPrior(GesturePrior):
    """Gesture transition prior at `model_rate_hz` (None = the data rate given to `fit`).

    `smoothing` is the additive count for every off-diagonal transition and initial gesture;
    `floor` keeps every likelihood above zero so that the filter can always recover.
    `freq_power` is the exponent a of the class frequencies f in likelihood = p / f**a: 1 is
    the textbook scaled likelihood; smaller values stop rare gestures (f ~ 0.002) from being
    boosted several hundredfold when the classifier's probabilities are not calibrated.
    """

    error = MarkovError

    def __init__(
        self,
        model_rate_hz: float | None = None,
        smoothing: float = 0.1,
        floor: float = 1e-4,
        freq_power: float = 1.0,
    ) -> None:
        self.model_rate_hz = model_rate_hz
        self.smoothing = smoothing
        self.floor = floor
        self.freq_power = freq_power

    # ------------------------------------------------------------------ learning
    def fit(
        self,
        label_sequences: Sequence[Sequence[str]],
        rate_hz: float,
        classes: Sequence[str] | None = None,
    ) -> MarkovPrior:
        """Learn from per-trial label sequences sampled at `rate_hz`; `classes` fixes the
        order of the states (to match a classifier's `classes_`)."""
        sc = segment_counts(label_sequences, classes, MarkovError)
        self.classes_ = sc.classes
        rate = float(self.model_rate_hz or rate_hz)
        all_len = [n for ls in sc.lengths for n in ls]
        self.mean_duration_s_ = np.array(
            [np.mean(ls if ls else all_len) / rate_hz for ls in sc.lengths]
        )
        ticks = np.maximum(self.mean_duration_s_ * rate, 1.0 + 1e-6)
        p_stay = 1.0 - 1.0 / ticks
        off = sc.transitions + self.smoothing
        np.fill_diagonal(off, 0.0)
        off /= off.sum(axis=1, keepdims=True)
        self.transition_ = off * (1.0 - p_stay)[:, None] + np.diag(p_stay)
        self.initial_ = sc.smoothed(sc.first, self.smoothing)
        self.class_freq_ = sc.smoothed(sc.frames, self.smoothing)
        self.rate_hz_ = rate
        return self

    # ------------------------------------------------------------------ filtering
    def stream(self) -> MarkovFilter:
        """A streaming filter starting from the initial distribution."""
        return MarkovFilter(self)

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready configuration and learned state (for monitor.json)."""
        return {
            "model_rate_hz": self.model_rate_hz,
            "smoothing": self.smoothing,
            "floor": self.floor,
            "freq_power": self.freq_power,
            "classes": [str(g) for g in self.classes_],
            "transition": self.transition_.tolist(),
            "initial": self.initial_.tolist(),
            "class_freq": self.class_freq_.tolist(),
            "mean_duration_s": self.mean_duration_s_.tolist(),
            "rate_hz": self.rate_hz_,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MarkovPrior:
        try:
            m = cls(d["model_rate_hz"], d["smoothing"], d["floor"], d["freq_power"])
            m.classes_ = np.array(d["classes"])
            m.transition_ = np.array(d["transition"], dtype=np.float64)
            m.initial_ = np.array(d["initial"], dtype=np.float64)
            m.class_freq_ = np.array(d["class_freq"], dtype=np.float64)
            m.mean_duration_s_ = np.array(d["mean_duration_s"], dtype=np.float64)
            m.rate_hz_ = float(d["rate_hz"])
        except KeyError as exc:
            raise MarkovError(f"Markov prior record lacks key {exc}") from None
        c = len(m.classes_)
        if m.transition_.shape != (c, c) or m.initial_.shape != (c,):
            raise MarkovError(f"Markov prior record: matrix shapes do not match {c} classes")
        return m


class MarkovFilter:
    """Streaming forward filter: `step(probs [C]) -> posterior [C]`: the prediction
    transition.T @ belief, then filterpy's discrete Bayes `update` with the scaled
    likelihood (~4 C^2 flops)."""

    def __init__(self, prior: MarkovPrior) -> None:
        self.prior = prior
        self._trans_t = np.ascontiguousarray(prior.transition_.T, dtype=np.float64)
        self._initial = np.ascontiguousarray(prior.initial_, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self.belief: np.ndarray | None = None

    def step(self, probs: np.ndarray) -> np.ndarray:
        p = self.prior.check(probs)  # the clear error for a wrong width or non-finite value
        pred = self._initial.copy() if self.belief is None else self._trans_t @ self.belief
        self.belief = update(self.prior.likelihood(p), pred)
        return self.belief.copy()
