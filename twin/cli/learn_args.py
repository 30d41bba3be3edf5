"""The flags of `twin train` and `twin evaluate` (data, training, alarms) and how they become
a `TrainConfig`; small argparse types for them.

`--help` shows only flags that change what the default pipeline does (tests/test_cli_surface.py
checks each); the research knobs are advanced options (`add_advanced_args`: accepted, hidden,
listed by `--help-all`)."""

from __future__ import annotations

import argparse
import functools
import json

import numpy as np

from monitors.alarms.fusion import SETUPS
from monitors.context.priors import DEFAULT_PRIOR, PRIORS
from monitors.detect.targets import TARGET_MODES
from monitors.learn.train import TrainConfig
from robots.errors import InputError
from twin.cli.args import add_advanced, add_labels, add_quiet, add_threads, positive_int
from twin.cli.presets import add_preset, preset_help


def add_data_args(p: argparse.ArgumentParser) -> None:
    """DATA and the visible data flags of `twin train` / `twin evaluate` (--decimate and
    --threads are advanced: `add_advanced_args`)."""
    p.add_argument(
        "data", metavar="DATA", help="a folder of MCAP logs, a campaign or a JIGSAWS task folder"
    )
    p.add_argument(
        "--split",
        choices=("loso", "louo", "kfold"),
        default="kfold",
        help="how recordings are grouped: leave one supertrial out, leave one user out, or "
        "k-fold by demonstration (evaluate: the folds; train: the part held out for the "
        "alarm levels)",
    )
    add_labels(
        p, "JIGSAWS error labels: consensus [PATH] or dsn2020 PATH (JIGSAWS task folders only)"
    )
    add_quiet(p)
    add_preset(p)


def add_train_args(p: argparse.ArgumentParser) -> None:
    """The visible training flags: each changes what the default pipeline trains."""
    p.add_argument("--classifier", choices=("tcn", "lstm"), default="tcn",
                   help="gesture classifier: tcn (ours) or lstm (the method's)")  # fmt: skip
    p.add_argument(
        "--prior",
        choices=PRIORS,
        default=DEFAULT_PRIOR,
        help=f"gesture prior: duration (explicit-duration filter), markov, or none "
        f"(default {DEFAULT_PRIOR}; docs/context_prior.md)",
    )
    p.add_argument(
        "--refit-context",
        action=argparse.BooleanOptionalAction,
        help="after the alarm thresholds are chosen, train the gesture classifier and prior "
        f"again on the training and validation recordings {preset_help('on')}",
    )
    p.add_argument(
        "--fa-per-min",
        type=positive_float,
        help="false alarms per minute the alarm policy may raise on fault-free recordings "
        "(default 0.2; the raven-1khz preset's alarms; jigsaws-30hz keeps per-tick F1 "
        "thresholds and refuses it)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of training (weights, augmentation, draws)"
    )


