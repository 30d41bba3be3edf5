"""The `twin` command line: the one place that wires robots, twin, scenarios, monitors and viz.

Each subcommand is a `cmd_<name>(args) -> int` function registered in `build_parser`.
Errors a user can cause (bad file, bad flag, missing model) raise `UserError` or one of the
known input errors and end with one clear message on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable

import numpy as np


class UserError(Exception):
    """An error the user can fix (bad file, bad flag, missing model): exit code 2."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input, not a bug (imported lazily: keeps --help fast)."""
    from robots import RobotError
    from twin.types import TwinInputError

    known: list[type[BaseException]] = [UserError, RobotError, TwinInputError, FileNotFoundError]
    for module, name in (
        ("twin.logs", "LogError"),
        ("twin.jigsaws", "JigsawsError"),
        ("twin.reconstruct", "ReconstructionError"),
        ("scenarios.schema", "ScenarioError"),
        ("monitors.model_io", "ModelError"),
        ("monitors.data", "DataError"),
        ("monitors.train", "TrainError"),
        ("monitors.envelope", "EnvelopeError"),
        ("monitors.detectors", "DetectorError"),
        ("monitors.context", "ContextError"),
        ("monitors.features", "FeatureError"),
    ):
        try:
            known.append(getattr(__import__(module, fromlist=[name]), name))
        except (ImportError, AttributeError):
            pass
    return tuple(known)


# ---------------------------------------------------------------- robots, fk


def cmd_robots(args: argparse.Namespace) -> int:
    """List the built-in arm models with their joints and limits."""
    import robots

    for name in robots.builtin_names():
        r = robots.load(name)
        jaw = f"[{r.jaw_lower:.4f}, {r.jaw_upper:.4f}] rad"
        print(f"{name}: {r.nq} dof + jaw {jaw}, tool frame {r.tool_frame}")
        for j, lo, hi in zip(r.joint_names, r.lower, r.upper, strict=True):
            print(f"  {j:<20s} [{lo: .6f}, {hi: .6f}]")
    print("example:<name> loads any arm shipped by example-robot-data, e.g. example:panda")
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    """Print the tool pose (4x4, base frame) for joint values q."""
    import robots

    robot = robots.load(args.robot)
    if len(args.q) != robot.nq:
        raise UserError(
            f"{args.robot} has {robot.nq} joints {robot.joint_names}, got {len(args.q)} values"
        )
    q = np.array(args.q, dtype=float)
    if not np.isfinite(q).all():
        raise UserError("joint values must be finite")
    if not robot.within_limits(q):
        print("warning: q is outside the joint limits", file=sys.stderr)
    T = robot.tool_pose(q, args.jaw)
    np.set_printoptions(precision=6, suppress=True)
    print(f"{robot.tool_frame} in {args.robot} base frame (m):")
    print(T)
    return 0


# ---------------------------------------------------------------- demo

