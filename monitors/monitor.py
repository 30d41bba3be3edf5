"""The monitor: twin -> features -> (envelope || context -> detector) -> fusion -> alarms.

`Monitor` is a pure composition of fitted parts (twin robots, envelope, gesture classifier,
Markov prior, detectors, fusion configuration) and never holds stream state.
`Monitor.stream(backend)` gives a `MonitorStream` whose `step(sample) -> MonitorOutput` is the
real-time path (one input sample); two streams of one monitor are independent (tested).
`Monitor.run(recording)` is the offline path: `monitors.trace.trace` computes every stage once
(vectorised) and `monitors.trace.fuse` fuses it for the monitor's setup. Both paths give the
same gestures, p_unsafe and alarms (one generic test over every stage and setup).

Multi-rate by timestamp: the twin and the envelope run on every input sample; the learned
parts (gesture classifier, Markov filter, detectors) tick at `model_rate_hz` on the newest
sample and hold their output between ticks. Sample i is a tick when the model clock
floor((t_i - t_0) * model_rate) has advanced since sample i-1 (sample 0 always ticks).
Two loops (`monitors.ticks`): at high input rates (>= 200 Hz) a tick's work is spread over
the samples after it and its result is used from sample i + `Monitor.handover` on (fixed by
the models' structure: 15 samples = 15 ms for the bench's models at 1 kHz), so no sample
carries a whole tick; `Monitor.run` and `trace(..., handover=)` model the same hand-over.
A live stream (`stream(overload_s=monitors.ticks.OVERLOAD_S)`, as `twin monitor` runs it)
skips ticks under overload (a tick's sample waited too long since it arrived) and counts
them (`MonitorStream.tick_stats`); the envelope runs on every sample regardless.

Setups (`MonitorConfig.setup`, names in `monitors.alarms.fusion.SETUPS`): `envelope` (rules only;
learned envelope bounds follow the estimated gesture when a classifier is present), `learned`
(context-specific detectors on the estimated gesture), `hybrid` (both), `non-context` (one
detector for all gestures, no envelope), `perfect-boundaries` (hybrid with the true gestures
in place of the estimate).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from monitors.alarms.fusion import USES_ENVELOPE, USES_LEARNED, USES_TRUTH, Alarm, Fusion
from monitors.context.classifier_inputs import FeatureConfig, FeatureStream
from monitors.context.nets import SLICE_LAYERS
from monitors.context.priors import PriorModel, prior_kind
from monitors.detect.baseline_cnn import ErrorDetectors, select_sample
from monitors.envelope.envelope import Envelope
from monitors.ticks import TickJob, TickSchedule
from monitors.trace import Trace, fuse, trace
from monitors.types import TICK_EPS, MonitorConfig, MonitorOutput, MonitorRun, Sample, tick_mask
from twin.kinematics import ArmRows, Twin

__all__ = [
    "Monitor", "MonitorConfig", "MonitorOutput", "MonitorRun", "MonitorStream", "Sample",
    "load", "tick_mask",
]  # fmt: skip

SPREAD_MIN_RATE_HZ = 200.0  # input rates from which a tick's work is spread over samples


class Monitor:
    """A context-aware safety monitor; build it with `monitors.learn.train` or `Monitor.load`.

    `backend` is the default inference backend of its streams ("torch", "onnx", "fast");
    the fitted parts are never changed by it."""

    def __init__(
        self,
        config: MonitorConfig,
        envelope: Envelope | None = None,
        classifier=None,
        prior: PriorModel | None = None,
        detectors: ErrorDetectors | None = None,
        fusion: Fusion | None = None,
        backend: str = "torch",
    ) -> None:
        self.config = config
        self.envelope = envelope
        self.classifier = classifier
        self.prior = prior
        self.detectors = detectors
        self.fusion = fusion or Fusion(config.setup)
        self.backend = backend
        self.feature_config = FeatureConfig.from_dict(config.features)
        self.twin = Twin(config.robots) if config.robots else None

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

    @property
    def uses_prior(self) -> bool:
        return self.prior is not None and self.config.use_prior and self.uses_context

    @property
    def uses_models(self) -> bool:
        return self.uses_context or self.uses_detectors

    @property
    def handover(self) -> int:
        """Input samples from a model tick to the sample that first uses its result: the
        tick's pieces (features, TCN layers by `SLICE_LAYERS`, prior, detector) when the
        input rate is >= `SPREAD_MIN_RATE_HZ` and they fit between two ticks, else 0 (the
        tick runs inline). A property of the models, not of the backend."""
        rate, model_rate = self.config.input_rate_hz, self.config.model_rate_hz
        if not self.uses_models or rate < SPREAD_MIN_RATE_HZ:
            return 0
        pieces = int(self.uses_detectors)
        if self.uses_context:
            prior = (2 if prior_kind(self.prior) == "duration" else 1) if self.uses_prior else 0
            pieces += 1 + classifier_pieces(self.classifier) + prior
        return pieces if pieces < rate / model_rate else 0

    @classmethod
    def load(cls, path, setup: str | None = None, backend: str = "torch") -> Monitor:
        """`Monitor.load(folder)`: see `monitors.monitor.load`."""
        return load(path, setup, backend)

    def describe(self) -> str:
        parts = []
        if self.uses_context:
            prior = f" + {prior_kind(self.prior)} prior" if self.uses_prior else ""
            parts.append(f"context {classifier_name(self.classifier)}{prior}")
        if self.uses_detectors:
            parts.append("non-context detector" if not self.detectors.context else "detectors")
        if self.uses_envelope:
            parts.append("envelope rules" + (" (learned bounds)" if self.envelope.fitted else ""))
        return f"{self.config.setup}: " + ", ".join(parts or ["nothing"])

    # ---- the two paths -------------------------------------------------------------------
    def stream(
        self,
        backend: str | None = None,
        *,
        handover: int | None = None,
        overload_s: float | None = None,
    ) -> MonitorStream:
        """Fresh per-stream state of every part; `backend` overrides the monitor's default,
        `handover` its `handover` (0: ticks inline), `overload_s` the lag behind the
        input's clock from which ticks are skipped (None, the default: never, so replays
        and tests are deterministic; live sources pass `monitors.ticks.OVERLOAD_S`)."""
        return MonitorStream(self, backend or self.backend, handover, overload_s)

    def trace(self, rec, handover: int | None = None) -> Trace:
        """Every stage this monitor's setup needs, computed once (`monitors.trace.trace`),
        with the model outputs handed over as the monitor's streams do (`handover`)."""
        nc = self.config.setup == "non-context"
        return trace(
            rec,
            self.config,
            envelope=self.envelope,
            classifier=self.classifier,
            prior=self.prior,
            detectors=None if nc else self.detectors,
            non_context=self.detectors if nc else None,
            setups=(self.config.setup,),
            handover=self.handover if handover is None else handover,
        )

    def run(self, rec, handover: int | None = None) -> MonitorRun:
        """A whole recording at once; the same outputs as stepping through it (a stream
        of the same `handover` that skipped no tick)."""
        return fuse(self.trace(rec, handover), self.config.setup, fusion=self.fusion)