def add_advanced_args(p: argparse.ArgumentParser) -> None:
    """The research knobs: accepted, hidden from --help, listed by --help-all. Several act
    only off the default path (the library detectors, the non-context baseline), as their
    help says."""
    lib = "of the library detectors (--detector library) and the non-context baseline"
    a = functools.partial(add_advanced, p)
    a("--decimate", type=positive_int, help=f"keep every k-th input sample {preset_help(1)}")
    add_threads(p, advanced=True, shown="the preset's, 1; with --preset none torch's")
    a(
        "--size",
        choices=("tiny", "small", "full"),
        help="size of the learned models: the gesture classifier, and the detectors "
        f"{lib}; a size other than the preset's leaves out the preset's classifier channels "
        f"and layers {preset_help('full')}",
    )
    a(
        "--model-rate",
        type=float,
        help=f"model rate in Hz {preset_help('30 Hz data as is, else 20')}",
    )
    a(
        "--context-members",
        type=positive_int,
        help="gesture classifiers averaged (an ensemble; seeds seed*n..seed*n+n-1) "
        f"{preset_help(1)}",
    )
    a("--context-epochs", type=positive_int, help=f"gesture classifier epochs {preset_help(60)}")
    a(
        "--detector",
        choices=("shared", "library"),
        default="shared",
        help="error detector: shared (one gesture-conditioned model) or library (the "
        "method's per-gesture CNNs)",
    )
    a("--window", type=int, help=f"window in model ticks {lib} (default 5 at <= 30 Hz, else 10)")
    a("--groups", default="CRGV", help=f"feature groups {lib}: from C, R, G, V, J")
    a("--detector-epochs", type=positive_int, help=f"epochs {lib} {preset_help(15)}")
    a(
        "--target-mode",
        choices=TARGET_MODES,
        default="auto",
        help="detector training targets: auto (the shared detector chooses unsafe or masked "
        "in its inner folds; the library takes masked), the causal unsafe label, erroneous "
        "with fault-free prefixes masked, or the method's labels",
    )
    a(
        "--threshold-mode",
        choices=("policy", "f1", "segment", "tpr"),
        help="alarms: a false-alarm-budgeted policy per setup on fault-free validation "
        "recordings (docs/alarms.md), or the older per-tick thresholds: max F1 per tick, over "
        f"gesture segments, or a TPR {preset_help('policy')}",
    )
    a(
        "--min-alarm-s",
        type=nonneg_float,
        default=0.1,
        help="policy: seconds the alarm condition must hold before it is raised",
    )
    a(
        "--off-ratio",
        type=ratio,
        default=0.8,
        help="policy hysteresis: the alarm clears below off-ratio x its level",
    )
    for part, example, which in (
        ("context", "dropout=0.5", "gesture classifier option"),
        ("detector", "patience=3", f"option {lib}"),
        ("prior", "freq_power=0.5", "gesture prior option"),
    ):
        a(
            f"--{part}-option",
            action="append",
            metavar="KEY=VALUE",
            help=f"{which} (repeatable), e.g. {example}, over the preset's (default: none)",
        )


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig of what the flags gave: a setting left out stays None, "the preset's",
    which `monitors.learn.train.train` resolves from the data (or --preset)."""
    return TrainConfig(
        classifier=args.classifier,
        size=args.size,
        model_rate_hz=args.model_rate,
        window=args.window,
        detector_groups=args.groups,
        context_epochs=args.context_epochs,
        context_members=args.context_members,
        detector_epochs=args.detector_epochs,
        use_prior=args.prior != "none",
        refit_context=args.refit_context,
        prior=args.prior,
        detector=args.detector,
        threshold_mode=args.threshold_mode,
        fa_per_min=0.2 if args.fa_per_min is None else args.fa_per_min,
        min_alarm_s=args.min_alarm_s,
        off_ratio=args.off_ratio,
        target_mode=args.target_mode,
        seed=args.seed,
        progress=True,
        extra={
            "context": parse_options(args.context_option, "--context-option"),
            "detectors": parse_options(args.detector_option, "--detector-option"),
            "prior": parse_options(args.prior_option, "--prior-option"),
        },
        threads=args.threads,
        preset=getattr(args, "preset_used", None) or args.preset,  # the one it printed
    )


def check_budget(args: argparse.Namespace, resolved: TrainConfig) -> None:
    """--fa-per-min budgets the alarm policy: refused where the preset's alarms use per-tick
    thresholds instead (JIGSAWS has no fault-free trials to budget on), not ignored."""
    if args.fa_per_min is not None and resolved.threshold_mode != "policy":
        raise InputError(
            f"--fa-per-min: the {resolved.preset} preset's alarms use per-tick "
            f"{resolved.threshold_mode} thresholds, not a false-alarm budget "
            "(--threshold-mode policy, an advanced option, budgets them)"
        )


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def ratio(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    v = _float(text)
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return v


def parse_options(items: list[str] | None, flag: str) -> dict:
    """KEY=VALUE items -> {key: JSON value, or the text when it is not JSON}."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InputError(f"{flag} takes KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def parse_setups(text: str) -> tuple[str, ...]:
    if text == "all":
        return SETUPS
    chosen = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in chosen if s not in SETUPS]
    if bad or not chosen:
        raise InputError(f"--setups: unknown {bad or text!r} (all, or some of {', '.join(SETUPS)})")
    return chosen


def parse_seeds(args: argparse.Namespace) -> list[int]:
    if not args.seeds:
        return [args.seed]
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise InputError(
            f"--seeds takes integers separated by commas, got {args.seeds!r}"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds needs distinct integers, got {args.seeds!r}")
    return seeds


# ---------------------------------------------------------------- train