# What the method reports for its simulated Raven II Block Transfer (DSN 2020, Table VII/VIII).
PAPER_BLOCK_TRANSFER = {"learned": (0.88, 0.86, -1693.0), "non-context": (0.73, 0.74, None)}


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: simulate, inject faults, train, evaluate, replay with the view."""
    import time
    from importlib.resources import files
    from pathlib import Path

    t0 = time.perf_counter()
    out = Path(args.out)
    campaign_file = str(files("scenarios") / "library" / "demo_campaign.yaml")
    _demo_step(1, "simulate 6 Block Transfer demos (2 subjects, Raven II, 1 kHz) + 24 faulty runs")
    rc = main(["campaign", campaign_file, "--out", str(out / "campaign"), "--workers", "2"])
    if rc:
        return rc
    _demo_step(2, "train the hybrid monitor on 4 demos' runs (2 demos held out)")
    bundle, test = _demo_train(out, args.quick)
    _demo_step(3, "evaluate every setup on the held-out demos")
    _demo_evaluate(bundle, test, out)
    _demo_step(4, "replay one held-out faulty run through Monitor.step")
    log = _demo_pick_log(test)
    replay = ["replay", log, "--models", str(out / "models"), "--out", str(out / "replay.mcap")]
    replay += ["--json", str(out / "replay.json")]
    if args.no_view:
        replay += ["--fast", "--quiet"]
    else:
        linger = None if sys.stdin.isatty() else 0.0  # interactive: keep the view up
        replay += ["--view", "--port", str(args.port)]
        replay += [] if linger is None else ["--linger", str(linger)]
    rc = main(replay)
    print(f"\ndemo done in {time.perf_counter() - t0:.0f} s; everything is under {out.resolve()}")
    return rc


def _demo_step(k: int, what: str) -> None:
    print(f"\n== {k}/4 {what}", flush=True)


def _demo_train(out, quick: bool):
    from monitors.data import load_folder
    from monitors.model_io import fingerprint, save_bundle
    from monitors.splits import folds, validation_split
    from monitors.train import TrainConfig, train

    recs = load_folder(out / "campaign", progress=True)
    _, train_part, test = next(folds(recs, "kfold", k=3))
    fit, val = validation_split(train_part, "kfold")
    cfg = TrainConfig(
        size="tiny" if quick else "small",
        context_epochs=4 if quick else 12,
        detector_epochs=3 if quick else 10,
    )
    bundle = train(fit, val, cfg)
    bundle.info["data"] = fingerprint(train_part)
    save_bundle(bundle, out / "models")
    timings = ", ".join(
        f"{k.removesuffix('_s')} {v:.0f} s" for k, v in bundle.info["timings"].items()
    )
    print(f"trained {bundle.monitor().describe()}\n  ({timings}); model in {out / 'models'}")
    return bundle, test


def _demo_evaluate(bundle, test, out) -> None:
    import json

    from monitors.evaluate import evaluate_bundle, summarize

    res = summarize(evaluate_bundle(bundle, test))
    (out / "results.json").write_text(json.dumps(res, indent=1, default=float) + "\n")
    head = f"{'setup':<20s} {'F1':>5s} {'AUC':>5s} {'reaction ms':>11s} {'early %':>7s}"
    print(f"{head}  paper (F1, AUC, ms)")
    for setup in ("non-context", "learned", "perfect-boundaries", "envelope", "hybrid"):
        r = res["setups"][setup]
        paper = PAPER_BLOCK_TRANSFER.get(setup)
        ref = (
            "" if paper is None else "  " + ", ".join("-" if v is None else f"{v:g}" for v in paper)
        )
        print(
            f"{setup:<20s} {r['f1']:5.2f} {r['auc']:5.2f} {r['reaction_ms_mean']:11.0f} "
            f"{r['early_pct']:7.0f}{ref}"
        )
    print(f"gesture accuracy {res['gesture']['accuracy']:.1%} (paper: 95.16% on its simulator)")
    print(f"(per-sample metrics on {len(test)} held-out recordings; full tables: twin evaluate)")


def _demo_pick_log(test) -> str:
    """A held-out run whose fault caused an error (the most interesting one to watch)."""
    faulty = [r for r in test if r.faulty and r.erroneous.any()] or [r for r in test if r.faulty]
    rec = (faulty or list(test))[0]
    return rec.path


# ---------------------------------------------------------------- import-jigsaws


def cmd_import_jigsaws(args: argparse.Namespace) -> int:
    """JIGSAWS task folder -> one kinematics-level MCAP log per trial + index.json."""
    import json
    import time
    import warnings
    from pathlib import Path

    from tqdm import tqdm

    from twin.jigsaws import JigsawsTask, index_entry, write_log

    if args.labels and len(args.labels) > 2:
        raise UserError(f"--labels takes KIND [PATH], got {len(args.labels)} values")
    kind, path = (args.labels + [None])[:2] if args.labels else (None, None)
    t0 = time.perf_counter()
    out = Path(args.out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        task = JigsawsTask(args.task_dir, kind, path)
        out.mkdir(parents=True, exist_ok=True)
        entries = []
        for trial in tqdm(task, total=len(task), unit="trial", desc=task.task):
            joints, figures = _reconstruct(trial) if args.reconstruct_joints else (None, None)
            write_log(trial, out / f"{trial.name}.mcap", joints)
            entries.append(index_entry(trial, f"{trial.name}.mcap"))
            if figures:
                entries[-1]["reconstruction"] = figures
    notes = [str(w.message) for w in caught]
    totals = {
        "trials": len(entries),
        "transcribed": sum(e["transcribed"] for e in entries),
        "frames": sum(e["n_frames"] for e in entries),
        "gesture_segments": sum(sum(e["gestures"].values()) for e in entries),
        "labelled_segments": sum(e["labelled_segments"] for e in entries),
        "erroneous_segments": sum(e["erroneous_segments"] for e in entries),
    }
    index = {
        "task": task.task,
        "source": str(task.dir),
        "labels": kind,
        "labels_path": str(task.labels_path) if task.labels_path else None,
        "rate_hz": 30.0,
        "trials": entries,
        "totals": totals,
        "warnings": notes,
    }
    (out / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    _print_import_summary(index, out, time.perf_counter() - t0)
    return 0


def _reconstruct(trial) -> tuple:
    """A trial's joint streams (twin.reconstruct) and their per-arm figures for index.json."""
    from twin.jigsaws import log_meta
    from twin.reconstruct import reconstruct_trial, to_trajectory

    recon = reconstruct_trial(trial.kinematics, sweep=False)
    traj = to_trajectory(trial.kinematics, recon, meta=log_meta(trial))
    figures = {
        arm: {
            "position_residual_max_mm": float(r.position_residual.max() * 1e3),
            "orientation_residual_max_deg": float(np.degrees(r.orientation_residual.max())),
            "inside_limits": float(r.fraction_inside_limits),
            "min_margin_fraction": float(r.min_margin_fraction),
        }
        for arm, r in recon.items()
    }
    return traj, figures


def _print_import_summary(index: dict, out: object, seconds: float) -> None:
    tot, entries = index["totals"], index["trials"]
    gestures: dict[str, int] = {}
    for e in entries:
        for g, n in e["gestures"].items():
            gestures[g] = gestures.get(g, 0) + n
    hours = tot["frames"] / index["rate_hz"] / 3600
    print(
        f"{index['task']}: {tot['trials']} trials ({tot['transcribed']} transcribed), "
        f"{tot['frames']} frames ({hours:.2f} h at {index['rate_hz']:.0f} Hz)"
    )
    print(f"  users: {' '.join(sorted({e['user'] for e in entries}))}")
    order = sorted(gestures, key=lambda g: int(g[1:]))
    print(
        f"  gesture segments: {tot['gesture_segments']} "
        f"({', '.join(f'{g} {gestures[g]}' for g in order)})"
    )
    if index["labels"]:
        print(
            f"  error labels ({index['labels']}, {index['labels_path']}): "
            f"{tot['labelled_segments']} segments labelled, "
            f"{tot['erroneous_segments']} erroneous"
        )
    else:
        print("  error labels: none read")
    for w in index["warnings"][:5]:
        print(f"  warning: {w}")
    if len(index["warnings"]) > 5:
        print(f"  ... {len(index['warnings']) - 5} more warnings in index.json")
    print(f"  wrote {tot['trials']} MCAP logs and index.json to {out} in {seconds:.1f} s")


