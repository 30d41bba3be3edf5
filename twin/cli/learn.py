"""`twin train` (a model folder from data) and `twin evaluate` (the evaluation protocol:
train per fold, or a fixed model folder, then every setup on held-out data)."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from monitors.evaluation import evaluate as E
from monitors.evaluation.evaluate_tasks import run_protocols
from monitors.learn.model_folder import fingerprint, save_bundle
from monitors.learn.presets import resolve
from monitors.learn.recording import Recording
from monitors.learn.splits import validation_split
from monitors.learn.train import TrainConfig, model_rate, resolve_config, train
from robots.errors import InputError
from twin.cli.args import (
    add_command,
    add_json,
    labels_arg,
    positive_int,
    write_json,
)
from twin.cli.cluster import add_cluster_arg, cluster_from_args
from twin.cli.fallback import add_fallback, load_model, model_protocol
from twin.cli.learn_args import (
    add_advanced_args,
    add_data_args,
    add_train_args,
    check_budget,
    parse_seeds,
    parse_setups,
    train_config,
)
from twin.cli.learn_report import evaluate_plots, print_evaluate_summary, print_train_summary
from twin.cli.presets import apply_preset


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "train", cmd_train)
    add_data_args(p)
    add_train_args(p)
    p.add_argument("--out", required=True, metavar="MODELS", help="model folder to write")
    p.add_argument("--setup", default="hybrid", choices=E.SETUPS, help="default setup of the model")
    p.add_argument("--onnx", action="store_true", help="also export ONNX models")
    add_json(p, "the training summary")
    add_advanced_args(p)
    p = add_command(sub, "evaluate", cmd_evaluate)
    add_data_args(p)
    add_train_args(p)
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
    add_advanced_args(p)


def cmd_train(args: argparse.Namespace) -> int:
    """Train a monitor (every part) on a data folder and write a model folder."""
    t0 = time.perf_counter()
    apply_preset(args, keep_rate=True)  # the model must fit logs at their own rate
    cfg = train_config(args)  # what the flags gave; train() resolves the rest from the data
    recs = _load(args)
    fit, val = validation_split(recs, args.split)
    resolved = resolve_config(fit, cfg)  # what train() will resolve
    check_budget(args, resolved)
    refits = resolved.refit_context and bool(val)  # as train() decides
    refit = " (then the gesture classifier on all)" if refits else ""
    print(
        f"training on {len(fit)} recordings, {len(val)} held out for thresholds "
        f"({args.split}){refit}"
    )
    bundle = train(fit, val, cfg, setup=args.setup)
    bundle.info["data"] = fingerprint(recs)
    bundle.info["split"] = args.split
    path = save_bundle(bundle, args.out, onnx=args.onnx)
    print_train_summary(bundle, path, time.perf_counter() - t0)
    write_json(args.json, {"model": str(path), **bundle.info})
    return 0


def _load(args: argparse.Namespace) -> list[Recording]:
    """The recordings of DATA for `twin train` (InputError when there are none)."""
    kind, path = labels_arg(args.labels)
    _check_labels(args.data, kind)
    recs = E.load_recordings(args.data, kind, path, args.decimate, True)
    if not recs:
        raise InputError(f"{args.data}: no recordings")
    return recs


def _check_labels(data: str, kind: str | None) -> None:
    """--labels reads a JIGSAWS task folder's error labels; MCAP logs carry their own, so
    there it would change nothing: refused rather than ignored."""
    if kind is not None and not (Path(data) / "kinematics").is_dir():
        raise InputError(
            f"--labels {kind}: only for a JIGSAWS task folder (one with kinematics/); "
            f"the logs in {data} carry their own error labels"
        )


# ---------------------------------------------------------------- evaluate


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Train per fold and evaluate every setup on the held-out folds (or evaluate fixed
    models); write report.md, PNG plots and results.json."""
    t0 = time.perf_counter()
    setups = parse_setups(args.setups)
    seeds = parse_seeds(args)
    if args.folds < 2:
        raise InputError(f"--folds must be >= 2, got {args.folds}")
    preset = apply_preset(args)
    cfg = train_config(args)  # what the flags gave: each fold's train() resolves the rest
    resolved = resolve(cfg, preset)  # what that resolves to (the protocol records it)
    check_budget(args, resolved)
    kind, path = labels_arg(args.labels)
    _check_labels(args.data, kind)
    if args.cluster is not None and args.test:
        raise InputError("--test with --cluster: separate test sets are scored locally only")
    ticks = None if args.models else _ticks_hz(args, resolved)
    per_seed, evals = {}, {}
    with cluster_from_args(args) as cluster:  # reading the logs, then the fold trainings
        recs = E.load_recordings(args.data, kind, path, args.decimate, True, ticks, cluster)
        if not recs:
            raise InputError(f"{args.data}: no recordings")
        tests = {
            Path(d).name: E.load_recordings(d, kind, path, args.decimate, True, ticks)
            for d in args.test or []
        }
        bundle = load_model(args, recs) if args.models else None
        setups = parse_setups(args.setups)  # (a fallback to the envelope narrows them)
        if bundle is None and cluster is not None:  # every fold of every seed: one task map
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
    protocol = _protocol(args, resolved, recs, seeds, evals, per_seed, kind)
    protocol["faulty_runs_held_at_hz"] = ticks  # monitors.learn.recording.at_ticks (None: whole)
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


def _ticks_hz(args: argparse.Namespace, cfg: TrainConfig) -> float | None:
    """The model rate at which the faulty runs of high-rate joint logs are kept in memory
    (`monitors.learn.recording.at_ticks`), None when that saves nothing (e.g. JIGSAWS at 30 Hz)."""
    data = getattr(args, "data_kind", None)
    if data is None or not data.joints:
        return None
    rate = data.rate_hz / args.decimate
    ticks = model_rate(rate, cfg)
    return ticks if ticks < rate / 2 else None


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
