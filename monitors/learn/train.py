"""Training a monitor: every learned part from a list of Recordings, in one readable pass.

1. the twin's kinematics of each recording, sampled at the model rate (ticks);
2. the gesture classifier (context) on the context features and the true gestures;
3. the Markov prior on the training transcriptions;
4. the error detector on the detector features, the erroneous flags and the true gestures
   (the method's non-context baseline too, when a setup asks for it);
5. the envelope's learned bounds on the fault-free, error-free samples;
6. per setup an alarm policy (monitors/alarms/policy.py: per-gesture levels for a false-alarm
   budget, hysteresis, minimum duration, one event per episode) fitted on the fault-free
   validation recordings (`fit_setup_policies`); the older per-tick thresholds
   (`threshold_mode` f1 / tpr / segment) remain for comparison.

Detectors are taught with `monitors.detect.targets.training_weights` (`target_mode`, default
"auto": the shared detector chooses between the causal "unsafe" and "masked" targets in its
inner folds): a fault-free prefix of an erroneous gesture is never a training positive
(docs/alarms.md).

The result is a `MonitorBundle`: all parts, from which a Monitor of each setup it was trained
for is made (`bundle.monitor(setup)`), so one training serves every setup of an evaluation.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from monitors.alarms.fusion import (
    SETUPS,
    Fusion,
    check_setup,
)
from monitors.alarms.policy import AlarmPolicy
from monitors.context.classifier import LSTMGestureClassifier, TCNGestureClassifier
from monitors.context.classifier_inputs import FeatureConfig, features
from monitors.context.ensemble import GestureEnsemble
from monitors.context.priors import DEFAULT_PRIOR, PriorModel, fit_prior
from monitors.detect.baseline_cnn import ErrorDetectors, select_features
from monitors.detect.shared_training import fit_gesture_detector, has_gesture_arms
from monitors.detect.targets import TARGET_MODES, training_weights
from monitors.envelope.envelope import Envelope
from monitors.learn.operating_points import (
    THRESHOLD_MODES,
    choose_setup_thresholds,
    fit_setup_policies,
)
from monitors.learn.presets import choose, recordings_kind, resolve
from monitors.learn.recording import Recording, full_recording, iter_progress
from monitors.monitor import Monitor, MonitorConfig, tick_mask
from monitors.trace import Trace, trace
from robots.errors import InputError
from twin.types import gesture_key

SIZES = {  # classifier and detector sizes by name: tests use "tiny", evaluations "full"
    "tiny": {"lstm": (16, 8), "dense": 8, "tcn": (8, 4), "conv": (8, 4), "det_dense": (8, 4)},
    "small": {
        "lstm": (64, 32),
        "dense": 32,
        "tcn": (32, 8),
        "conv": (64, 32),
        "det_dense": (16, 8),
    },
    "full": {
        "lstm": (512, 96),
        "dense": 64,
        "tcn": (64, 10),
        "conv": (256, 128),
        "det_dense": (32, 16),
    },
}


class TrainError(InputError):
    """Training data the monitor cannot learn from."""


@dataclass
class TrainConfig:
    """How to train. The settings a preset sets (monitors/learn/presets.py: size, model rate,
    epochs, classifier members, refit, threshold mode, torch threads, part options) default to
    None, "the preset's": `train` takes the preset `preset` names, else the one for its
    recordings' kind, so `TrainConfig()` trains what `twin train` does on the same data;
    `preset="none"` gives the built-in values (presets.BASE). Other defaults follow the
    method (DSN 2020) where it says, else documented."""

    classifier: str = "tcn"  # "tcn" (ours) or "lstm" (the method's baseline)
    size: str | None = None  # "tiny", "small" or "full" (SIZES)
    model_rate_hz: float | None = None  # after the preset: None = input rate up to 30 Hz, else 20
    window: int | None = None  # library detector window; None: 5 at <= 30 Hz (JIGSAWS), else 10
    detector_groups: str = "CRGV"
    context_epochs: int | None = None
    detector_epochs: int | None = None  # of the library detectors and the non-context baseline
    use_prior: bool = True
    # after the thresholds are chosen on the validation recordings, train the gesture
    # classifier and prior again on training + validation recordings (the deployed ones)
    refit_context: bool | None = None
    context_members: int | None = None  # > 1: an ensemble of classifiers (mean probability)
    prior: str = DEFAULT_PRIOR  # "duration", "markov" or "none" (monitors/context/priors.py)
    detector: str = "shared"  # "shared" (one gesture-conditioned model) or "library" (method)
    # "policy" (an AlarmPolicy per setup on fault-free validation recordings), or the older
    # per-tick thresholds: "f1" per tick, "tpr", or "segment" (F1 over gesture segments)
    threshold_mode: str | None = None
    fa_per_min: float = 0.2  # the policy's false-alarm budget on fault-free recordings
    min_alarm_s: float = 0.1  # the policy's minimum alarm duration
    off_ratio: float = 0.8  # the policy's hysteresis: off level = off_ratio * on level
    # detector targets (monitors/detect/targets.py): "auto" (the shared detector tries "unsafe"
    # and "masked" in its inner folds; the library takes "masked"), or one of TARGET_MODES
    target_mode: str = "auto"
    seed: int = 0
    progress: bool = True
    # constructor options passed through: {"context": {...}, "detectors": {...}, "prior": {...}}
    # (the preset's are added under them)
    extra: dict[str, Any] = field(default_factory=dict)
    threads: int | None = None  # torch threads while training (restored after)
    preset: str | None = None  # a preset name (presets.PRESETS); None: from the recordings


@dataclass
class MonitorBundle:
    """Every trained part of a monitor, and the thresholds per setup."""

    config: MonitorConfig
    envelope: Envelope | None
    classifier: Any
    prior: PriorModel | None
    detectors: ErrorDetectors | None
    non_context: ErrorDetectors | None
    setups: tuple[str, ...] = SETUPS  # the setups it can serve (`train`'s `setups`)
    thresholds: dict[str, dict[str, float]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    backend: str = "torch"  # default inference backend of the monitors' streams
    policies: dict[str, AlarmPolicy] = field(default_factory=dict)  # per setup; else thresholds

    def monitor(self, setup: str | None = None) -> Monitor:
        """A Monitor of one setup sharing these fitted parts (its streams hold the state)."""
        setup = check_setup(setup or self.config.setup)
        if setup not in self.setups:
            raise TrainError(
                f"setup {setup!r}: this model was trained without it (it serves "
                f"{', '.join(self.setups)}); train with --setup {setup} for it"
            )
        cfg = MonitorConfig(**{**self.config.to_dict(), "setup": setup})
        det = self.non_context if setup == "non-context" else self.detectors
        fusion = self.fusion(setup)
        return Monitor(cfg, self.envelope, self.classifier, self.prior, det, fusion, self.backend)

    def fusion(self, setup: str) -> Fusion:
        """The setup's fusion: its alarm policy when it has one, else its thresholds."""
        return Fusion(setup, self.thresholds.get(setup, {}), policy=self.policies.get(setup))

    def trace(self, rec: Recording, setups: Sequence[str] = SETUPS) -> Trace:
        """Every stage the setups need on one recording, computed once (`monitors.trace`)."""
        return trace(
            rec,
            self.config,
            envelope=self.envelope,
            classifier=self.classifier,
            prior=self.prior,
            detectors=self.detectors,
            non_context=self.non_context,
            setups=setups,
        )


