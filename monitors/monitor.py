"""The monitor: twin -> features -> (envelope || context -> detector) -> fusion -> alarms.

`Monitor.step(sample)` is the real-time path (one input sample); `Monitor.run(recording)`
the offline path (a whole stream, vectorised where the parts allow). Both give the same
gestures, p_unsafe and alarms (tested).

Multi-rate by timestamp: the twin and the envelope run on every input sample; the learned
parts (gesture classifier, Markov filter, detectors) tick at `model_rate_hz` on the newest
sample and hold their output between ticks. Sample i is a tick when the model clock
floor((t_i - t_0) * model_rate) has advanced since sample i-1 (sample 0 always ticks).

Setups (`MonitorConfig.setup`): `envelope` (rules only; learned envelope bounds follow the
estimated gesture when a classifier is present), `learned` (context-specific detectors on
the estimated gesture), `hybrid` (both), `non-context` (one detector for all gestures, no
envelope), `perfect-boundaries` (hybrid with the true gestures in place of the estimate).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from monitors.data import Recording
from monitors.detectors import ErrorDetectors, select_features, select_sample
from monitors.envelope import Envelope
from monitors.features import FeatureConfig, FeatureStream, features
from monitors.fusion import SETUPS, USES_ENVELOPE, USES_LEARNED, Alarm, Fusion
from monitors.markov import MarkovPrior
from twin.kinematics import Twin
from twin.types import Kinematics

TICK_EPS = 1e-9  # keeps t = k / rate exactly on tick k despite float rounding


@dataclass
class MonitorConfig:
    """Everything that shapes a monitor, saved in monitor.json."""

    setup: str = "hybrid"
    robots: dict[str, str] | None = None  # arm -> robot; None = kinematics-level input
    arms: tuple[str, ...] = ("left", "right")
    input_rate_hz: float = 1000.0
    model_rate_hz: float = 50.0
    features: dict = field(default_factory=lambda: FeatureConfig().to_dict())
    detector_groups: str = "CRGV"
    gestures: tuple[str, ...] = ()
    use_prior: bool = True

    def __post_init__(self) -> None:
        if self.setup not in SETUPS:
            raise ValueError(f"unknown setup {self.setup!r} (one of {', '.join(SETUPS)})")
        self.arms = tuple(self.arms)
        self.gestures = tuple(self.gestures)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["arms"], d["gestures"] = list(self.arms), list(self.gestures)
        return d


@dataclass
class Sample:
    """One input sample: joints (joint-level logs) or the 19 variables per arm (JIGSAWS)."""

    t: float
    q: dict[str, np.ndarray] | None = None
    jaw: dict[str, float] | None = None
    kin: dict[str, np.ndarray] | None = None
    gesture_truth: str = ""  # used by the perfect-boundaries setup only


@dataclass
class MonitorOutput:
    """What the monitor says about one sample."""

    t: float
    tick: bool
    gesture: str
    posterior: np.ndarray | None
    p_unsafe: float
    violations: list  # envelope Verdicts violated at this sample
    alarm: bool
    new_alarms: list[Alarm]
    kin: dict[str, np.ndarray]


@dataclass
class MonitorRun:
    """The offline result over a stream (per input sample unless said otherwise)."""

    t: np.ndarray
    tick: np.ndarray
    gesture: np.ndarray  # the gesture the monitor acted on (estimate, or truth if perfect)
    gesture_estimated: np.ndarray
    posterior: np.ndarray | None  # [n_ticks, C]
    p_unsafe: np.ndarray
    envelope: np.ndarray  # any rule violated
    alarm: np.ndarray
    alarms: list[Alarm]
    compute_s: float = 0.0


def tick_mask(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """The model clock: True where floor((t - t0) * rate) advances (and at sample 0)."""
    if len(t) == 0:
        return np.zeros(0, dtype=bool)
    k = np.floor((np.asarray(t) - t[0]) * rate_hz + TICK_EPS)
    return np.concatenate([[True], np.diff(k) > 0])


def _hold(values: np.ndarray, tick: np.ndarray) -> np.ndarray:
    """Per-sample values from per-tick values: each tick's value holds until the next."""
    return values[np.cumsum(tick) - 1]