class MonitorStream:
    """One stream through a monitor: all of its state (twin, features, classifier, filter,
    detector window, envelope rings, fusion debouncers, model clock)."""

    def __init__(
        self,
        monitor: Monitor,
        backend: str = "torch",
        handover: int | None = None,
        overload_s: float | None = None,
    ) -> None:
        m = self.monitor = monitor
        self.config = m.config
        self._perfect = m.config.setup in USES_TRUTH
        self._twin = m.twin.stream() if m.twin is not None else None
        self._features = FeatureStream(m.feature_config)
        self._cls = m.classifier.stream(backend) if m.uses_context else None
        self._filter = m.prior.stream() if m.uses_prior else None
        det_backend = "onnx" if backend in ("onnx", "fast") and _has_onnx(m.detectors) else "torch"
        self._det = m.detectors.stream(det_backend) if m.uses_detectors else None
        self._shared = getattr(m.detectors, "inputs", "window") == "gesture"  # kin + gesture
        self._env = m.envelope.stream() if m.uses_envelope else None
        # the array path: the twin's buffers go to the envelope as they are (same arm order)
        tw, env = self._twin, self._env
        self._arrays = tw is not None and (env is None or env.arms == tw.arms)
        self._arm_index = {arm: a for a, arm in enumerate(tw.arms)} if tw is not None else {}
        self._n_arms = len(self._arm_index)
        self.fusion = m.fusion.stream()
        self._classes = m.classifier.classes_ if m.uses_context else None
        self._joints = bool(m.feature_config.joints)
        self._t0: float | None = None
        self._clock = -1.0
        self._gesture = ""
        self._posterior: np.ndarray | None = None
        self._p = 0.0
        self._n = 0  # samples so far
        self._models = m.uses_models
        self._pieces = getattr(self._cls, "slices", None)  # the TCN step in pieces
        self._filter_pieces = getattr(self._filter, "slices", None)  # the duration prior's
        handover = m.handover if handover is None else handover
        self.ticks = TickSchedule(handover if self._models else 0, overload_s)

    @property
    def events(self) -> list[Alarm]:
        """Every alarm event of the stream so far (open ones have end None)."""
        return self.fusion.events

    def _kin_sample(self, s: Sample) -> Mapping[str, np.ndarray]:
        if s.kin is not None:
            return s.kin
        if self._twin is None:
            raise ValueError("this monitor takes kinematics samples (it has no robot models)")
        return ArmRows(self._arm_index, self._twin.step_rows(s.t, s.q, s.jaw or {}).copy())

    def envelope_margin(self) -> tuple[float, str, str] | None:
        """(margin, rule, arm) of the last sample's envelope (`EnvelopeSample.margin`); None
        without an envelope or a rule with a bound. Built when asked (a display rate)."""
        return self._env.sample().margin() if self._env is not None and self._n else None

    def tick_stats(self) -> dict[str, Any]:
        """Model ticks run and skipped, the hand-over, the largest lag behind the input."""
        return self.ticks.stats()

    def step(self, s: Sample, received: float | None = None) -> MonitorOutput:
        """One input sample through every stage: the per-sample path (twin, envelope, fusion
        with the newest model outputs), then one piece of a pending model tick. `received`
        (perf_counter seconds, live sources): when the sample arrived, from which a stream
        with `overload_s` measures how far behind it is (`monitors.ticks`)."""
        kin = self._kin_sample(s)
        if self._t0 is None:
            self._t0 = s.t
        n, ticks = self._n, self.ticks
        self._n = n + 1
        k = math.floor((s.t - self._t0) * self.config.model_rate_hz + TICK_EPS)
        model_tick = k > self._clock
        if model_tick:
            self._clock = k
            if self._models:
                ticks.start(n, s.t, self._tick_job(s, kin, ticks.handover > 0), received)
        if self._models:
            tick, result = ticks.take(n)  # a tick's result handed over at this sample
            if tick:
                self._gesture, self._posterior, self._p = result
        else:
            tick = model_tick
        gesture = s.gesture_truth if self._perfect else self._gesture
        violations, reason, arm = [], None, ""
        if self._env is not None and self._envelope_step(s, kin, gesture):
            # explanations are built once, only at violated samples
            violations = self._env.sample().violations()
            reason, arm = violations[0].explanation, violations[0].arm
        events = self.fusion.events
        n_events = len(events)
        alarm = self.fusion.step(s.t, gesture, self._p, reason, tick, arm)
        new = events[n_events:] if len(events) > n_events else []
        ticks.advance()  # after the decision: the sample's piece of a pending tick
        return MonitorOutput(
            s.t, tick, gesture, self._posterior, self._p, violations, alarm, new, kin, model_tick
        )

    def _envelope_step(self, s: Sample, kin: Mapping[str, np.ndarray], gesture: str) -> int:
        """The envelope on this sample: the number of violated rules. Joint samples of a
        monitor with robots pass the twin's arrays; kinematics samples the mappings."""
        g = gesture or None
        if s.kin is None and self._arrays and s.jaw is not None and len(s.jaw) == self._n_arms:
            Q, J = self._twin.q_rows, self._twin.jaw_rows
            if s.pose is None and s.setpoint is None and not s.jaw_unknown:
                return self._env.step_arrays(s.t, kin.rows, Q, J, True, g)
            return self._env.step_arrays(
                s.t, kin.rows, Q, J, True, g, kin_by_arm=kin, q_by_arm=s.q,
                pose_by_arm=s.pose, setpoint_by_arm=s.setpoint, jaw_unknown=s.jaw_unknown,
            )  # fmt: skip
        v = self._env.step(
            s.t, kin, s.q, s.jaw, g, pose_by_arm=s.pose, setpoint_by_arm=s.setpoint,
            jaw_unknown=s.jaw_unknown,
        )  # fmt: skip
        return int(v.violated.any())

    def _tick_job(self, s: Sample, kin: Mapping[str, np.ndarray], later: bool) -> TickJob:
        """One model tick as pieces (`monitors.ticks`): features, the classifier (in pieces
        when its stream has them), the prior, the detector; returns (gesture, posterior,
        p_unsafe). `later`: the pieces run in later samples, so the joints are copied."""
        q = {a: np.array(v, dtype=float) for a, v in s.q.items()} if later and s.q else s.q
        gesture, post, p = self._gesture, self._posterior, self._p
        if self._cls is not None:
            x = self._features.step(kin, q if self._joints else None)
            yield
            if self._pieces is not None and later:
                probs = yield from self._pieces(x)
            else:
                probs = self._cls.step(x)
            if self._filter is not None:
                yield
                if self._filter_pieces is not None and later:
                    probs = yield from self._filter_pieces(probs)
                else:
                    probs = self._filter.step(probs)
            post, gesture = probs, str(self._classes[int(np.argmax(probs))])
        if self._det is not None:
            if self._cls is not None:
                yield
            p = self._detect(kin, s.gesture_truth if self._perfect else gesture, q)
        return gesture, post, p

    def _detect(self, kin: Mapping[str, np.ndarray], g: str, q) -> float:
        if self._shared:  # its gesture features step here, once per tick
            return self._det.step(kin, g)
        x = select_sample(kin, self.config.detector_groups, self.config.arms, q)
        return float(self._det.step(x, g))

    def context_tick(self, s: Sample, kin: dict[str, np.ndarray]) -> None:
        """Features -> classifier -> gesture prior -> gesture (timed alone by the bench); each
        stage is one compiled call (the TCN on backend "fast"; docs/performance.md)."""
        x = self._features.step(kin, s.q if self._joints else None)
        probs = self._cls.step(x)
        post = self._filter.step(probs) if self._filter is not None else probs
        self._posterior = post
        self._gesture = str(self._classes[int(np.argmax(post))])

    def detector_tick(self, s: Sample, kin: dict[str, np.ndarray]) -> None:
        """The current gesture's detector on the newest sample (timed alone by the bench)."""
        g = s.gesture_truth if self._perfect else self._gesture
        if self._shared:  # its gesture features step here, once per tick
            self._p = self._det.step(kin, g)
            return
        x = select_sample(kin, self.config.detector_groups, self.config.arms, s.q)
        self._p = float(self._det.step(x, g))


def classifier_name(classifier: Any) -> str:
    """The classifier's class name, "N x Name" for an ensemble of N members."""
    members = getattr(classifier, "members", [classifier])
    name = type(members[0]).__name__
    return f"{len(members)} x {name}" if len(members) > 1 else name


def classifier_pieces(classifier: Any) -> int:
    """How many pieces a tick's classifier step runs in (`NumpyTCNStream.slices`: the input
    layer, then the TCN's layers by `SLICE_LAYERS`, stage by stage; any other: one)."""
    if getattr(classifier, "kind", "") != "tcn":
        return 1
    return 1 + classifier.stages * -(-classifier.layers // SLICE_LAYERS)


def _has_onnx(det: ErrorDetectors | None) -> bool:
    return det is not None and getattr(det, "onnx_", None) is not None


def load(path, setup: str | None = None, backend: str = "torch") -> Monitor:
    """The Monitor stored in a model folder (`twin train` writes them), of one setup."""
    from monitors.learn.model_folder import load_bundle

    return load_bundle(path, backend).monitor(setup)