def resolve_config(recs: Sequence[Recording], cfg: TrainConfig | None = None) -> TrainConfig:
    """`cfg` (default `TrainConfig()`) with every setting left None taken from its preset: the
    one `cfg.preset` names, else the one for the recordings' kind (their median rate)."""
    cfg = cfg or TrainConfig()
    if not recs:
        raise TrainError("no training recordings")
    try:
        preset = choose(recordings_kind(recs), cfg.preset)
    except InputError as e:
        raise TrainError(str(e)) from None
    return resolve(cfg, preset)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """torch at `n` threads inside the block, its earlier count restored after (None: as it
    is). Float sums on more threads differ in the last bit, so a preset's one thread makes a
    training the same whatever the caller's setting."""
    if n is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def model_rate(input_rate_hz: float, cfg: TrainConfig) -> float:
    """The models' rate for an input rate: the configured one (of a resolved config), else the
    input rate up to 30 Hz (JIGSAWS), else 20 Hz."""
    return float(cfg.model_rate_hz or (input_rate_hz if input_rate_hz <= 30.5 else 20.0))


def _rates(recs: Sequence[Recording], cfg: TrainConfig) -> tuple[float, float, int]:
    rate = float(np.median([r.rate_hz for r in recs]))
    model = model_rate(rate, cfg)
    window = cfg.window or (5 if rate <= 30.5 else 10)
    return rate, float(model), int(window)