# ---------------------------------------------------------------- info


def cmd_info(args: argparse.Namespace) -> int:
    """Print topics, duration, rate, arms, gestures, errors, faults and alarms of a log."""
    import warnings

    from twin.logs import LogWarning, read_log
    from twin.logs.info import info_lines

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        log = read_log(args.log)
    for w in caught:
        print(f"twin info: warning: {w.message}", file=sys.stderr)
    print("\n".join(info_lines(log)))
    return 0


# ---------------------------------------------------------------- simulate


def cmd_simulate(args: argparse.Namespace) -> int:
    """Simulated demonstrations -> one MCAP log per demonstration (truth gestures labelled)."""
    import json
    import time
    from pathlib import Path

    from tqdm import tqdm

    from scenarios import block_transfer as bt
    from twin.logs import write_trajectory

    if args.task != "block_transfer":
        raise UserError(f"--task {args.task}: only block_transfer is implemented")
    if args.subjects < 1 or args.demos < 1:
        raise UserError(f"--subjects and --demos must be >= 1, got {args.subjects}, {args.demos}")
    for flag, v in (("--rate", args.rate), ("--ik-rate", args.ik_rate)):
        if not 1.0 <= v <= 10000.0:
            raise UserError(f"{flag} must be in 1..10000 Hz, got {v}")
    if args.duration is not None and not 10.0 <= args.duration <= 600.0:
        raise UserError(f"--duration must be in 10..600 s, got {args.duration}")
    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plan = bt.demo_plan(args.subjects, args.demos)
    metas, files, samples = [], [], 0
    kw = {"ik_rate_hz": args.ik_rate, "duration_s": args.duration}
    for subject, trial in tqdm(plan, unit="demo", desc=f"simulate {args.robot}"):
        rng = bt.demo_rng(args.seed, subject, trial)
        traj = bt.simulate_demo(args.robot, subject, trial, rng, args.rate, seed=args.seed, **kw)
        name = f"{args.task}_{args.robot}_{traj.meta['subject']}_T{trial:02d}.mcap"
        write_trajectory(out / name, traj)
        metas.append(traj.meta)
        files.append(name)
        samples += len(traj)
    s = bt.summary(metas) | {"files": files, "samples": samples}
    s["seconds"] = time.perf_counter() - t0
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=1) + "\n")
    _print_simulate_summary(args, s, out)
    return 0


def _print_simulate_summary(args: argparse.Namespace, s: dict, out: object) -> None:
    print(
        f"{args.task} on {args.robot}: {s['demos']} demonstrations by {args.subjects} subjects, "
        f"{args.rate:g} Hz, seed {args.seed}"
    )
    for subj, d in s["durations"].items():
        print(f"  {subj}: {d['n']} demos, {d['mean']:.1f} s mean ({d['min']:.1f}-{d['max']:.1f})")
    arms = s["transfer_arm"]
    print(f"  transfer arm: left {arms['left']}, right {arms['right']}")
    print(
        f"  IK: {s['ik_solves']} solves at {args.ik_rate:g} Hz, residual <= "
        f"{s['max_ik_position_error'] * 1e6:.3f} um / {s['max_ik_rotation_error']:.1e} rad; "
        f"stream vs plan <= {s['max_stream_position_error'] * 1e6:.3f} um; "
        f"joint margin >= {100 * s['min_relative_joint_margin']:.1f} % of range"
    )
    n, secs = len(s["files"]), s["seconds"]
    print(f"  wrote {n} MCAP logs ({s['samples']} samples) to {out} in {secs:.1f} s")


# ---------------------------------------------------------------- inject, campaign


def cmd_inject(args: argparse.Namespace) -> int:
    """One scenario into one log -> a faulty log with /faults and consequence labels."""
    from pathlib import Path

    from scenarios.consequence import label
    from scenarios.faults import inject
    from scenarios.schema import load_scenario
    from twin.logs import read_log, write_trajectory

    scenario = load_scenario(args.scenario)
    traj = read_log(args.log).require_trajectory()
    if Path(args.out).resolve() == Path(args.log).resolve():
        raise UserError(f"--out {args.out}: must differ from the input log")
    faulty = label(inject(traj, scenario, np.random.default_rng(args.seed)))
    write_trajectory(args.out, faulty)
    errors = faulty.meta["errors"]
    print(f"{scenario.id} -> {args.out}: {len(scenario.faults)} fault(s), {len(faulty)} samples")
    for f in faulty.meta["scenario"]["faults"]:
        t0, t1 = f["window_s"]
        print(f"  {f['id']}: {f['target']} on {f['arm']}, {t0:.2f}-{t1:.2f} s")
    for e in errors:
        print(f"  error: {e['type']} in {e['gesture']} at {e['time']:.2f} s")
    if not errors:
        print("  no errors (the block was transferred)")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    """A grid of scenarios over fault-free demonstrations, in parallel worker processes."""
    import json
    import time
    from pathlib import Path

    from scenarios.campaign import load_campaign, run_campaign, summary_markdown

    if args.workers < 1:
        raise UserError(f"--workers must be >= 1, got {args.workers}")
    campaign = load_campaign(args.campaign)
    t0 = time.perf_counter()
    result = run_campaign(campaign, args.out, workers=args.workers)
    seconds = time.perf_counter() - t0
    if args.json:
        Path(args.json).write_text(json.dumps(result["totals"] | {"seconds": seconds}) + "\n")
    print(summary_markdown(result), end="")
    print(
        f"wrote {len(result['runs'])} logs, campaign.json and summary.md to {args.out} "
        f"in {seconds:.1f} s ({args.workers} workers)"
    )
    return 0


