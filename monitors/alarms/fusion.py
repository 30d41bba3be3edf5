"""Fusion of the envelope and the learned detector into debounced alarms and alarm events.

Per sample: the envelope source is raised when any envelope rule is violated, the learned
source when p_unsafe >= the current gesture's threshold. Each source is debounced on its own
clock — k of the last n input samples for the envelope, k of the last n model ticks for the
learned detector — and the fused alarm is their OR. An `Alarm` event opens on a debounced
rising edge and closes on the falling edge. Thresholds are chosen on validation data
(`choose_thresholds`: maximise F1 or reach a target TPR).

Setups select which sources count: `envelope`, `learned`, `hybrid` (both), `non-context`
(learned, one detector for all gestures) and `perfect-boundaries` (learned + envelope with the
true gestures instead of the estimated ones); the last two differ upstream, not here.
`SETUPS` (the method's order, (1)..(5)) and `SETUP_TITLES` are the one list of setup names.

`Fusion` is configuration only (setup, thresholds, debouncing); `Fusion.stream()` gives the
per-stream `FusionStream` (debouncers, open alarms, events) and `Fusion.run` the batch form.

With an `AlarmPolicy` (monitors/alarms/policy.py, what `monitors.learn.train` fits now: per-gesture
levels for a false-alarm budget, hysteresis, a minimum alarm duration)
the policy replaces the thresholds and the debouncers, and each source keeps its own evidence:
the envelope source raises while a rule has been violated for the minimum duration, the
learned source while p_unsafe holds the gesture's level, each with its own events (the
learned one one per episode, the envelope one per violation), so an open learned alarm never
swallows a later envelope violation (the hybrid
detects every run the envelope alone detects, at least as early). The fused flag is their
OR; each `Alarm` names its source. Models without a policy (older folders) keep the debounced
thresholds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from monitors.alarms.policy import AlarmPolicy
from monitors.envelope.rules import violated_flags
from robots.errors import InputError
from twin.types import true_runs

SETUPS = ("non-context", "learned", "perfect-boundaries", "envelope", "hybrid")
SETUP_TITLES = {
    "non-context": "(1) non-context",
    "learned": "(2) learned, estimated gestures",
    "perfect-boundaries": "(3) perfect boundaries",
    "envelope": "(4) envelope only",
    "hybrid": "(5) hybrid",
}
USES_ENVELOPE = {"envelope", "hybrid", "perfect-boundaries"}
USES_LEARNED = {"learned", "hybrid", "non-context", "perfect-boundaries"}
USES_TRUTH = {"perfect-boundaries"}  # setups that act on the true gestures
SOURCES = ("envelope", "learned")  # where an alarm comes from (`Alarm.source`)


class SetupError(InputError):
    """A setup name that is not one of SETUPS."""


def check_setup(setup: str) -> str:
    """`setup` when it is one of SETUPS, else SetupError naming them."""
    if setup not in SETUPS:
        raise SetupError(f"unknown setup {setup!r} (one of {', '.join(SETUPS)})")
    return setup


@dataclass
class Alarm:
    """One alarm event: [start, end) in seconds (end None while active)."""

    start: float
    gesture: str
    source: str  # "envelope" | "learned"
    reason: str
    score: float
    arm: str = ""
    end: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Debounce:
    """k-of-n debouncer: on while at least k of the last n raw flags are on."""

    k: int = 1
    n: int = 1
    _window: deque = field(default_factory=deque, repr=False)
    _count: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.k <= self.n:
            raise ValueError(f"debounce needs 1 <= k <= n, got k={self.k}, n={self.n}")
        self._window = deque(maxlen=self.n)

    def reset(self) -> None:
        self._window.clear()
        self._count = 0

    def step(self, raw: bool) -> bool:
        if len(self._window) == self.n:
            self._count -= self._window[0]
        self._window.append(bool(raw))
        self._count += bool(raw)
        return self._count >= self.k


def debounce_batch(raw: np.ndarray, k: int, n: int) -> np.ndarray:
    """Vectorised Debounce over a whole flag sequence (same result as stepping)."""
    c = np.concatenate([[0], np.cumsum(raw.astype(np.int64))])
    idx = np.arange(1, len(raw) + 1)
    return (c[idx] - c[np.maximum(idx - n, 0)]) >= k


def choose_thresholds(
    p: np.ndarray,
    y: np.ndarray,
    gestures: np.ndarray,
    mode: str = "f1",
    target_tpr: float = 0.9,
    default: float = 0.5,
) -> dict[str, float]:
    """Per-gesture thresholds on p_unsafe from validation scores p and truth y.

    mode "f1" maximises the F1 of the erroneous class; mode "tpr" takes the highest
    threshold that reaches `target_tpr`. Gestures without erroneous validation samples, or
    whose scores are all 0 (no detector), keep `default`.
    """
    out: dict[str, float] = {}
    for g in np.unique(gestures):
        m = gestures == g
        if not y[m].any() or not g:
            continue
        out[str(g)] = _best_threshold(p[m], y[m].astype(bool), mode, target_tpr, default)
    return out


def _best_threshold(p, y, mode, target_tpr, default) -> float:
    scores = np.unique(p[p > 0])  # a threshold of 0 would alarm on every sample
    if not len(scores):
        return default
    # midpoints between neighbouring scores: a threshold equal to a validation score would
    # make that sample's alarm hang on the last bits of its floating-point value
    cands = np.concatenate([[scores[0] / 2], (scores[1:] + scores[:-1]) / 2])
    if len(cands) > 200:  # keep it cheap: 201 of the midpoints, evenly by rank
        cands = cands[np.linspace(0, len(cands) - 1, 201).astype(int)]
    best, best_val = default, -1.0
    for thr in cands[::-1]:  # high to low: first to reach the target TPR is the highest
        pred = p >= thr
        tp = np.sum(pred & y)
        tpr = tp / y.sum()
        if mode == "tpr":
            if tpr >= target_tpr:
                return float(thr)
            continue
        f1 = 2 * tp / (pred.sum() + y.sum())
        if f1 > best_val:
            best, best_val = float(thr), f1
    return best


@dataclass
class FusedRun:
    """The batch fusion of a stream: the fused alarm flag per sample and the alarm events."""

    alarm: np.ndarray
    events: list[Alarm]


class Fusion:
    """Fusion configuration; `stream()` streams, `run` is its batch twin (tested to agree)."""

    def __init__(
        self,
        setup: str = "hybrid",
        thresholds: dict[str, float] | None = None,
        default_threshold: float = 0.5,
        envelope_debounce: tuple[int, int] = (3, 5),
        learned_debounce: tuple[int, int] = (2, 3),
        policy: AlarmPolicy | None = None,
    ) -> None:
        self.setup = check_setup(setup)
        self.policy = policy
        self.thresholds = dict(thresholds or {})
        self.default_threshold = default_threshold
        self.envelope_debounce = tuple(envelope_debounce)
        self.learned_debounce = tuple(learned_debounce)

    def threshold(self, gesture: str) -> float:
        """The gesture's threshold, else the all-gestures one ("*"), else the default."""
        return self.thresholds.get(gesture, self.thresholds.get("*", self.default_threshold))

    def stream(self) -> FusionStream:
        """Fresh per-stream state (debouncers, open alarms, events)."""
        return FusionStream(self)

    def run(
        self,
        t: np.ndarray,
        gesture: np.ndarray,
        p_unsafe: np.ndarray,
        violation: list[str | None],
        tick: np.ndarray,
        arm: str | Sequence[str] = "",
    ) -> FusedRun:
        """The whole stream at once (vectorised): the fused alarm flag per sample and the
        events `stream().step` would have produced by the last sample."""
        if self.policy is not None:
            return self._run_policy(t, gesture, p_unsafe, violation, arm)
        n = len(t)
        env_on = np.zeros(n, dtype=bool)
        learned_on = np.zeros(n, dtype=bool)
        if self.setup in USES_ENVELOPE:
            raw = violated_flags(violation)
            env_on = debounce_batch(raw, *self.envelope_debounce)
        ti = np.flatnonzero(tick)
        if self.setup in USES_LEARNED and ti.size:
            thr = np.array([self.threshold(g) for g in gesture[ti]])
            on_ticks = debounce_batch(p_unsafe[ti] >= thr, *self.learned_debounce)
            last = np.searchsorted(ti, np.arange(n), side="right") - 1
            learned_on = np.where(last >= 0, on_ticks[np.maximum(last, 0)], False)
        opened = []
        for order, (source, on) in enumerate((("envelope", env_on), ("learned", learned_on))):
            for start, end in true_runs(on):
                if source == "envelope":
                    reason, score = violation[start] or "", 1.0
                else:
                    thr_s = self.threshold(gesture[start])
                    score = float(p_unsafe[start])
                    reason = f"p_unsafe {score:.2f} >= threshold {thr_s:.2f} in {gesture[start]}"
                who = arm if isinstance(arm, str) else (arm[start] if source == "envelope" else "")
                alarm = Alarm(float(t[start]), str(gesture[start]), source, reason, score, who)
                alarm.end = float(t[end]) if end < n else None
                opened.append((start, order, alarm))
        events = [a for _, _, a in sorted(opened, key=lambda x: (x[0], x[1]))]
        return FusedRun(env_on | learned_on, events)

    def policy_sources(self) -> list[tuple[str, AlarmPolicy]]:
        """(source, its policy) of every source this setup uses under the policy: the
        envelope's has no level (a violated rule is an infinite score), the learned one the
        fitted per-gesture levels."""
        assert self.policy is not None
        out = []
        if self.setup in USES_ENVELOPE:
            out.append(("envelope", self.policy.envelope_policy()))
        if self.setup in USES_LEARNED:
            out.append(("learned", self.policy))
        return out

    def _run_policy(self, t, gesture, p_unsafe, violation, arm) -> FusedRun:
        alarm = np.zeros(len(t), dtype=bool)
        opened = []
        for order, (source, pol) in enumerate(self.policy_sources()):
            scores = np.asarray(p_unsafe, float) if source == "learned" else None
            env = violated_flags(violation) if source == "envelope" else None
            on, event = pol.run(t, gesture, scores, env)
            alarm |= on
            starts = np.flatnonzero(event)
            for k, i in enumerate(starts):
                who = arm if isinstance(arm, str) else arm[i]  # one arm, or one per sample
                a = self._policy_alarm(
                    source, t[i], str(gesture[i]), p_unsafe[i], violation[i], who
                )
                off = np.flatnonzero(~on[i:])  # it ends where its flag falls or its next begins
                ends = [i + int(off[0])] if len(off) else []
                ends += [int(starts[k + 1])] if k + 1 < len(starts) else []
                a.end = float(t[min(ends)]) if ends else None
                opened.append((i, order, a))
        events = [a for _, _, a in sorted(opened, key=lambda x: (x[0], x[1]))]
        return FusedRun(alarm, events)

    def _policy_alarm(self, source, t, gesture, p, violation, arm) -> Alarm:
        """The Alarm of a policy event of `source` at one sample."""
        if source == "envelope":
            return Alarm(float(t), gesture, "envelope", violation or "", 1.0, arm)
        on = self.policy.threshold(gesture)
        held = self.policy.min_duration_s
        reason = f"p_unsafe {p:.2f} >= level {on:.2f} in {gesture} (held {held:g} s)"
        return Alarm(float(t), gesture, "learned", reason, float(p), "")  # no one arm's rule


