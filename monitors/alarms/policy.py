"""Alarm logic budgeted on false alarms: per-gesture thresholds, hysteresis, minimum duration.

A score becomes alarms per *episode* (a maximal run of one gesture in one recording) by
these rules; the product runs one policy per source (monitors/alarms/fusion.py): the learned
one on p_unsafe, the envelope's (`envelope_policy`) on +inf while a rule is violated:

- the raw condition is `score >= on`, `on` the episode gesture's level (`run` and `fit` also
  take the OR with `envelope_violated`, an infinite score);
- the alarm is raised once the raw condition has held for `min_duration_s` (by timestamp:
  t - first raw sample >= min_duration_s; 0 raises at once), and stays on, hysteresis, until
  the score falls below `off = off_ratio * on` (an infinite level: until the violation ends);
- the learned source raises at most one alarm *event* per episode: the first raise is the
  event, later raises in the same episode only hold the flag; the envelope's policy
  (`every_raise`) makes each raise an event, so a violation after an earlier one cleared is
  new evidence, never swallowed; a new episode (gesture change) resets everything.

`AlarmPolicy.fit` chooses the `on` levels on fault-free validation recordings for a target rate
`fa_per_min`. An episode raises an event iff its *sustained level* — the highest level the
effective score stays at or above for min_duration_s — reaches `on`, so for gesture g with
n_g fault-free episodes lasting M_g minutes in total, the expected events per minute are
P(level >= on_g) n_g / M_g. Setting on_g to the (1 - p_g) quantile of its episode levels with
p_g = fa_per_min * M_g / n_g gives fa_per_min for every gesture, hence fa_per_min overall
(sum_g p_g n_g / sum_g M_g). The quantile is linear between order statistics. When p_g < 1 /
n_g (a budget that allows less than one validation event: the usual case, a few fault-free
episodes per gesture) the rate is extrapolated, not measured, so the level stays above the
fault-free range: above the largest episode level, and above the (1 - p_g) quantile of a
logit-normal fitted to the gesture's levels (their mean, the spread of levels within a gesture
pooled over gestures, `episode_spread`; `beyond_range`), so that one validation episode does
not decide where a new one may reach. No level is below LEVEL_FLOOR (a detector that never saw
an error of a gesture scores ~0 there, and a level on that noise floor turns any flicker into
an alarm), and gestures outside `learned_gestures` (those the detector learned no error of,
monitors/learn/operating_points.py) get no learned level at all. A level that lands on tied
episode levels (a gesture without a detector scores a constant) moves just above them when
they would exceed the budget.
Joint tuning (the hybrid): the envelope and the learned detector raise their own events
(monitors/alarms/fusion.py), so the budget is split between them: per gesture the envelope's
events on the fault-free validation episodes are spent first, and the learned level gets what
is left, fa_per_min x M_g - e_g events (infinite when the envelope alone already spends the
budget), so the total holds. Gestures absent from validation use the level fitted on all
episodes pooled ("*"). `run` is the batch twin of `stream().step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import norm

from twin.types import runs

POOLED = "*"
LOGIT_CLIP = 1e-6  # probabilities are clipped to [LOGIT_CLIP, 1 - LOGIT_CLIP] before the logit
LEVEL_FLOOR = 0.05  # no learned level below this P(unsafe): below it a score is noise
TIE_MARGIN = 1e-6  # how far a level that lands on tied episode levels moves above them
TIME_EPS_S = 1e-9  # durations are compared with this slack: float timestamps (0.6 - 0.4 < 0.2)


@dataclass
class AlarmPolicy:
    """Configuration: target rate, hysteresis ratio, minimum duration (sklearn-style)."""

    fa_per_min: float = 0.2
    off_ratio: float = 0.8
    min_duration_s: float = 0.1
    # every raise is an event (the envelope source: a violation after the last one cleared is
    # new evidence); False: one event per episode (the learned source)
    every_raise: bool = False
    thresholds_: dict[str, float] = field(default_factory=dict, init=False)  # learned by fit
    # the gestures whose learned score may raise an alarm (None: every gesture)
    learned_gestures_: frozenset[str] | None = field(default=None, init=False)
    report_: dict[str, dict] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        if not self.fa_per_min > 0:
            raise ValueError(f"fa_per_min must be > 0, got {self.fa_per_min}")
        if not 0.0 <= self.off_ratio <= 1.0:
            raise ValueError(f"off_ratio must be in [0, 1], got {self.off_ratio}")
        if not self.min_duration_s >= 0:
            raise ValueError(f"min_duration_s must be >= 0, got {self.min_duration_s}")

    # ------------------------------------------------------------ fitting

    def fit(
        self,
        scores: np.ndarray | None,
        gestures: np.ndarray,
        t: np.ndarray,
        recording_ids: np.ndarray,
        envelope_violated: np.ndarray | None = None,
        learned_gestures: set[str] | frozenset[str] | None = None,
    ) -> AlarmPolicy:
        """Choose the per-gesture `on` levels on fault-free validation samples (all recordings
        concatenated; `recording_ids` says which sample belongs to which). With
        `learned_gestures`, every other gesture's learned level is infinite."""
        t = np.asarray(t, dtype=float)
        s = effective_score(scores, None, len(t))
        env = (
            None if envelope_violated is None else effective_score(None, envelope_violated, len(t))
        )
        gestures = np.asarray(gestures).astype(str)
        dt = _sample_minutes(t, np.asarray(recording_ids))
        by_gesture: dict[str, list[tuple[float, float, bool]]] = {}
        envelope = self.envelope_policy()
        for a, b in episodes(gestures, recording_ids):
            level = sustained_level(t[a:b], s[a:b], self.min_duration_s)
            fired = 0 if env is None else envelope.episode_events(t[a:b], env[a:b])
            item = (level, float(dt[a:b].sum()), fired)
            by_gesture.setdefault(str(gestures[a]), []).append(item)
        pooled = [x for v in by_gesture.values() for x in v]
        spread = episode_spread(by_gesture)
        self.thresholds_, self.report_ = {}, {}
        self.learned_gestures_ = None if learned_gestures is None else frozenset(learned_gestures)
        for g, items in [*sorted(by_gesture.items()), (POOLED, pooled)]:
            allowed = g == POOLED or self.learned_gestures_ is None or g in self.learned_gestures_
            self.thresholds_[g], self.report_[g] = self._level(items, allowed, spread)
        return self

    def threshold(self, gesture: str) -> float:
        """The gesture's `on` level, else the pooled one, else +inf (never on the score);
        +inf for a gesture outside `learned_gestures_`."""
        if self.learned_gestures_ is not None and gesture not in self.learned_gestures_:
            return math.inf
        return self.thresholds_.get(gesture, self.thresholds_.get(POOLED, math.inf))

    def _level(
        self, items: list[tuple[float, float, int]], allowed: bool, spread: float
    ) -> tuple[float, dict]:
        """The learned `on` level of one gesture's episodes (sustained level, minutes, the
        envelope's events there) and its report row; infinite where the
        learned score may not raise an alarm (`allowed` False)."""
        levels = np.array([x[0] for x in items])
        minutes = sum(x[1] for x in items)
        envelope_events = sum(x[2] for x in items)
        left = self.fa_per_min * minutes - envelope_events  # what the envelope left
        p = max(left, 0.0) / len(levels) if len(levels) else 0.0
        on = upper_quantile(levels, p) if p > 0 and allowed else math.inf
        finite = levels[np.isfinite(levels)]
        if math.isfinite(on) and len(finite) and p * len(levels) < 1:
            # the budget allows less than one validation event: the rate below the top level
            # is extrapolated, not measured, so the level stays above the fault-free range,
            # by as much as the levels' spread says a new episode may reach
            on = max(on, float(finite.max()), beyond_range(finite, p, spread))
        if math.isfinite(on):
            on = max(on, LEVEL_FLOOR)
        if np.any(levels == on) and np.sum(levels >= on) > p * len(levels):
            # ties (e.g. a constant score, or the top level): above them by more than the
            # ~1e-7 the float32 batch and float64 streaming scores may differ, so both agree
            on = float(on + TIE_MARGIN * max(1.0, abs(on)))
        report = {
            "episodes": len(levels),
            "minutes": minutes,
            "allowed_events": self.fa_per_min * minutes,
            "envelope_events": int(envelope_events),
            "learned": allowed,
            "validation_events": int(np.sum(levels >= on)) if math.isfinite(on) else 0,
            "threshold": on,
        }
        return on, report

    def envelope_policy(self) -> AlarmPolicy:
        """The same rules (minimum duration, hysteresis) with no learned level: what the
        envelope source of a setup runs (a violated rule is an infinite score)."""
        return AlarmPolicy(self.fa_per_min, self.off_ratio, self.min_duration_s, every_raise=True)

    def episode_events(self, t: np.ndarray, s: np.ndarray) -> int:
        """How many events this policy raises on one episode's effective scores."""
        alarm, event = np.zeros(len(t), bool), np.zeros(len(t), bool)
        self._episode(np.asarray(t, float), s, self.threshold(""), alarm, event)
        return int(event.sum())

    def off_level(self, on: float) -> float:
        """Hysteresis: the level below which a raised alarm clears (an infinite level, the
        envelope's, clears when the violation ends, whatever the ratio)."""
        if not math.isfinite(on):
            return on
        return on * self.off_ratio if on > 0 else on

    # ------------------------------------------------------------ running

    def stream(self) -> AlarmStream:
        """Fresh per-stream state (one per recording)."""
        return AlarmStream(self)

    def run(
        self,
        t: np.ndarray,
        gestures: np.ndarray,
        scores: np.ndarray | None,
        envelope_violated: np.ndarray | None = None,
        recording_ids: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(alarm flag, new-event flag) per sample for whole recordings; equal to stepping a
        fresh `stream()` per recording."""
        t = np.asarray(t, dtype=float)
        n = len(t)
        s = effective_score(scores, envelope_violated, n)
        gestures = np.asarray(gestures).astype(str)
        ids = np.zeros(n, dtype=int) if recording_ids is None else np.asarray(recording_ids)
        alarm = np.zeros(n, dtype=bool)
        event = np.zeros(n, dtype=bool)
        for a, b in episodes(gestures, ids):
            on = self.threshold(gestures[a])
            self._episode(t[a:b], s[a:b], on, alarm[a:b], event[a:b])
        return alarm, event

    def _episode(self, t, s, on, alarm, event) -> None:
        """Fill one episode's alarm and event flags (views) interval by interval."""
        raw = _raw(s, on)
        below = s < self.off_level(on)
        run_start = _run_starts(raw)
        p, n = 0, len(t)
        while p < n:
            cand = np.flatnonzero(raw[p:]) + p
            if not len(cand):
                return
            starts = np.maximum(run_start[cand], p)
            ok = cand[t[cand] - t[starts] >= self.min_duration_s - TIME_EPS_S]
            if not len(ok):
                return
            r = int(ok[0])
            stop = np.flatnonzero(below[r + 1 :])
            j = r + 1 + int(stop[0]) if len(stop) else n
            alarm[r:j] = True
            if self.every_raise or not event.any():
                event[r] = True
            p = j

    # ------------------------------------------------------------ serialising

    def to_dict(self) -> dict:
        """JSON-ready (an infinite level is written as null)."""
        return {
            "fa_per_min": self.fa_per_min,
            "off_ratio": self.off_ratio,
            "min_duration_s": self.min_duration_s,
            "thresholds": {
                g: (v if math.isfinite(v) else None) for g, v in self.thresholds_.items()
            },
            "learned_gestures": (
                None if self.learned_gestures_ is None else sorted(self.learned_gestures_)
            ),
        }

    @classmethod
    def from_dict(cls, d: dict) -> AlarmPolicy:
        p = cls(float(d["fa_per_min"]), float(d["off_ratio"]), float(d["min_duration_s"]))
        p.thresholds_ = {
            str(g): (math.inf if v is None else float(v)) for g, v in d["thresholds"].items()
        }
        learned = d.get("learned_gestures")  # (older model folders: every gesture)
        p.learned_gestures_ = None if learned is None else frozenset(map(str, learned))
        return p


class AlarmStream:
    """The per-stream state of an AlarmPolicy: `step` one sample at a time."""

    def __init__(self, policy: AlarmPolicy) -> None:
        self.policy = policy
        self._gesture: str | None = None
        self._on_level = math.inf
        self._pending: float | None = None
        self._on = False
        self._event_done = False

    def step(
        self, t: float, gesture: str, score: float | None, envelope_violated: bool = False
    ) -> tuple[bool, bool]:
        """(alarm, new_event) after this sample; new_event on an episode's first raise (on
        every raise with `every_raise`)."""
        if gesture != self._gesture:  # a new episode: the alarm and its event budget reset
            self._gesture, self._on_level = gesture, self.policy.threshold(gesture)
            self._pending, self._on, self._event_done = None, False, False
        s = math.inf if envelope_violated else (-math.inf if score is None else float(score))
        new_event = False
        if self._on:
            if s < self.policy.off_level(self._on_level):
                self._on, self._pending = False, None
        elif s >= self._on_level and s > -math.inf:
            self._pending = t if self._pending is None else self._pending
            if t - self._pending >= self.policy.min_duration_s - TIME_EPS_S:
                self._on = True
                new_event = self.policy.every_raise or not self._event_done
                self._event_done = True
        else:
            self._pending = None
        return self._on, new_event


# ---------------------------------------------------------------- pure helpers


def effective_score(
    scores: np.ndarray | None, envelope_violated: np.ndarray | None, n: int
) -> np.ndarray:
    """The score the rules see: the learned score (-inf without one), +inf where the envelope
    is violated (the hybrid's OR)."""
    s = np.full(n, -np.inf) if scores is None else np.asarray(scores, dtype=float).copy()
    if len(s) != n:
        raise ValueError(f"{len(s)} scores for {n} samples")
    if np.isnan(s).any():
        raise ValueError("scores must not be NaN")
    if envelope_violated is not None:
        s[np.asarray(envelope_violated, dtype=bool)] = np.inf
    return s


def _logit(x: np.ndarray) -> np.ndarray:
    x = np.clip(np.asarray(x, float), LOGIT_CLIP, 1.0 - LOGIT_CLIP)
    return np.log(x / (1.0 - x))


def _probabilities(x: np.ndarray) -> bool:
    return bool(len(x)) and bool(np.all((x >= 0.0) & (x <= 1.0)))


def episode_spread(by_gesture: dict[str, list[tuple[float, float, bool]]]) -> float:
    """The pooled within-gesture standard deviation of the episodes' logit levels (scores
    that are probabilities); 0 where no gesture has two finite levels."""
    ss, dof = 0.0, 0
    for items in by_gesture.values():
        lv = np.array([x[0] for x in items])
        lv = lv[np.isfinite(lv)]
        if len(lv) >= 2 and _probabilities(lv):
            z = _logit(lv)
            ss, dof = ss + float(np.sum((z - z.mean()) ** 2)), dof + len(z) - 1
    return math.sqrt(ss / dof) if dof else 0.0


def beyond_range(levels: np.ndarray, p: float, spread: float) -> float:
    """The level a new fault-free episode exceeds with probability p, from a logit-normal
    fitted to a gesture's finite episode levels (their mean, the pooled `spread`, the
    prediction interval of a new draw); -inf where it cannot be fitted (no spread, or
    scores that are not probabilities)."""
    if spread <= 0 or not _probabilities(levels) or not 0 < p < 1:
        return -math.inf
    z = _logit(levels)
    q = float(z.mean()) + float(norm.ppf(1.0 - p)) * spread * math.sqrt(1.0 + 1.0 / len(z))
    return 1.0 / (1.0 + math.exp(-q))


def episodes(gestures: np.ndarray, recording_ids: np.ndarray) -> list[tuple[int, int]]:
    """(start, end exclusive) of every maximal run of one gesture in one recording."""
    return runs(gestures, recording_ids)


def sustained_level(t: np.ndarray, s: np.ndarray, min_duration_s: float) -> float:
    """The highest level s stays at or above for at least min_duration_s inside one episode:
    max over i of min(s[k..i]) with k the last sample at least min_duration_s before i
    (-inf when the episode is shorter)."""
    n = len(t)
    if n == 0:
        return -math.inf
    min_duration_s = min_duration_s - TIME_EPS_S
    k = np.searchsorted(t, t - min_duration_s, side="right") - 1
    # the streaming test is t[i] - t[k] >= d: make k agree with it to the last bit
    k = np.where((k >= 0) & (t - t[np.maximum(k, 0)] < min_duration_s), k - 1, k)
    nxt = np.minimum(k + 1, n - 1)
    k = np.where(t - t[nxt] >= min_duration_s, nxt, k)
    valid = k >= 0
    if not valid.any():
        return -math.inf
    i = np.flatnonzero(valid)
    return float(np.max(_range_min(s, k[i], i)))


def _range_min(s: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """min(s[lo..hi]) per pair (inclusive), by a sparse table (O(n log n))."""
    table = [s]
    width = 1
    while 2 * width <= len(s):
        prev = table[-1]
        table.append(np.minimum(prev[:-width], prev[width:]))
        width *= 2
    span = hi - lo + 1
    j = np.floor(np.log2(span)).astype(int)
    out = np.empty(len(lo))
    for level in np.unique(j):
        m = j == level
        row = table[level]
        out[m] = np.minimum(row[lo[m]], row[hi[m] - (1 << level) + 1])
    return out


def upper_quantile(levels: np.ndarray, p: float) -> float:
    """The level exceeded by a fraction p of `levels` (linear between order statistics):
    +inf when that lands on infinite levels (the budget is spent) or there is nothing finite
    to threshold; never -inf."""
    x = np.sort(np.asarray(levels, dtype=float))
    if not len(x) or not np.isfinite(x).any():
        return math.inf
    h = (1.0 - min(max(p, 0.0), 1.0)) * (len(x) - 1)
    lo, hi = int(np.floor(h)), int(np.ceil(h))
    if x[hi] == np.inf:
        return math.inf
    finite = x[np.isfinite(x)]
    if x[lo] == -np.inf:
        return float(x[hi]) if np.isfinite(x[hi]) else float(finite[0])
    return float(x[lo] + (h - lo) * (x[hi] - x[lo]))


def _raw(s: np.ndarray, on: float) -> np.ndarray:
    return (s >= on) & (s > -np.inf)


def _run_starts(flag: np.ndarray) -> np.ndarray:
    """Per sample, the index where its run of True began (meaningless where False)."""
    idx = np.arange(len(flag))
    begin = np.where(flag & ~np.concatenate([[False], flag[:-1]]), idx, 0)
    return np.maximum.accumulate(begin)


def _sample_minutes(t: np.ndarray, recording_ids: np.ndarray) -> np.ndarray:
    """Each sample's share of fault-free time: its recording's median step, in minutes (the
    convention of monitors.evaluation.metrics.false_alarms_per_minute)."""
    out = np.zeros(len(t))
    for rid in np.unique(recording_ids):
        m = recording_ids == rid
        tm = t[m]
        out[m] = (float(np.median(np.diff(tm))) if len(tm) > 1 else 0.0) / 60.0
    return out
