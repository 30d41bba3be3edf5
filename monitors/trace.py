"""One computation per recording, then fusion per setup: `trace(recording) -> Trace` and
`fuse(trace, setup, thresholds) -> MonitorRun`.

A `Trace` holds everything about a recording that does not depend on the setup or the alarm
thresholds, each computed once and vectorised: the kinematics, the model ticks, the gesture
posteriors with and without the gesture prior (and the gestures they choose), the detectors'
p_unsafe on the estimated and on the true gestures (perfect boundaries) and of the
non-context detector, and the envelope verdicts under the estimated and the true gestures.
`fuse` then picks the setup's gesture, score and verdicts and runs the fusion. Training's
threshold choice, the evaluation and the bench's offline figure all go through it; the
streaming `MonitorStream.step` gives the same numbers (tested over every stage and setup).

Kinematics: a recording's own `kin` is used when it is the twin's output for its joints (as
`monitors.learn.recording.from_trajectory` makes it) or when it has no joints (JIGSAWS); otherwise
the
twin computes them from the joints, which are the truth of a joint-level log.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from monitors.alarms.fusion import SETUPS, USES_ENVELOPE, USES_LEARNED, USES_TRUTH, Fusion
from monitors.context.classifier_inputs import FeatureConfig, features
from monitors.context.priors import PriorModel
from monitors.detect.baseline_cnn import ErrorDetectors, select_features
from monitors.envelope.envelope import Envelope, EnvelopeResult
from monitors.learn.recording import Recording, take_samples
from monitors.types import MonitorConfig, MonitorRun, tick_mask
from twin.kinematics import Twin
from twin.types import Kinematics, gesture_array

ESTIMATED, TRUTH = "estimated", "truth"  # the two gesture sources a setup can act on


@dataclass
class Trace:
    """One recording computed once (per input sample unless said otherwise)."""

    t: np.ndarray
    tick: np.ndarray
    kin: Kinematics
    truth: np.ndarray  # the true gestures
    estimated: np.ndarray  # the gestures the monitor estimates (with the prior if it uses one)
    estimated_raw: np.ndarray  # the classifier's own argmax (no prior)
    posterior: np.ndarray | None  # [n_ticks, C], what `estimated` comes from
    posterior_raw: np.ndarray | None  # [n_ticks, C]
    p: dict[str, np.ndarray] = field(default_factory=dict)  # detector key -> p_unsafe [N]
    envelope: dict[str, EnvelopeResult] = field(default_factory=dict)  # gesture source ->
    compute_s: float = 0.0
    _violations: dict[str, list] = field(default_factory=dict, repr=False)

    def gestures(self, source: str) -> np.ndarray:
        return self.truth if source == TRUTH else self.estimated

    def violations(self, source: str) -> Sequence[str | None]:
        """Per sample the first violated rule's explanation or None (one sequence per source,
        its explanations built when read: `EnvelopeResult.first_violations`)."""
        if source not in self._violations:
            self._violations[source] = self.envelope[source].first_violations()
        return self._violations[source]


def gesture_source(setup: str) -> str:
    """Which gestures a setup acts on."""
    return TRUTH if setup in USES_TRUTH else ESTIMATED


def detector_key(setup: str) -> str:
    """Which detector scores a setup uses: the non-context one, or the context detectors on
    the estimated or the true gestures."""
    return "non-context" if setup == "non-context" else gesture_source(setup)


def _hold(values: np.ndarray, tick: np.ndarray, before=None) -> np.ndarray:
    """Per-sample values from per-tick values: each tick's value holds until the next
    (`before` ahead of the first tick: the stream's initial output)."""
    idx = np.cumsum(tick) - 1
    held = np.asarray(values)[np.maximum(idx, 0)]
    if before is not None and len(idx) and idx[0] < 0:
        held[idx < 0] = before
    return held


def handed_over(tick: np.ndarray, handover: int) -> np.ndarray:
    """Where the model ticks' results are first used: `handover` samples after each tick
    (ticks whose hand-over falls past the end are never used; monitors.ticks)."""
    if handover == 0:
        return tick
    out = np.zeros_like(tick)
    ai = np.flatnonzero(tick) + handover
    out[ai[ai < len(tick)]] = True
    return out


def kinematics(rec: Recording, twin: Twin | None) -> Kinematics:
    """The recording's kinematics as the monitor sees them (see the module docstring)."""
    if twin is None or rec.traj is None:
        return rec.kin
    if rec.kin_is_twin and rec.robots == {a: r.name for a, r in twin.robots.items()}:
        return rec.kin
    return twin.run(rec.traj)


def trace(
    rec: Recording,
    config: MonitorConfig,
    *,
    envelope: Envelope | None = None,
    classifier=None,
    prior: PriorModel | None = None,
    detectors: ErrorDetectors | None = None,
    non_context: ErrorDetectors | None = None,
    setups: Sequence[str] = SETUPS,
    twin: Twin | None = None,
    handover: int = 0,
) -> Trace:
    """Every stage the given setups need on one recording, each computed once. The models
    run at the model clock's ticks; their results are used from `handover` samples later
    on (`MonitorStream` does the same: monitors.ticks), so `Trace.tick` marks those."""
    t0 = time.perf_counter()
    twin = twin or (Twin(config.robots) if config.robots else None)
    kin = kinematics(rec, twin)
    t = kin.t
    model_tick = tick_mask(t, config.model_rate_hz)
    tick = handed_over(model_tick, handover)
    n, ti = len(t), np.flatnonzero(model_tick)
    used = int(tick.sum())  # the ticks whose results are used
    truth = gesture_array(rec.gesture)
    est = est_raw = gesture_array(None, n)
    est_ti = gesture_array(None, len(ti))  # each tick's own estimate (its detector's input)
    post = post_raw = None
    # the models see the samples at their ticks only: features are per sample, so computing
    # them at the ticks gives the rows a whole-recording computation would give there
    kin_ti = Kinematics(t[ti], {a: np.asarray(k)[ti] for a, k in kin.arms.items()})
    traj_ti = take_samples(rec.traj, ti) if rec.traj is not None else None
    if classifier is not None:
        fcfg = FeatureConfig.from_dict(config.features)
        joints = {a: traj_ti.arms[a].q for a in traj_ti.arms} if traj_ti else None
        X = features(kin_ti, fcfg, joints if fcfg.joints else None)
        post_raw = classifier.predict_proba(X)
        classes = gesture_array(classifier.classes_)
        post = prior.filter(post_raw) if prior is not None and config.use_prior else post_raw
        est_ti = classes[post.argmax(axis=1)]
        est_raw = _hold(classes[post_raw.argmax(axis=1)][:used], tick, "")
        est = _hold(est_ti[:used], tick, "")
        post, post_raw = post[:used], post_raw[:used]
    tr = Trace(t, tick, kin, truth, est, est_raw, post, post_raw)
    learned = [s for s in setups if s in USES_LEARNED]
    Xd = None
    for key in dict.fromkeys(detector_key(s) for s in learned):
        det = non_context if key == "non-context" else detectors
        if det is None:
            continue
        if Xd is None and getattr(det, "inputs", "window") == "window":
            Xd = select_features(kin_ti, config.detector_groups, config.arms, traj_ti)
        g_ti = truth[ti] if key == TRUTH else est_ti
        if getattr(det, "inputs", "window") == "gesture":  # the shared detector
            p_ti = det.predict_ticks(kin_ti.arms, g_ti)
        else:
            p_ti = det.predict_proba(Xd, g_ti)
        tr.p[key] = _hold(np.asarray(p_ti)[:used], tick, 0.0)
    if envelope is not None:
        for src in dict.fromkeys(gesture_source(s) for s in setups if s in USES_ENVELOPE):
            tr.envelope[src] = envelope.run(kin, rec.traj, gestures=tr.gestures(src))
    tr.compute_s = time.perf_counter() - t0
    return tr


def fuse(
    tr: Trace,
    setup: str,
    thresholds: dict[str, float] | None = None,
    fusion: Fusion | None = None,
) -> MonitorRun:
    """A setup's run from a trace: its gestures, p_unsafe, envelope verdicts and alarms."""
    t0 = time.perf_counter()
    fusion = fusion or Fusion(setup, thresholds)
    n = len(tr.t)
    src = gesture_source(setup)
    gesture = tr.gestures(src)
    p = tr.p.get(detector_key(setup)) if setup in USES_LEARNED else None
    p = np.zeros(n) if p is None else p
    env = np.zeros(n, dtype=bool)
    violation: Sequence[str | None] = [None] * n
    if setup in USES_ENVELOPE and src in tr.envelope:
        env, violation = tr.envelope[src].any, tr.violations(src)
    arms = tr.envelope[src].first_violation_arms() if env.any() else ""
    fused = fusion.run(tr.t, gesture, p, violation, tr.tick, arms)
    return MonitorRun(
        tr.t,
        tr.tick,
        gesture,
        tr.estimated,
        tr.posterior,
        p,
        env,
        fused.alarm,
        fused.events,
        tr.compute_s + time.perf_counter() - t0,
    )
