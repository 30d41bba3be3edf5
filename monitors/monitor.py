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
from monitors.context.priors import PriorModel, prior_kind
from monitors.detect.baseline_cnn import ErrorDetectors, select_sample
from monitors.envelope.envelope import Envelope
from monitors.trace import Trace, fuse, trace
from monitors.types import TICK_EPS, MonitorConfig, MonitorOutput, MonitorRun, Sample, tick_mask
from twin.kinematics import ArmRows, Twin

__all__ = [
    "Monitor", "MonitorConfig", "MonitorOutput", "MonitorRun", "MonitorStream", "Sample",
    "load", "tick_mask",
]  # fmt: skip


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
    def stream(self, backend: str | None = None) -> MonitorStream:
        """Fresh per-stream state of every part; `backend` overrides the monitor's default."""
        return MonitorStream(self, backend or self.backend)

    def trace(self, rec) -> Trace:
        """Every stage this monitor's setup needs, computed once (`monitors.trace.trace`)."""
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
        )

    def run(self, rec) -> MonitorRun:
        """A whole recording at once; the same outputs as stepping through it."""
        return fuse(self.trace(rec), self.config.setup, fusion=self.fusion)


class MonitorStream:
    """One stream through a monitor: all of its state (twin, features, classifier, filter,
    detector window, envelope rings, fusion debouncers, model clock)."""

    def __init__(self, monitor: Monitor, backend: str = "torch") -> None:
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

    def step(self, s: Sample) -> MonitorOutput:
        """One input sample through every stage."""
        kin = self._kin_sample(s)
        if self._t0 is None:
            self._t0 = s.t
        k = math.floor((s.t - self._t0) * self.config.model_rate_hz + TICK_EPS)
        tick = k > self._clock
        if tick:
            self._clock = k
            if self._cls is not None:
                self.context_tick(s, kin)
            if self._det is not None:
                self.detector_tick(s, kin)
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
        return MonitorOutput(
            s.t, tick, gesture, self._posterior, self._p, violations, alarm, new, kin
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


def _has_onnx(det: ErrorDetectors | None) -> bool:
    return det is not None and getattr(det, "onnx_", None) is not None


def load(path, setup: str | None = None, backend: str = "torch") -> Monitor:
    """The Monitor stored in a model folder (`twin train` writes them), of one setup."""
    from monitors.learn.model_folder import load_bundle

    return load_bundle(path, backend).monitor(setup)