class FusionStream:
    """One stream through a fusion: `step(...) -> fused alarm flag`; `events` so far."""

    def __init__(self, fusion: Fusion) -> None:
        self.fusion = fusion
        self.setup = fusion.setup
        self._use_env = fusion.setup in USES_ENVELOPE
        self._use_learned = fusion.setup in USES_LEARNED
        self.reset()

    def reset(self) -> None:
        self._env = Debounce(*self.fusion.envelope_debounce)
        self._learned = Debounce(*self.fusion.learned_debounce)
        self._env_on = self._learned_on = False
        self._open: dict[str, Alarm] = {}
        self.events: list[Alarm] = []
        sources = self.fusion.policy_sources() if self.fusion.policy is not None else []
        self._policy = [(source, pol.stream()) for source, pol in sources]
        self._policy_open: dict[str, Alarm] = {}

    def step(
        self,
        t: float,
        gesture: str,
        p_unsafe: float,
        violation: str | None,
        tick: bool,
        arm: str = "",
    ) -> bool:
        """One input sample. `violation` is the first violated rule's explanation (or None);
        `tick` says whether the learned model produced a new output at this sample."""
        if self._policy:
            return self._step_policy(t, gesture, p_unsafe, violation, arm)
        if self._use_env:
            self._env_on = self._env.step(violation is not None)
            self._edge("envelope", self._env_on, t, gesture, violation or "", 1.0, arm)
        if self._use_learned and tick:
            thr = self.fusion.threshold(gesture)
            self._learned_on = self._learned.step(p_unsafe >= thr)
            reason = f"p_unsafe {p_unsafe:.2f} >= threshold {thr:.2f} in {gesture}"
            self._edge("learned", self._learned_on, t, gesture, reason, p_unsafe, "")
        return self._env_on or self._learned_on

    def _step_policy(self, t, gesture, p_unsafe, violation, arm) -> bool:
        fused = False
        for source, stream in self._policy:
            if source == "learned":
                on, new = stream.step(t, gesture, float(p_unsafe), False)
            else:
                on, new = stream.step(t, gesture, None, violation is not None)
            open_ = self._policy_open.get(source)
            if open_ is not None and (new or not on):
                open_.end = float(t)
                del self._policy_open[source]
            if new:
                alarm = self.fusion._policy_alarm(source, t, gesture, p_unsafe, violation, arm)
                self.events.append(alarm)
                self._policy_open[source] = alarm
            fused |= on
        return fused

    def _edge(self, source, on, t, gesture, reason, score, arm) -> None:
        if on and source not in self._open:
            alarm = Alarm(float(t), gesture, source, reason, float(score), arm)
            self._open[source] = alarm
            self.events.append(alarm)
        elif not on and source in self._open:
            self._open.pop(source).end = float(t)
