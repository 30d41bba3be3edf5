"""Explicit-duration (hidden semi-Markov) gesture prior: a causal forward filter whose
gestures last as long as the training transcriptions say, not geometrically.

A plain Markov prior (monitors/context/markov.py) makes every gesture's duration geometric: the
chance of leaving is the same one tick after onset as one minute later, so a sticky chain
either flickers or lags at every boundary. Here the state is (gesture g, ticks spent in it
d), the duration-expanded HMM of a hidden semi-Markov model:

- (g, d) -> (g, d + 1) with probability 1 - h_g(d), and (g, d) -> (g', 1) with
  h_g(d) * A[g, g'], where h_g(d) = P(D = d | D >= d) is the hazard of the per-gesture
  duration distribution D (a discretised log-normal fitted to the training segments) and A
  the segment-to-segment transitions (no self-transitions: a segment ends when it ends);
- the last duration bin (`max_ticks_`) loops on itself with a constant hazard (a geometric
  tail), so any duration stays possible.

The update is `filterpy.discrete_bayes.update` (likelihood x prior, normalised) on the
gesture marginal, between the compiled prediction and re-weighting: the likelihood
depends on g only, so the duration profile inside each gesture is carried over unchanged
(exact, and C-sized instead of C x D-sized). Likelihood = max(p, floor)**(1/temperature) /
class_freq**freq_power, the hybrid NN/HMM scaled likelihood (see monitors/context/calibration.py for
the temperature). With `lead_gain` > 0 the probabilities first pass through
`calibration.LeadCompensator` (extrapolation of log p over `lead_s` seconds), which cancels
most of the classifier's own lag at boundaries that the filter would otherwise add to
(docs/context_prior.md). Causal: the output at t uses probabilities <= t only.

`DurationPrior.fit(label_sequences, rate_hz)` learns; `filter(probs)` (batch) and
`stream().step(p)` (streaming) give the same numbers; `to_dict`/`from_dict` are the JSON form.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping, Sequence
from typing import Any

import numpy as np
from filterpy.discrete_bayes import update
from numba import njit
from scipy.stats import norm

from monitors.context.calibration import LeadCompensator
from monitors.context.markov import GesturePrior, segment_counts
from robots.errors import InputError


class DurationError(InputError):
    """Bad input to the duration prior: wrong width, non-finite values, no labels."""


def lognormal_pmf(mu: float, sigma: float, n: int) -> np.ndarray:
    """P(D = d) for d = 1..n of a log-normal duration rounded to whole ticks; the mass above
    n + 0.5 is left out (it is the tail the caller treats as geometric)."""
    edges = np.log(np.arange(n + 1) + 0.5)
    cdf = norm.cdf((edges - mu) / sigma)
    cdf[0] = 0.0  # durations below 1.5 ticks all round to 1
    return np.diff(cdf)


def hazard(pmf: np.ndarray, floor: float) -> np.ndarray:
    """h(d) = P(D = d) / P(D >= d), d = 1..n, with the tail mass's hazard at the last bin."""
    surv = 1.0 - np.concatenate([[0.0], np.cumsum(pmf)[:-1]])  # P(D >= d)
    h = np.where(surv > 1e-12, pmf / np.maximum(surv, 1e-12), 1.0)
    h[-1] = max(h[-1], 1.0 / max(len(pmf) * 0.25, 1.0))  # geometric tail, mean n / 4 ticks
    return np.clip(h, floor, 1.0)


