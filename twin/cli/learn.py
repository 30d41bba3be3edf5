"""`twin train` (a model folder from data) and `twin evaluate` (the evaluation protocol:
train per fold, or a fixed model folder, then every setup on held-out data)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from monitors import evaluate as E
from monitors.evaluate_tasks import run_protocols
from monitors.model_io import fingerprint, save_bundle
from monitors.priors import DEFAULT_PRIOR, PRIORS
from monitors.splits import validation_split
from monitors.targets import MODES
from monitors.train import TrainConfig, train
from robots.errors import InputError
from twin.cli.args import (
    add_command,
    add_json,
    add_labels,
    add_quiet,
    add_threads,
    labels_arg,
    positive_int,
    write_json,
)
from twin.cli.cluster import add_cluster_arg, cluster_from_args
from twin.cli.fallback import add_fallback, load_model, model_protocol
from twin.cli.learn_report import evaluate_plots, print_evaluate_summary, print_train_summary
from twin.cli.presets import add_preset, apply_preset, preset_help


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "train", cmd_train)
    _add_data_args(p)
    _add_train_args(p)
    p.add_argument("--out", required=True, metavar="MODELS", help="model folder to write")
    p.add_argument("--setup", default="hybrid", choices=E.SETUPS, help="default setup of the model")
    p.add_argument("--onnx", action="store_true", help="also export ONNX models")
    add_json(p, "the training summary")
    p = add_command(sub, "evaluate", cmd_evaluate)
    _add_data_args(p)
    _add_train_args(p)
    p.add_argument("--setups", default="all", help="all, or a comma list of setups")
    p.add_argument("--out", required=True, metavar="REPORT_DIR", help="report folder to write")
    add_json(p, "results.json (also written to REPORT_DIR)")
    p.add_argument("--models", metavar="M", help="evaluate this model folder on all of DATA")
    add_fallback(p)
    p.add_argument("--seeds", help="comma list of seeds (mean ± std) (default: --seed)")
    p.add_argument("--folds", type=int, default=5, help="k of the kfold split")
    p.add_argument(
        "--max-folds", type=positive_int, help="evaluate only the first N folds (default: all)"
    )
    add_cluster_arg(p)  # fold x seed trainings as Dask tasks
    p.add_argument(
        "--test",
        action="append",
        metavar="DIR",
        help="a separate test set (repeatable; e.g. the generalisation campaign, "
        "fault-free demos): scored by the first fold's model, reported on its own",
    )


def _add_data_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data", metavar="DATA", help="a folder of MCAP logs, a campaign or a JIGSAWS task folder"
    )
    p.add_argument(
        "--split",
        choices=("loso", "louo", "kfold"),
        default="kfold",
        help="folds: leave one supertrial out, leave one user out, or k-fold by demonstration",
    )
    add_labels(p, "JIGSAWS error labels: consensus [PATH] or dsn2020 PATH")
    add_quiet(p)
    add_threads(p)
    add_preset(p)
    p.add_argument("--decimate", type=positive_int,
                   help=f"keep every k-th input sample {preset_help(1)}")  # fmt: skip


def _add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--classifier", choices=("tcn", "lstm"), default="tcn",
                   help="gesture classifier: tcn (ours) or lstm (the method's)")  # fmt: skip
    p.add_argument("--size", choices=("tiny", "small", "full"),
                   help=f"size of the learned models {preset_help('full')}")  # fmt: skip
    p.add_argument("--model-rate", type=float,
                   help=f"model rate in Hz {preset_help('30 Hz data as is, else 20')}")  # fmt: skip
    p.add_argument("--window", type=int, help="detector window in model ticks (default 5 / 10)")
    p.add_argument("--groups", default="CRGV", help="detector feature groups from C, R, G, V, J")
    p.add_argument("--context-epochs", type=positive_int,
                   help=f"gesture classifier epochs {preset_help(60)}")  # fmt: skip
    p.add_argument("--detector-epochs", type=positive_int,
                   help=f"error detector epochs {preset_help(15)}")  # fmt: skip
    p.add_argument(
        "--prior",
        choices=PRIORS,
        default=DEFAULT_PRIOR,
        help=f"gesture prior: duration (explicit-duration filter), markov, or none "
        f"(default {DEFAULT_PRIOR}; docs/context_prior.md)",
    )
    p.add_argument("--no-prior", action="store_true", help="the same as --prior none")
    p.add_argument("--detector", choices=("shared", "library"), default="shared",
                   help="error detector: shared (one gesture-conditioned model, default) or "
                   "library (the method's per-gesture CNNs)")  # fmt: skip
    p.add_argument(
        "--threshold-mode",
        choices=("policy", "f1", "segment", "tpr"),
        help="alarms: a false-alarm-budgeted policy per setup on fault-free validation "
        "recordings (docs/alarms.md), or the older per-tick thresholds: max F1 per tick, over "
        f"gesture segments, or a TPR {preset_help('policy')}",
    )
    p.add_argument(
        "--fa-per-min",
        type=positive_float,
        default=0.2,
        help="policy: false alarms per minute allowed on fault-free recordings",
    )
    p.add_argument(
        "--min-alarm-s",
        type=nonneg_float,
        default=0.1,
        help="policy: seconds the alarm condition must hold before it is raised",
    )
    p.add_argument(
        "--off-ratio",
        type=ratio,
        default=0.8,
        help="policy hysteresis: the alarm clears below off-ratio x its level",
    )
    p.add_argument(
        "--target-mode",
        choices=MODES,
        default="masked",
        help="detector targets: erroneous with fault-free prefixes masked (default), "
        "the causal unsafe label, or the method's labels",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of training and splits")
    for part, example in (
        ("context", "dropout=0.5"),
        ("detector", "patience=3"),
        ("prior", "freq_power=0.5"),
    ):
        p.add_argument(
            f"--{part}-option",
            action="append",
            metavar="KEY=VALUE",
            help=f"{part} model option (repeatable), e.g. {example} (default: none)",
        )


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The TrainConfig the flags describe (constructor options included)."""
    return TrainConfig(
        classifier=args.classifier,
        size=args.size,
        model_rate_hz=args.model_rate,
        window=args.window,
        detector_groups=args.groups,
        context_epochs=args.context_epochs,
        detector_epochs=args.detector_epochs,
        use_prior=not args.no_prior and args.prior != "none",
        prior="none" if args.no_prior else args.prior,
        detector=args.detector,
        threshold_mode=args.threshold_mode,
        fa_per_min=args.fa_per_min,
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
        return E.SETUPS
    chosen = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in chosen if s not in E.SETUPS]
    if bad or not chosen:
        raise InputError(
            f"--setups: unknown {bad or text!r} (all, or some of {', '.join(E.SETUPS)})"
        )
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