class Monitor:
    """A context-aware safety monitor; build it with `monitors.train` or `Monitor.load`."""

    def __init__(
        self,
        config: MonitorConfig,
        envelope: Envelope | None = None,
        classifier=None,
        prior: MarkovPrior | None = None,
        detectors: ErrorDetectors | None = None,
        fusion: Fusion | None = None,
    ) -> None:
        self.config = config
        self.envelope = envelope
        self.classifier = classifier
        self.prior = prior
        self.detectors = detectors
        self.fusion = fusion or Fusion(config.setup)
        self.feature_config = FeatureConfig.from_dict(config.features)
        self.twin = Twin(config.robots) if config.robots else None
        self.reset()

    # ---- which parts run -----------------------------------------------------------------
    @property
    def uses_envelope(self) -> bool:
        return self.envelope is not None and self.config.setup in USES_ENVELOPE

    @property
    def uses_detectors(self) -> bool:
        return self.detectors is not None and self.config.setup in USES_LEARNED

    @property
    def uses_context(self) -> bool:
        return self.classifier is not None

    @classmethod
    def load(cls, path, setup: str | None = None, backend: str = "torch") -> Monitor:
        """`Monitor.load(folder)`: see `monitors.monitor.load`."""
        return load(path, setup, backend)

    def describe(self) -> str:
        parts = []
        if self.uses_context:
            prior = " + Markov prior" if self.prior is not None and self.config.use_prior else ""
            parts.append(f"context {type(self.classifier).__name__}{prior}")
        if self.uses_detectors:
            parts.append("non-context detector" if not self.detectors.context else "detectors")
        if self.uses_envelope:
            parts.append("envelope rules" + (" (learned bounds)" if self.envelope.fitted else ""))
        return f"{self.config.setup}: " + ", ".join(parts or ["nothing"])

    # ---- streaming -----------------------------------------------------------------------
    def reset(self) -> None:
        """Start a new stream."""
        if self.twin is not None:
            self.twin.reset()
        if self.envelope is not None:
            self.envelope.reset()
        if self.detectors is not None:
            self.detectors.reset()
        self.fusion.reset()
        self._features = FeatureStream(self.feature_config)
        self._cls = self.classifier.stream() if self.uses_context else None
        self._filter = self.prior.stream() if self._use_prior else None
        self._t0: float | None = None
        self._clock = -1.0
        self._gesture = ""
        self._posterior: np.ndarray | None = None
        self._p = 0.0

    @property
    def _use_prior(self) -> bool:
        return self.prior is not None and self.config.use_prior and self.uses_context

    def _kin_sample(self, s: Sample) -> dict[str, np.ndarray]:
        if s.kin is not None:
            return s.kin
        if self.twin is None:
            raise ValueError("this monitor takes kinematics samples (it has no robot models)")
        return self.twin.step(s.t, s.q, s.jaw or {})

    def step(self, s: Sample) -> MonitorOutput:
        """One input sample through every stage."""
        kin = self._kin_sample(s)
        if self._t0 is None:
            self._t0 = s.t
        k = math.floor((s.t - self._t0) * self.config.model_rate_hz + TICK_EPS)
        tick = k > self._clock
        if tick:
            self._clock = k
            self._tick(s, kin)
        gesture = s.gesture_truth if self.config.setup == "perfect-boundaries" else self._gesture
        violations, reason = [], None
        if self.uses_envelope:
            v = self.envelope.step(s.t, kin, s.q, s.jaw, gesture=gesture or None)
            if v.violated.any():  # explanations are built once, only at violated samples
                violations = v.violations()
                reason = violations[0].explanation
        n_events = len(self.fusion.events)
        alarm = self.fusion.step(s.t, gesture, self._p, reason, tick)
        return MonitorOutput(
            s.t,
            tick,
            gesture,
            self._posterior,
            self._p,
            violations,
            alarm,
            self.fusion.events[n_events:],
            kin,
        )

    def _tick(self, s: Sample, kin: dict[str, np.ndarray]) -> None:
        if self._cls is not None:
            self._context_tick(s, kin)
        if self.uses_detectors:
            self._detector_tick(s, kin)

    def _context_tick(self, s: Sample, kin: dict[str, np.ndarray]) -> None:
        """Features -> classifier -> Markov filter -> gesture (timed alone by the bench)."""
        x = self._features.step(kin, s.q if self.feature_config.joints else None)
        probs = self._cls.step(x)
        post = self._filter.step(probs) if self._filter is not None else probs
        self._posterior = post
        self._gesture = str(self.classifier.classes_[int(np.argmax(post))])

    def _detector_tick(self, s: Sample, kin: dict[str, np.ndarray]) -> None:
        """The current gesture's detector on the newest sample (timed alone by the bench)."""
        g = s.gesture_truth if self.config.setup == "perfect-boundaries" else self._gesture
        x = select_sample(kin, self.config.detector_groups, self.config.arms, s.q)
        self._p = float(self.detectors.step(x, g))

    # ---- offline -------------------------------------------------------------------------
    def run(self, rec: Recording) -> MonitorRun:
        """A whole recording at once; the same outputs as stepping through it."""
        import time

        t0 = time.perf_counter()
        self.reset()
        kin = self._kinematics(rec)
        t = kin.t
        tick = tick_mask(t, self.config.model_rate_hz)
        n, ti = len(t), np.flatnonzero(tick)
        est = np.full(n, "", dtype="<U8")
        posterior = None
        if self.uses_context:
            joints = {a: rec.traj.arms[a].q for a in rec.traj.arms} if rec.traj else None
            X = features(kin, self.feature_config, joints if self.feature_config.joints else None)
            probs = self.classifier.predict_proba(X[ti])
            posterior = self.prior.filter(probs) if self._use_prior else probs
            est = _hold(self.classifier.classes_[posterior.argmax(axis=1)].astype("<U8"), tick)
        perfect = self.config.setup == "perfect-boundaries"
        gesture = np.asarray(rec.gesture).astype("<U8") if perfect else est
        p = np.zeros(n)
        if self.uses_detectors:
            Xd = select_features(kin, self.config.detector_groups, self.config.arms, rec.traj)
            p = _hold(np.asarray(self.detectors.predict_proba(Xd[ti], gesture[ti])), tick)
        violation: list[str | None] = [None] * n
        env = np.zeros(n, dtype=bool)
        if self.uses_envelope:
            res = self.envelope.run(kin, rec.traj, gestures=gesture)
            env, violation = res.any, res.first_violations()
        alarm = self.fusion.run(t, gesture, p, violation, tick)
        return MonitorRun(
            t,
            tick,
            gesture,
            est,
            posterior,
            p,
            env,
            alarm,
            list(self.fusion.events),
            time.perf_counter() - t0,
        )

    def _kinematics(self, rec: Recording) -> Kinematics:
        if self.twin is not None and rec.traj is not None:
            return self.twin.run(rec.traj)
        return rec.kin


def load(path, setup: str | None = None, backend: str = "torch") -> Monitor:
    """The Monitor stored in a model folder (`twin train` writes them), of one setup."""
    from monitors.model_io import load_bundle

    return load_bundle(path, backend).monitor(setup)