class DurationPrior(GesturePrior):
    """Hidden semi-Markov gesture prior at `model_rate_hz` (None = the data rate of `fit`).

    `smoothing`: additive count for every segment transition and initial gesture.
    `floor`: lowest classifier probability (the filter can always recover).
    `freq_power`: exponent a in likelihood = p**(1/T) / class_freq**a (1 = textbook hybrid).
    `temperature`: T, e.g. `TemperatureScaler.temperature_` fitted on validation trials.
    `min_sigma`: lower bound on the log-duration spread (few segments give a too-narrow fit).
    `min_segments`: gestures with fewer training segments use the pooled duration fit.
    `quantile`: durations are tracked explicitly up to this quantile of the longest gesture
    (then the geometric tail); `hazard_floor`: the least chance of leaving at any duration.
    `lead_gain`, `lead_s`: lag compensation of the input (0 = off), gain a and span in
    seconds (`lead_ticks_` at the model rate), see monitors/context/calibration.py.
    """

    error = DurationError

    def __init__(
        self,
        model_rate_hz: float | None = None,
        smoothing: float = 0.1,
        floor: float = 1e-4,
        freq_power: float = 1.0,
        temperature: float = 1.0,
        min_sigma: float = 0.25,
        min_segments: int = 3,
        quantile: float = 0.995,
        hazard_floor: float = 1e-3,
        lead_gain: float = 0.0,
        lead_s: float = 0.2,
    ) -> None:
        self.model_rate_hz = model_rate_hz
        self.smoothing = smoothing
        self.floor = floor
        self.freq_power = freq_power
        self.temperature = temperature
        self.min_sigma = min_sigma
        self.min_segments = min_segments
        self.quantile = quantile
        self.hazard_floor = hazard_floor
        self.lead_gain = lead_gain
        self.lead_s = lead_s

    # ------------------------------------------------------------------ learning
    def fit(
        self,
        label_sequences: Sequence[Sequence[str]],
        rate_hz: float,
        classes: Sequence[str] | None = None,
    ) -> DurationPrior:
        """Learn from per-trial label sequences sampled at `rate_hz`; `classes` fixes the
        state order (to match a classifier's `classes_`)."""
        sc = segment_counts(label_sequences, classes, DurationError)
        self.classes_ = sc.classes
        scale = float(self.model_rate_hz or rate_hz) / rate_hz  # frames -> model ticks
        self._fit_durations([[max(n * scale, 1.0) for n in ls] for ls in sc.lengths])
        off = sc.transitions + self.smoothing
        np.fill_diagonal(off, 0.0)
        self.transition_ = off / off.sum(axis=1, keepdims=True)
        self.initial_ = sc.smoothed(sc.first, self.smoothing)
        self.class_freq_ = sc.smoothed(sc.frames, self.smoothing)
        self.rate_hz_ = float(self.model_rate_hz or rate_hz)
        if not (self.lead_gain >= 0 and self.lead_s > 0):
            raise DurationError(f"lead_gain must be >= 0 and lead_s > 0 ({self.lead_gain}, "
                                f"{self.lead_s})")  # fmt: skip
        return self

    @property
    def lead_ticks_(self) -> int:
        """The lag compensation's span in model ticks (at least one)."""
        return max(1, int(round(self.lead_s * self.rate_hz_)))

    def _fit_durations(self, lengths: list[list[float]]) -> None:
        """Log-normal (mu, sigma) per gesture in ticks, then the hazard table [C, D]."""
        pooled = np.log(np.concatenate([np.asarray(ls, float) for ls in lengths if ls]))
        mu, sigma = [], []
        for ls in lengths:
            lg = np.log(ls) if len(ls) >= self.min_segments else pooled
            mu.append(float(lg.mean()))
            sigma.append(max(float(lg.std()), self.min_sigma))
        self.log_mu_, self.log_sigma_ = np.array(mu), np.array(sigma)
        top = np.exp(self.log_mu_ + norm.ppf(self.quantile) * self.log_sigma_)
        self.max_ticks_ = int(np.ceil(top.max()))
        self.hazard_ = np.stack(
            [
                hazard(lognormal_pmf(m, s, self.max_ticks_), self.hazard_floor)
                for m, s in zip(self.log_mu_, self.log_sigma_, strict=True)
            ]
        )

    # ------------------------------------------------------------------ filtering
    def stream(self) -> DurationFilter:
        """A streaming filter starting from the initial distribution at duration 1."""
        return DurationFilter(self)

    # ------------------------------------------------------------------ persistence
    _CONFIG = (
        "model_rate_hz",
        "smoothing",
        "floor",
        "freq_power",
        "temperature",
        "min_sigma",
        "min_segments",
        "quantile",
        "hazard_floor",
        "lead_gain",
        "lead_s",
    )
    _OPTIONAL = {"lead_gain": 0.0, "lead_s": 0.2}  # records written before lag compensation
    _LEARNED = ("transition_", "initial_", "class_freq_", "log_mu_", "log_sigma_", "hazard_")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready configuration and learned state (for monitor.json)."""
        d: dict[str, Any] = {k: getattr(self, k) for k in self._CONFIG}
        d["classes"] = [str(g) for g in self.classes_]
        d |= {k.rstrip("_"): getattr(self, k).tolist() for k in self._LEARNED}
        d |= {"rate_hz": self.rate_hz_, "max_ticks": self.max_ticks_}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DurationPrior:
        try:
            m = cls(**{k: d[k] if k in d else cls._OPTIONAL[k] for k in cls._CONFIG})
            m.classes_ = np.array(d["classes"])
            for k in cls._LEARNED:
                setattr(m, k, np.array(d[k.rstrip("_")], dtype=np.float64))
            m.rate_hz_, m.max_ticks_ = float(d["rate_hz"]), int(d["max_ticks"])
        except KeyError as exc:
            raise DurationError(f"duration prior record lacks key {exc}") from None
        c = len(m.classes_)
        if m.transition_.shape != (c, c) or m.hazard_.shape != (c, m.max_ticks_):
            raise DurationError(f"duration prior record: shapes do not match {c} classes")
        return m


class DurationFilter:
    """Streaming forward filter over (gesture, ticks in it): `step(probs [C]) -> [C]`.

    `belief[g, d]` is P(gesture g, in it for d + 1 ticks | inputs so far). One step: the
    compiled prediction (`_duration_predict`, ~4 C D flops), filterpy's discrete Bayes
    `update` on the gesture marginal, and the compiled re-weighting of the durations.
    """

    def __init__(self, prior: DurationPrior) -> None:
        self.prior = prior
        self._hazard = np.ascontiguousarray(prior.hazard_, dtype=np.float64)
        self._stay = 1.0 - self._hazard
        self._trans = np.ascontiguousarray(prior.transition_, dtype=np.float64)
        self._initial = np.ascontiguousarray(prior.initial_, dtype=np.float64)
        self._lead = (
            LeadCompensator(prior.lead_gain, prior.lead_ticks_, prior.floor)
            if prior.lead_gain > 0
            else None
        )
        self.reset()

    def reset(self) -> None:
        self.belief: np.ndarray | None = None
        self._belief = np.zeros_like(self._hazard)
        self._pred = np.zeros_like(self._hazard)
        self._marg = np.zeros_like(self._initial)
        self._started = False
        if self._lead is not None:
            self._lead.reset()

    def predict(self) -> np.ndarray:
        """P(g, d) at the next tick before its observation."""
        pr = self.prior
        if self.belief is None:
            out = np.zeros_like(pr.hazard_)
            out[:, 0] = pr.initial_
            return out
        b = self.belief
        ended = (b * pr.hazard_).sum(axis=1)
        kept = b * self._stay
        out = np.empty_like(b)
        out[:, 0] = pr.transition_.T @ ended
        out[:, 1:] = kept[:, :-1]
        out[:, -1] += kept[:, -1]  # the geometric tail loops on the last bin
        return out

    def step(self, probs: np.ndarray) -> np.ndarray:
        p = self._predict(probs)
        return self._update(p)

    def slices(self, probs: np.ndarray) -> Generator[None, None, np.ndarray]:
        """`step` in two pieces (a generator: each `next` runs one; it returns `step`'s
        value): the lag compensation and prediction, then the update (monitors.ticks)."""
        p = self._predict(probs)
        yield
        return self._update(p)

    def _predict(self, probs: np.ndarray) -> np.ndarray:
        """The checked, lag-compensated input; the prediction into `_pred` / `_marg`."""
        p = np.asarray(probs, dtype=np.float64)
        if p.shape != self._initial.shape:
            p = self.prior.check(probs)  # the clear error for a wrong width
        if self._lead is not None:  # lag compensation of the input (fit side's lead_gain)
            p = self._lead.step(p)
        args = (self._hazard, self._stay, self._trans, self._initial)
        if not _duration_predict(p, self._belief, self._started, *args, self._pred, self._marg):
            raise self.prior.error("non-finite classifier probabilities")
        return p

    def _update(self, p: np.ndarray) -> np.ndarray:
        pred, marg = self._pred, self._marg
        post = update(self.prior.likelihood(p), marg.copy())  # filterpy's discrete Bayes
        _reweight(pred, marg, post, self._belief)
        self._started = True
        self.belief = self._belief
        return post


@njit(cache=True)
def _duration_predict(p, belief, started, hazard, stay, trans, initial, pred, marg):
    """The prediction P(g, d) into `pred` [C, D] and its gesture marginal into `marg` [C].
    False (and nothing written) when `p` holds a non-finite value."""
    c, nd = hazard.shape
    for g in range(c):
        if not np.isfinite(p[g]):
            return False
    pred[:] = 0.0
    if not started:
        pred[:, 0] = initial
    else:
        ended = np.zeros(c)
        for g in range(c):
            e = 0.0
            for d in range(nd):
                e += belief[g, d] * hazard[g, d]
            ended[g] = e
        for g2 in range(c):  # transition.T @ ended
            s = 0.0
            for g in range(c):
                s += trans[g, g2] * ended[g]
            pred[g2, 0] = s
        for g in range(c):
            for d in range(1, nd):
                pred[g, d] = belief[g, d - 1] * stay[g, d - 1]
            pred[g, nd - 1] += belief[g, nd - 1] * stay[g, nd - 1]  # the geometric tail
    for g in range(c):
        m = 0.0
        for d in range(nd):
            m += pred[g, d]
        marg[g] = m
    return True


@njit(cache=True)
def _reweight(pred, marg, post, belief):
    """belief = pred with each gesture's row scaled from its predicted to its posterior mass
    (the likelihood depends on the gesture only, so the duration profile is kept)."""
    c, nd = pred.shape
    for g in range(c):
        w = post[g] / max(marg[g], 1e-300)
        for d in range(nd):
            belief[g, d] = pred[g, d] * w