def _classifier(cfg: TrainConfig, model_rate: float):
    """The gesture classifier; with `context_members` > 1 an ensemble of that many, seeded
    seed * n + i so that the members of different seeds never coincide."""
    n = cfg.context_members
    if n < 1:
        raise TrainError(f"context_members must be >= 1, got {n}")
    if n == 1:
        return _one_classifier(cfg, cfg.seed)
    return GestureEnsemble([_one_classifier(cfg, cfg.seed * n + i) for i in range(n)])


def _one_classifier(cfg: TrainConfig, seed: int):
    s = SIZES[cfg.size]
    common = {"epochs": cfg.context_epochs, "seed": seed, "progress": cfg.progress}
    extra = cfg.extra.get("context", {})  # further classifier options, e.g. dropout, chunk
    if cfg.classifier == "lstm":
        return LSTMGestureClassifier(
            **{"hidden": s["lstm"], "dense": s["dense"], **common, **extra}
        )
    if cfg.classifier == "tcn":
        channels, layers = s["tcn"]
        return TCNGestureClassifier(**{"channels": channels, "layers": layers, **common, **extra})
    raise TrainError(f"unknown classifier {cfg.classifier!r} (tcn or lstm)")


def _detectors(cfg: TrainConfig, window: int, context: bool) -> ErrorDetectors:
    s = SIZES[cfg.size]
    return ErrorDetectors(
        window=window,
        conv=s["conv"],
        dense=s["det_dense"],
        context=context,
        epochs=cfg.detector_epochs,
        seed=cfg.seed,
        progress=cfg.progress,
        **cfg.extra.get("detectors", {}),  # further detector options, e.g. patience
    )


@dataclass
class Ticked:
    """One recording at the model rate: features and labels at its ticks."""

    x_context: np.ndarray
    x_detect: np.ndarray
    gesture: np.ndarray
    erroneous: np.ndarray
    unsafe: np.ndarray
    arms: dict[str, np.ndarray] = field(default_factory=dict)  # kinematics at the ticks
    name: str = ""


def at_model_ticks(rec: Recording, mcfg: MonitorConfig, fcfg: FeatureConfig) -> Ticked:
    if rec.ticks_only and rec.meta.get("ticks_hz") != mcfg.model_rate_hz:
        rec = full_recording(rec)  # kept at another model rate: read it whole
    tick = tick_mask(rec.t, mcfg.model_rate_hz)
    joints = {a: rec.traj.arms[a].q for a in rec.traj.arms} if rec.traj and fcfg.joints else None
    xc = features(rec.kin, fcfg, joints)[tick]
    xd = select_features(rec.kin, mcfg.detector_groups, mcfg.arms, rec.traj)[tick]
    arms = {a: np.asarray(k)[tick] for a, k in rec.kin.arms.items()}
    return Ticked(xc, xd, rec.gesture[tick], rec.erroneous[tick], rec.unsafe[tick], arms, rec.name)


def train(
    recs: Sequence[Recording],
    val: Sequence[Recording],
    cfg: TrainConfig | None = None,
    setup: str = "hybrid",
    setups: Sequence[str] | None = None,
) -> MonitorBundle:
    """Train every part on `recs`; choose thresholds on `val` (held-out recordings).

    `cfg` (default `TrainConfig()`) is resolved first (`resolve_config`: the preset's value of
    every setting left None) and recorded in `bundle.info["train_config"]`; training runs on
    its torch thread count. `setup` is the model's default setup; `setups` the setups it
    serves (default: every setup but the non-context baseline, whose own detector is trained
    only when `setup` or `setups` names it)."""
    cfg = resolve_config(recs, cfg)
    with torch_threads(cfg.threads):
        return _train(recs, val, cfg, setup, setups)