# ---------------------------------------------------------------- train


def _train_config(args: argparse.Namespace):
    from monitors.train import TrainConfig

    return TrainConfig(
        classifier=args.classifier,
        size=args.size,
        model_rate_hz=args.model_rate,
        window=args.window,
        detector_groups=args.groups,
        context_epochs=args.context_epochs,
        detector_epochs=args.detector_epochs,
        use_prior=not args.no_prior,
        threshold_mode=args.threshold_mode,
        seed=args.seed,
        progress=not args.quiet,
    )


def _load_data(args: argparse.Namespace):
    from monitors.data import load_folder

    labels = args.labels[0] if args.labels else None
    labels_path = args.labels[1] if args.labels and len(args.labels) > 1 else None
    recs = load_folder(args.data, labels, labels_path, progress=not args.quiet)
    if not recs:
        raise UserError(f"{args.data}: no recordings")
    return recs


def cmd_train(args: argparse.Namespace) -> int:
    """Train a monitor (every part) on a data folder and write a model folder."""
    import json
    import time

    from monitors.model_io import fingerprint, save_bundle
    from monitors.splits import validation_split
    from monitors.train import train

    t0 = time.perf_counter()
    recs = _load_data(args)
    fit, val = validation_split(recs, args.split)
    print(f"training on {len(fit)} recordings, {len(val)} held out for thresholds ({args.split})")
    bundle = train(fit, val, _train_config(args), setup=args.setup)
    bundle.info["data"] = fingerprint(recs)
    bundle.info["split"] = args.split
    path = save_bundle(bundle, args.out, onnx=args.onnx)
    elapsed = time.perf_counter() - t0
    c = bundle.config
    print(f"monitor: {bundle.monitor().describe()}")
    rates = f"input {c.input_rate_hz:g} Hz, model {c.model_rate_hz:g} Hz"
    print(f"  {rates}, gestures {', '.join(c.gestures)}")
    for part, secs in bundle.info["timings"].items():
        print(f"  {part.removesuffix('_s'):<11s} {secs:7.1f} s")
    for setup, thr in bundle.thresholds.items():
        shown = ", ".join(f"{g} {v:.2f}" for g, v in thr.items()) or "defaults"
        print(f"  thresholds {setup}: {shown}")
    print(f"wrote {path} in {elapsed:.0f} s")
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps({"model": str(path), **bundle.info}, indent=1))
    return 0


def _add_data_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "data", metavar="DATA", help="a folder of MCAP logs, a campaign or a JIGSAWS task folder"
    )
    p.add_argument("--split", choices=("loso", "louo", "kfold"), default="kfold")
    p.add_argument(
        "--labels",
        nargs="+",
        metavar=("KIND", "PATH"),
        help="JIGSAWS error labels: consensus [PATH] or dsn2020 PATH",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _add_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--classifier", choices=("tcn", "lstm"), default="tcn")
    p.add_argument("--size", choices=("tiny", "small", "full"), default="full")
    p.add_argument(
        "--model-rate", type=float, help="model rate in Hz (default: 30 Hz data as is, else 20)"
    )
    p.add_argument("--window", type=int, help="detector window in model ticks (default 5 / 10)")
    p.add_argument("--groups", default="CRGV", help="detector feature groups from C, R, G, V, J")
    p.add_argument("--context-epochs", type=int, default=60)
    p.add_argument("--detector-epochs", type=int, default=15)
    p.add_argument("--no-prior", action="store_true", help="no Markov prior on the gestures")
    p.add_argument(
        "--threshold-mode",
        choices=("f1", "segment", "tpr"),
        default="f1",
        help="alarm thresholds: max F1 per tick (default) or over gesture segments",
    )
    p.add_argument("--seed", type=int, default=0)


# ---------------------------------------------------------------- evaluate


def _parse_setups(text: str) -> tuple[str, ...]:
    from monitors.evaluate import SETUPS

    if text == "all":
        return SETUPS
    chosen = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in chosen if s not in SETUPS]
    if bad or not chosen:
        raise UserError(f"--setups: unknown {bad or text!r} (all, or some of {', '.join(SETUPS)})")
    return chosen