def cmd_train(args: argparse.Namespace) -> int:
    """Train a monitor (every part) on a data folder and write a model folder."""
    t0 = time.perf_counter()
    apply_preset(args, keep_rate=True)  # the model must fit logs at their own rate
    cfg = train_config(args)
    kind, path = labels_arg(args.labels)
    recs = E.load_recordings(args.data, kind, path, args.decimate, True)
    if not recs:
        raise InputError(f"{args.data}: no recordings")
    fit, val = validation_split(recs, args.split)
    print(f"training on {len(fit)} recordings, {len(val)} held out for thresholds ({args.split})")
    bundle = train(fit, val, cfg, setup=args.setup)
    bundle.info["data"] = fingerprint(recs)
    bundle.info["split"] = args.split
    bundle.info["preset"] = args.preset_used
    path = save_bundle(bundle, args.out, onnx=args.onnx)
    print_train_summary(bundle, path, time.perf_counter() - t0)
    write_json(args.json, {"model": str(path), **bundle.info})
    return 0


# ---------------------------------------------------------------- evaluate


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Train per fold and evaluate every setup on the held-out folds (or evaluate fixed
    models); write report.md, PNG plots and results.json."""
    t0 = time.perf_counter()
    setups = parse_setups(args.setups)
    seeds = parse_seeds(args)
    if args.folds < 2:
        raise InputError(f"--folds must be >= 2, got {args.folds}")
    apply_preset(args)
    cfg = train_config(args)
    kind, path = labels_arg(args.labels)
    recs = E.load_recordings(args.data, kind, path, args.decimate, True)
    if not recs:
        raise InputError(f"{args.data}: no recordings")
    tests = {
        Path(d).name: E.load_recordings(d, kind, path, args.decimate, True) for d in args.test or []
    }
    per_seed, evals = {}, {}
    bundle = load_model(args, recs) if args.models else None
    setups = parse_setups(args.setups)  # (a fallback to the envelope narrows them)
    if args.cluster is not None and tests:
        raise InputError("--test with --cluster: separate test sets are scored locally only")
    if bundle is None and args.cluster is not None:  # every fold of every seed: one task map
        with cluster_from_args(args) as cluster:
            evals = run_protocols(recs, args.split, cfg, seeds, setups, args.folds,
                                  args.max_folds, True, cluster)  # fmt: skip
    for i, seed in enumerate(seeds, start=1):
        if len(seeds) > 1:  # the fold lines below count folds; this counts seeds
            print(f"seed {seed}: {i}/{len(seeds)} seeds", file=sys.stderr, flush=True)
        if bundle is not None:
            ev = E.evaluate_bundle(bundle, recs, setups, True)
            print(f"--models {args.models}: {ev.model['left_out_reason']}", flush=True)
            E.evaluate_tests(bundle, tests, ev, True)
        elif seed in evals:
            ev = evals[seed]
        else:
            ev = E.run_protocol(
                recs, args.split, replace(cfg, seed=seed), setups, args.folds, args.max_folds, True,
                tests=tests,
            )  # fmt: skip
        evals[seed], per_seed[seed] = ev, E.summarize(ev)
    protocol = _protocol(args, cfg, recs, seeds, evals, per_seed, kind)
    if bundle is not None:  # how the model was trained, not this command's training flags
        protocol |= model_protocol(bundle, evals[seeds[0]].model)
    results = E.aggregate(per_seed, protocol)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plots = evaluate_plots(out, evals[seeds[0]], recs, seeds[0])
    protocol["elapsed_s"] = time.perf_counter() - t0
    (out / "report.md").write_text(E.report_markdown(results, plots))
    write_json(str(out / "results.json"), results)
    write_json(args.json, results)
    print_evaluate_summary(results, out)
    return 0


def _protocol(args, cfg, recs, seeds, evals, per_seed, kind) -> dict:
    """What results.json records about how the evaluation was made."""
    first = evals[seeds[0]]
    train_s = [f.train_s for ev in evals.values() for f in ev.folds]
    return {
        "data": str(args.data),
        "command": "twin evaluate " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
        "split": "model" if args.models else args.split,
        "models": args.models,
        "labels": kind or "",
        "n_folds": len(first.folds),
        "k": args.folds,
        "seeds": seeds,
        "n_recordings": len(recs),
        "n_test_recordings": per_seed[seeds[0]]["n_test_recordings"],
        "n_test_samples": per_seed[seeds[0]]["n_test_samples"],
        "input_rate_hz": float(np.median([r.rate_hz for r in recs])),
        "decimate": args.decimate,
        "preset": args.preset_used,
        "train_config": {k: v for k, v in vars(cfg).items() if k != "progress"},
        "train_s_mean": float(np.mean(train_s)) if train_s else None,
        "train_s_max": float(np.max(train_s)) if train_s else None,
        "folds_test": {f.name: f.test for f in first.folds},
        "folds_train": {f.name: f.train + f.val for f in first.folds},
    }