def _train(
    recs: Sequence[Recording],
    val: Sequence[Recording],
    cfg: TrainConfig,
    setup: str,
    setups: Sequence[str] | None,
) -> MonitorBundle:
    """`train` with a resolved config."""
    served = _served(setup, setups)
    if cfg.target_mode not in TARGET_MODES:
        modes = ", ".join(TARGET_MODES)
        raise TrainError(f"unknown target mode {cfg.target_mode!r} (one of {modes})")
    if cfg.threshold_mode not in ("policy", *THRESHOLD_MODES):
        modes = ", ".join(("policy", *THRESHOLD_MODES))
        raise TrainError(f"unknown threshold mode {cfg.threshold_mode!r} ({modes})")
    if cfg.detector not in ("shared", "library"):
        raise TrainError(f"unknown detector {cfg.detector!r} (shared or library)")
    if not any(r.gesture.any() for r in recs):
        raise TrainError("the training recordings have no gesture labels")
    _check_calibration(cfg)
    timings: dict[str, float] = {}
    rate, model_rate, window = _rates(recs, cfg)
    robots = recs[0].robots
    refit = cfg.refit_context and bool(val)
    known = [*recs, *val] if refit else recs  # the deployed classifier's data
    gestures = sorted({g for r in known for g in _gesture_names(r)}, key=gesture_key)
    fcfg = FeatureConfig(arms=tuple(sorted(recs[0].kin.arms)))
    mcfg = MonitorConfig(
        setup=setup,
        robots=robots,
        arms=fcfg.arms,
        input_rate_hz=rate,
        model_rate_hz=model_rate,
        features=fcfg.to_dict(),
        detector_groups=cfg.detector_groups,
        gestures=tuple(gestures),
        use_prior=cfg.use_prior and cfg.prior != "none",  # one name: prior "none"
    )
    t0 = time.perf_counter()
    ticked = [at_model_ticks(r, mcfg, fcfg) for r in iter_progress(recs, "features", cfg.progress)]
    timings["features_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # a classifier that only routes the validation recordings for the thresholds: one
    # member is enough (the deployed ensemble is fitted after, on all the data)
    first = replace(cfg, context_members=1) if refit else cfg
    classifier, prior = fit_context(ticked, first, model_rate)
    timings["context_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    shared = cfg.detector == "shared" and has_gesture_arms(fcfg.arms)
    baseline = "non-context" in served
    detectors, non_context = _fit_detectors(ticked, cfg, window, not shared, baseline)
    shared_info = {}
    if shared and any(k.erroneous.any() for k in ticked):  # (else nothing to learn from)
        g = [k.gesture for k in ticked]
        detectors, shared_info = fit_gesture_detector(
            [k.arms for k in ticked], g, [k.erroneous for k in ticked],
            [k.name for k in ticked], model_rate, cfg.seed,
            unsafe=[k.unsafe for k in ticked], target_mode=cfg.target_mode,
        )  # fmt: skip
    timings["detectors_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    envelope = _fit_envelope(recs, mcfg, rate)
    timings["envelope_s"] = time.perf_counter() - t0

    bundle = MonitorBundle(mcfg, envelope, classifier, prior, detectors, non_context, served)
    t0 = time.perf_counter()
    if not val:
        msg = "no validation recordings: alarm thresholds chosen on the training data"
        warnings.warn(msg, stacklevel=3)  # (the caller of train())
    if cfg.threshold_mode == "policy":
        bundle.policies = fit_setup_policies(bundle, val or recs, cfg, _erred(ticked, cfg))
    else:
        bundle.thresholds = choose_setup_thresholds(bundle, val or recs, cfg.threshold_mode)
    timings["thresholds_s"] = time.perf_counter() - t0
    if refit:
        # the thresholds were chosen with a classifier that never saw `val`; the deployed
        # one learns from every training recording (the gesture estimate gains most from data)
        t0 = time.perf_counter()
        more = [
            at_model_ticks(r, mcfg, fcfg)
            for r in iter_progress(val, "features (validation)", cfg.progress)
        ]
        bundle.classifier, bundle.prior = fit_context(ticked + more, cfg, model_rate)
        timings["context_refit_s"] = time.perf_counter() - t0
    bundle.info = {
        "n_train": len(recs),
        "n_val": len(val),
        "train_names": [r.name for r in recs] + [r.name for r in val],  # both are "seen"
        "timings": timings,
        "shared_detector": shared_info,
        "train_config": {k: v for k, v in vars(cfg).items() if k != "extra"},
        "preset": cfg.preset,
    }
    return bundle


def _erred(ticked: list[Ticked], cfg: TrainConfig) -> set[str]:
    """The gestures with an error in training, by the detectors' targets (the causal unsafe
    samples, or the method's erroneous ones for target mode "method")."""
    out: set[str] = set()
    for k in ticked:
        y = k.erroneous if cfg.target_mode == "method" else k.unsafe
        out |= {str(g) for g in np.unique(k.gesture[y]) if g}
    return out


def _check_calibration(cfg: TrainConfig) -> None:
    """`temperature=calibrated` is fitted on the classifier's early-stopping trials: refuse
    it, before any training, where the classifier holds none out."""
    if (cfg.extra.get("prior") or {}).get("temperature") != "calibrated":
        return
    held = _one_classifier(cfg, cfg.seed).val_fraction  # (nothing is trained here)
    if cfg.context_members > 1 or float(held) <= 0:
        raise TrainError(
            "--prior-option temperature=calibrated needs the classifier's validation trials, "
            f"and this one holds none out (context members {cfg.context_members}, "
            f"val_fraction {held}): give a number, or --context-members 1 "
            "--context-option val_fraction=0.15"
        )


def fit_context(
    ticked: list[Ticked], cfg: TrainConfig, model_rate: float
) -> tuple[Any, PriorModel | None]:
    """The gesture classifier and its prior, both fitted on `ticked` (recordings without
    gesture labels enter the classifier's input normalisation only). `cfg` gives every
    setting it uses (a resolved config, `resolve_config`, or one that names them)."""
    x, g = [k.x_context for k in ticked], [k.gesture for k in ticked]
    classifier = _classifier(cfg, model_rate)
    classifier.fit(x, g)
    prior = fit_prior(  # the prior learns from the transcriptions only
        cfg.prior, g, model_rate, classifier.classes_, cfg.extra.get("prior"), classifier, x
    )
    return classifier, prior


def _gesture_names(rec: Recording) -> list[str]:
    if rec.ticks_only:  # every gesture of the whole recording, not only those at ticks
        return list(rec.label_sizes())
    return [str(g) for g in np.unique(rec.gesture) if g]


def _served(setup: str, setups: Sequence[str] | None) -> tuple[str, ...]:
    """The setups a training serves: `setups` (default all but the non-context baseline),
    the default `setup` always among them."""
    chosen = [s for s in SETUPS if s != "non-context"] if setups is None else list(setups)
    chosen = [check_setup(s) for s in chosen]
    return tuple(s for s in SETUPS if s in chosen or s == check_setup(setup))


def _fit_detectors(
    ticked: list[Ticked], cfg: TrainConfig, window: int, library: bool, baseline: bool
) -> tuple[ErrorDetectors | None, ErrorDetectors | None]:
    """The method's per-gesture CNN library (`library`) and its non-context baseline
    (`baseline`), each None when not asked for or with no erroneous example to learn from."""
    if not any(k.erroneous.any() for k in ticked) or not (library or baseline):
        return None, None  # no erroneous examples: learned detectors would always say safe
    X = [k.x_detect for k in ticked]
    mode = "masked" if cfg.target_mode == "auto" else cfg.target_mode
    tw = [training_weights(k.erroneous, k.unsafe, mode) for k in ticked]
    y, w = [a for a, _ in tw], [b for _, b in tw]
    g = [k.gesture for k in ticked]
    det = _detectors(cfg, window, context=True).fit(X, y, g, sample_weight=w) if library else None
    nc = _detectors(cfg, window, context=False).fit(X, y, g, sample_weight=w) if baseline else None
    return det, nc


def _fit_envelope(recs: Sequence[Recording], mcfg: MonitorConfig, rate: float) -> Envelope:
    robots = mcfg.robots or {a: "dvrk_psm" for a in mcfg.arms}  # JIGSAWS: PSM arms
    env = Envelope(robots, rate)
    clean = [full_recording(r) for r in recs if not r.faulty]
    clean = clean or [full_recording(r) for r in recs]
    env.fit(
        [r.kin for r in clean],
        gestures=[r.gesture for r in clean],
        exclude=[r.erroneous for r in clean],
    )
    return env