def _parse_seeds(args: argparse.Namespace) -> list[int]:
    if not args.seeds:
        return [args.seed]
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--seeds takes integers separated by commas, got {args.seeds!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise UserError(f"--seeds needs distinct integers, got {args.seeds!r}")
    return seeds


def _parse_options(items: list[str] | None, flag: str) -> dict:
    import json

    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"{flag} takes KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _evaluate_plots(out, ev, recs, seed: int) -> list:
    """The report's PNGs (viz is wired here, never from monitors)."""
    from pathlib import Path

    from monitors.analysis import distribution_analysis, gesture_chain
    from monitors.detectors import select_features
    from monitors.evaluate import plot_data
    from viz import plots

    out = Path(out)
    d = plot_data(ev)
    paths = [plots.plot_roc_curves(d["roc"], out / "roc_curves.png")]
    if d["timeline"] is not None:
        tl = d["timeline"]
        paths.append(
            plots.plot_timeline(
                tl["t"], tl["true"], tl["est"], tl["p_unsafe"], tl["alarm"], tl["onsets"],
                out / "timeline.png", title=tl["title"], erroneous=tl["erroneous"],
            )
        )  # fmt: skip
    paths.append(plots.plot_reaction_histogram(d["reaction_ms"], out / "reaction_times.png"))
    rate = float(np.median([r.rate_hz for r in recs]))
    step = max(1, round(rate / 30))  # the analysis at ~30 Hz: neighbouring frames add little
    arms = sorted(recs[0].kin.arms)
    feats = [select_features(r.kin, "CRGV", arms)[::step] for r in recs]
    try:
        res = distribution_analysis(
            feats,
            [r.gesture[::step] for r in recs],
            [r.erroneous[::step] for r in recs],
            np.random.default_rng(seed),
        )
        paths.append(
            plots.plot_jsd_heatmap(
                res.matrix, res.names, res.counts, res.small, out / "jsd_heatmap.png",
                segments=res.segments,
            )
        )  # fmt: skip
    except ValueError as exc:
        print(f"  no JSD heatmap: {exc}", file=sys.stderr)
    chain = gesture_chain([r.gesture for r in recs], rate)
    trans, init, dur = chain.as_dicts()
    paths.append(plots.plot_markov_graph(trans, init, dur, out / "markov_chain.png"))
    return paths


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Train per fold and evaluate every setup on the held-out folds (or evaluate fixed
    models); write report.md, PNG plots and results.json."""
    import json
    import shlex
    import time
    from dataclasses import replace
    from pathlib import Path

    from monitors import evaluate as E

    t0 = time.perf_counter()
    setups = _parse_setups(args.setups)
    seeds = _parse_seeds(args)
    if args.folds < 2:
        raise UserError(f"--folds must be >= 2, got {args.folds}")
    if args.decimate < 1:
        raise UserError(f"--decimate must be >= 1, got {args.decimate}")
    if args.threads is not None:
        if args.threads < 1:
            raise UserError(f"--threads must be >= 1, got {args.threads}")
        import torch

        torch.set_num_threads(args.threads)  # a shared machine: oversubscription is costly
    cfg = _train_config(args)
    cfg = replace(
        cfg,
        extra={
            "context": _parse_options(args.context_option, "--context-option"),
            "detectors": _parse_options(args.detector_option, "--detector-option"),
            "prior": _parse_options(args.prior_option, "--prior-option"),
        },
    )
    labels = args.labels[0] if args.labels else None
    labels_path = args.labels[1] if args.labels and len(args.labels) > 1 else None
    if args.labels and len(args.labels) > 2:
        raise UserError(f"--labels takes KIND [PATH], got {len(args.labels)} values")
    recs = E.load_recordings(args.data, labels, labels_path, args.decimate, not args.quiet)
    if not recs:
        raise UserError(f"{args.data}: no recordings")
    per_seed, evals = {}, {}
    for seed in seeds:
        if args.models:
            from monitors.model_io import load_bundle

            ev = E.evaluate_bundle(load_bundle(args.models), recs, setups, not args.quiet)
        else:
            ev = E.run_protocol(
                recs, args.split, replace(cfg, seed=seed), setups, args.folds, args.max_folds,
                not args.quiet,
            )  # fmt: skip
        evals[seed], per_seed[seed] = ev, E.summarize(ev)
    train_s = [f.train_s for ev in evals.values() for f in ev.folds]
    protocol = {
        "data": str(args.data),
        "command": "twin evaluate " + " ".join(shlex.quote(a) for a in sys.argv[2:]),
        "split": "model" if args.models else args.split,
        "models": args.models,
        "labels": labels or "",
        "n_folds": len(evals[seeds[0]].folds),
        "k": args.folds,
        "seeds": seeds,
        "n_recordings": len(recs),
        "n_test_recordings": per_seed[seeds[0]]["n_test_recordings"],
        "n_test_samples": per_seed[seeds[0]]["n_test_samples"],
        "input_rate_hz": float(np.median([r.rate_hz for r in recs])),
        "decimate": args.decimate,
        "train_config": {k: v for k, v in vars(cfg).items() if k != "progress"},
        "train_s_mean": float(np.mean(train_s)) if train_s else None,
        "train_s_max": float(np.max(train_s)) if train_s else None,
        "folds_test": {f.name: f.test for f in evals[seeds[0]].folds},
        "folds_train": {f.name: f.train + f.val for f in evals[seeds[0]].folds},
    }
    results = E.aggregate(per_seed, protocol)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plots = _evaluate_plots(out, evals[seeds[0]], recs, seeds[0])
    protocol["elapsed_s"] = time.perf_counter() - t0
    (out / "report.md").write_text(E.report_markdown(results, plots))
    doc = json.dumps(E.clean_json(results), indent=1)
    (out / "results.json").write_text(doc + "\n")
    if args.json:
        Path(args.json).write_text(doc + "\n")
    _print_evaluate_summary(results, out)
    return 0


def _print_evaluate_summary(results: dict, out) -> None:
    g = results["gesture"]
    print(
        f"gestures: accuracy {100 * (g['accuracy'] or 0):.2f}% (prior), "
        f"{100 * (g['raw']['accuracy'] or 0):.2f}% (raw); edit {g['edit']:.1f} / "
        f"{g['raw']['edit']:.1f}"
    )
    print(f"{'setup':<20s} {'AUC':>6s} {'F1':>6s} {'segF1':>6s} {'react ms':>9s} {'FA/min':>7s}")
    for s, d in results["setups"].items():
        vals = [d.get(k) for k in ("auc", "f1", "segment_f1", "reaction_ms_mean")]
        fa = d.get("false_alarms_per_min")
        txt = " ".join(f"{v:6.3f}" if v == v else "   n/a" for v in vals[:3])
        rt = vals[3]
        print(f"{s:<20s} {txt} {rt:9.0f} {fa:7.2f}" if rt == rt and fa == fa else
              f"{s:<20s} {txt} {'n/a':>9s} {fa if fa == fa else float('nan'):7.2f}")  # fmt: skip
    print(f"wrote report.md, plots and results.json to {out}")


# ---------------------------------------------------------------- replay, view


def _open_view(source, args, info: dict):
    """The browser view of a log on 127.0.0.1:args.port; prints its URL."""
    from viz.view import View

    meta = dict(source.meta) | {"duration": float(source.t[-1] - source.t[0])}
    info = {"log": source.path.name, "t0": float(source.t[0])} | info
    try:
        view = View(source.robots, meta, port=args.port, arms=source.arms, info=info)
    except OSError as exc:
        raise UserError(f"--port {args.port}: cannot serve the view there ({exc})") from None
    print(f"view: {view.url}  (Ctrl-C to stop)", flush=True)
    return view


def _check_playback_args(args: argparse.Namespace) -> None:
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port must be in 0..65535, got {args.port}")
    if not 0.01 <= args.speed <= 100.0:
        raise UserError(f"--speed must be in 0.01..100, got {args.speed}")
    if args.linger is not None and args.linger < 0:
        raise UserError(f"--linger must be >= 0 s, got {args.linger}")


def _replay_monitor(source, args):
    from viz.replay import envelope_monitor, model_monitor

    if args.models:
        return model_monitor(args.models, args.setup, source, args.backend)
    if args.setup not in (None, "envelope"):
        raise UserError(f"--setup {args.setup} needs --models (without it: envelope rules only)")
    print(
        "no --models: robot envelope rules only (no gesture estimate, no learned detector)",
        flush=True,
    )
    return envelope_monitor(source)


def cmd_replay(args: argparse.Namespace) -> int:
    """A log through the twin and Monitor.step, paced; alarms to MCAP, status, summary."""
    import json
    from pathlib import Path

    from viz.replay import LogSource, Replay, ReplayWriter, StatusLine, summarize, summary_lines

    _check_playback_args(args)
    if args.out and Path(args.out).resolve() == Path(args.log).resolve():
        raise UserError(f"--out {args.out}: must differ from the input log")
    source = LogSource.open(args.log)
    monitor = _replay_monitor(source, args)
    view = _open_view(source, args, {"monitor": monitor.describe()}) if args.view else None
    try:
        writer = ReplayWriter(args.out, source, monitor, args.pose_rate) if args.out else None
        status = StatusLine(enabled=not args.quiet)
        replay = Replay(
            source, monitor, speed=args.speed, fast=args.fast, writer=writer, status=status,
            view=view,
        )  # fmt: skip
        result = replay.run(linger=args.linger)
    finally:
        if view is not None:
            view.close()
    s = summarize(result)
    print("\n".join(summary_lines(s)))
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=1, default=str) + "\n")
    return 0 if result.complete else 130


def cmd_view(args: argparse.Namespace) -> int:
    """The browser view of a log: its recorded labels and alarms (or a monitor's, --models)."""
    from viz.replay import LogSource, Playback, Replay

    _check_playback_args(args)
    source = LogSource.open(args.log)
    for w in source.warnings:
        print(f"twin view: warning: {w}", file=sys.stderr)
    monitor = _replay_monitor(source, args) if args.models else None
    what = monitor.describe() if monitor else source.meta.get("replay", {}).get("monitor", "")
    info = {"monitor": what or "recorded labels and alarms"}
    view = _open_view(source, args, info)
    try:
        if monitor is None:
            n = len(source.log.alarms)
            print(f"playing {source.path.name}: recorded labels, {n} alarm messages")
            Playback(source, view, speed=args.speed).run(linger=args.linger)
        else:
            Replay(source, monitor, speed=args.speed, view=view).run(linger=args.linger)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0


def _pose_rate(text: str) -> float:
    """--pose-rate: Hz >= 0, or 'all' (= 0: a tool pose for every sample)."""
    if text.strip().lower() == "all":
        return 0.0
    try:
        hz = float(text)
    except ValueError:
        hz = math.nan
    if not (hz >= 0.0 and math.isfinite(hz)):
        raise argparse.ArgumentTypeError(f"must be a rate in Hz >= 0 or 'all', not {text!r}")
    return hz


def _add_playback_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="an MCAP log (joint-level or kinematics-level)")
    p.add_argument("--models", metavar="MODELS", help="a model folder (twin train)")
    p.add_argument("--setup", help="monitor setup of the model (default: the model's)")
    p.add_argument(
        "--backend",
        choices=("fast", "onnx", "torch"),
        default="fast",
        help="how the model's learned parts run (default fast: numpy TCN, onnxruntime "
        "detectors where the folder has ONNX files; see docs/performance.md)",
    )
    p.add_argument("--port", type=int, default=8765, help="dashboard port on 127.0.0.1 (0: any)")
    p.add_argument(
        "--linger",
        type=float,
        metavar="S",
        help="keep the view up S seconds after the end (default: until Ctrl-C)",
    )


# ---------------------------------------------------------------- bench


def _bench_log(duration_s: float, seed: int):
    """The bench's recordings: a two-arm Raven II Block Transfer demo at 1 kHz with the
    grasper fault of scenarios/library/grasper_g5.yaml (the faulty run is the one measured),
    and the fault-free demo (both train the bench's models)."""
    from pathlib import Path

    import scenarios
    from monitors.data import from_trajectory
    from scenarios.block_transfer import simulate_demo
    from scenarios.consequence import label
    from scenarios.faults import inject
    from scenarios.schema import load_scenario

    rng = np.random.default_rng(seed)
    demo = simulate_demo("raven2", 1, 1, rng, rate_hz=1000.0, duration_s=duration_s, seed=seed)
    scn = load_scenario(Path(scenarios.__file__).parent / "library" / "grasper_g5.yaml")
    faulty = label(inject(demo, scn, np.random.default_rng([seed, 1])))
    return from_trajectory(faulty, "bench_grasper_g5"), from_trajectory(label(demo), "bench_demo")


def cmd_bench(args: argparse.Namespace) -> int:
    """Per-sample latency and throughput of the monitor, side by side with the published
    architecture, on one core (see monitors/bench.py and docs/performance.md)."""
    import json
    import time
    from pathlib import Path

    from monitors import bench

    quick = args.quick
    duration = args.duration or (15.0 if quick else 60.0)
    if duration < 10.0:
        raise UserError(f"--duration must be >= 10 s (the simulator's shortest), not {duration:g}")
    opts = bench.BenchOptions(
        samples=args.samples or (3000 if quick else 10_000),
        baseline_samples=args.baseline_samples or (1500 if quick else 10_000),
        warmup=100 if quick else 300,
        offline_repeats=1 if quick else 3,
        size=args.size,
        context_epochs=1 if quick else 2,
        detector_epochs=1 if quick else 2,
        seed=args.seed,
        progress=not args.quiet,
    )
    t0 = time.perf_counter()
    bench.single_thread()
    if args.models:  # read first: a bad folder fails before the log is simulated
        from monitors.model_io import check_compatible, load_bundle

        bundle = load_bundle(args.models)
    print(f"bench: simulating a {duration:g} s two-arm 1 kHz Block Transfer log (grasper fault)")
    faulty, clean = _bench_log(duration, args.seed)
    if args.models:
        check_compatible(bundle.config, faulty, args.models)
        print(f"bench: models from {args.models}")
    else:
        print(f"bench: training {args.size} models ({opts.context_epochs} epoch(s): speed only)")
        bundle = bench.train_models([faulty, clean], opts)
    result = bench.run_bench(faulty, bundle, opts, [faulty, clean], _bench_replay())
    result["options"] = {k: v for k, v in vars(args).items() if k not in ("func", "command")}
    result["elapsed_s"] = round(time.perf_counter() - t0, 1)
    print(bench.format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0


def _bench_replay():
    """What `twin replay LOG --models M --fast --out OUT --quiet` runs, as a function of
    (log, models, out) for the bench (viz is wired here, never from monitors)."""
    from viz.replay import LogSource, Replay, ReplayWriter, StatusLine, model_monitor

    def replay_fast(log, models, out) -> int:
        source = LogSource.open(log)
        monitor = model_monitor(models, None, source)
        writer = ReplayWriter(out, source, monitor)
        run = Replay(source, monitor, fast=True, writer=writer, status=StatusLine(enabled=False))
        return run.run(linger=0.0).processed

    replay_fast.how = (
        "viz.replay: LogSource + Replay(fast=True) + ReplayWriter (tool poses at 100 Hz), "
        "backend fast"
    )
    return replay_fast


# ---------------------------------------------------------------- parser

Command = Callable[[argparse.Namespace], int]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twin",
        description="Kinematic twin of surgical robots with a context-aware safety monitor.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, func: Command, help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    add("robots", cmd_robots, "list the arm models with dof and limits")
    p = add("fk", cmd_fk, "print the tool pose of a robot for joint values")
    p.add_argument("robot", help="robot name, e.g. dvrk_psm, raven2_left, example:panda")
    p.add_argument("q", nargs="+", type=float, help="joint values (rad or m)")
    p.add_argument("--jaw", type=float, default=0.0, help="grasper opening (rad)")
    p = add("demo", cmd_demo, "run the main job (what `make demo` runs)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument(
        "--no-view", action="store_true", help="headless: replay --fast, no browser view"
    )
    p.add_argument("--port", type=int, default=8765, help="dashboard port on 127.0.0.1")
    p.add_argument(
        "--quick", action="store_true", help="tiny models (a smoke test of the pipeline)"
    )
    # COMMANDS: further subcommands are registered below this line.
    p = add("import-jigsaws", cmd_import_jigsaws, "import a JIGSAWS task folder as MCAP logs")
    p.add_argument("task_dir", metavar="TASK_DIR", help="e.g. .../jigsaws/Needle_Passing")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (logs, index.json)")
    p.add_argument(
        "--labels",
        nargs="+",
        metavar=("KIND", "PATH"),
        help="error labels: 'consensus [PATH]' (default PATH TASK_DIR/error_labels) or "
        "'dsn2020 PATH' (folder of failure_times_G*.csv); put TASK_DIR first",
    )
    p.add_argument(
        "--reconstruct-joints",
        action="store_true",
        help="also recover PSM joint streams (twin.reconstruct) and write /robot/joint_states",
    )
    p = add("info", cmd_info, "print topics, duration, rate, gestures, faults, alarms of a log")
    p.add_argument("log", metavar="LOG", help="an MCAP log")
    p = add("simulate", cmd_simulate, "simulate task demonstrations as MCAP logs")
    p.add_argument("--task", default="block_transfer", choices=["block_transfer", "suturing"])
    p.add_argument("--robot", default="raven2", choices=["raven2", "dvrk"], help="arm set-up")
    p.add_argument("--subjects", type=int, default=2, help="number of simulated operators")
    p.add_argument("--demos", type=int, default=20, help="demonstrations in all (over subjects)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--rate", type=float, default=1000.0, help="output rate (Hz)")
    p.add_argument("--ik-rate", type=float, default=200.0, help="IK rate before interpolation")
    p.add_argument("--duration", type=float, help="fixed demonstration length (s), for tests")
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p = add("inject", cmd_inject, "inject a fault scenario into a log (faults + error labels)")
    p.add_argument("scenario", metavar="SCENARIO.yaml", help="a scenario file")
    p.add_argument("log", metavar="LOG", help="a fault-free MCAP log")
    p.add_argument("--out", required=True, metavar="LOG", help="the faulty, labelled log")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (ranges, noise)")
    p = add("campaign", cmd_campaign, "run a fault-injection campaign (one log per run)")
    p.add_argument("campaign", metavar="CAMPAIGN.yaml", help="a campaign file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--json", metavar="PATH", help="write the totals as JSON")
    p = add("train", cmd_train, "train a monitor on logs or a JIGSAWS folder")
    _add_data_args(p)
    _add_train_args(p)
    p.add_argument("--out", required=True, metavar="MODELS", help="model folder to write")
    p.add_argument("--setup", default="hybrid", help="default setup of the model")
    p.add_argument("--onnx", action="store_true", help="also export ONNX models")
    p.add_argument("--json", metavar="PATH", help="write the training summary as JSON")
    p = add("evaluate", cmd_evaluate, "train per fold and evaluate every setup (report, plots)")
    _add_data_args(p)
    _add_train_args(p)
    p.add_argument("--setups", default="all", help="all, or a comma list of setups")
    p.add_argument("--out", required=True, metavar="REPORT_DIR", help="report folder to write")
    p.add_argument("--json", metavar="PATH", help="also write results.json here")
    p.add_argument("--models", metavar="M", help="evaluate this model folder on all of DATA")
    p.add_argument("--seeds", help="comma list of seeds (mean ± std); default --seed")
    p.add_argument("--folds", type=int, default=5, help="k of the kfold split (default 5)")
    p.add_argument("--max-folds", type=int, help="evaluate only the first N folds")
    p.add_argument("--decimate", type=int, default=1, help="keep every k-th input sample")
    p.add_argument("--context-option", action="append", metavar="KEY=VALUE",
                   help="gesture classifier option (repeatable), e.g. dropout=0.5")  # fmt: skip
    p.add_argument("--detector-option", action="append", metavar="KEY=VALUE",
                   help="error detector option (repeatable), e.g. patience=3")  # fmt: skip
    p.add_argument("--prior-option", action="append", metavar="KEY=VALUE",
                   help="Markov prior option (repeatable), e.g. freq_power=0.5")  # fmt: skip
    p.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    p = add("replay", cmd_replay, "replay a log through the twin and the monitor (alarms, MCAP)")
    _add_playback_args(p)
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="times wall-clock speed")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--view", action="store_true", help="open the browser view (dashboard)")
    p.add_argument("--out", metavar="OUT.mcap", help="write the input + monitor topics here")
    p.add_argument(
        "--pose-rate",
        type=_pose_rate,
        default=100.0,
        metavar="HZ",
        help="rate of /robot/<arm>/tool_pose in --out (default 100 Hz, a display rate; "
        "0 or 'all': every sample)",
    )
    p.add_argument("--json", metavar="PATH", help="write the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p = add("view", cmd_view, "play a log in the browser view (recorded labels and alarms)")
    _add_playback_args(p)
    p.add_argument("--speed", type=float, default=1.0, help="times wall-clock speed")
    p = add("bench", cmd_bench, "latency per sample and throughput of the monitor (one core)")
    p.add_argument("--quick", action="store_true", help="a 15 s log and fewer samples (~1 min)")
    p.add_argument("--models", metavar="M", help="a model folder (default: train models here)")
    p.add_argument("--size", choices=("tiny", "small", "full"), default="full",
                   help="size of the models trained when --models is not given")  # fmt: skip
    p.add_argument("--duration", type=float, help="log length in s (default 60, quick 15)")
    p.add_argument("--samples", type=int, help="timed samples per stage (default 10000)")
    p.add_argument("--baseline-samples", type=int, help="samples of the published pipeline")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no stage messages")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except _user_errors() as exc:
        print(f"twin {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
