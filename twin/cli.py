"""The `twin` command line: the one place that wires robots, twin, scenarios, monitors and viz.

Each subcommand is a `cmd_<name>(args) -> int` function registered in `build_parser`.
Errors a user can cause (bad file, bad flag, missing model) raise `UserError` or one of the
known input errors and end with one clear message on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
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
        ("twin.mcap_io", "LogError"),
        ("twin.jigsaws", "JigsawsError"),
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


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a generated two-arm joint stream through the twin, tool poses printed."""
    import robots
    from twin import ArmJoints, Trajectory, Twin

    rate, seconds = 1000.0, 5.0
    t = np.arange(int(rate * seconds)) / rate
    arms = {}
    for k, (arm, name) in enumerate((("left", "raven2_left"), ("right", "raven2_right"))):
        r = robots.load(name)
        mid, half = (r.lower + r.upper) / 2, (r.upper - r.lower) / 6
        q = mid + half * np.sin(2 * np.pi * 0.25 * t[:, None] + np.arange(r.nq) + k)
        arms[arm] = ArmJoints(name, q, 0.5 + 0.3 * np.sin(2 * np.pi * 0.5 * t))
    traj = Trajectory(t, arms, meta={"robot": "raven2", "rate_hz": rate})
    kin = Twin.for_trajectory(traj).run(traj)
    print(f"Twin of a two-arm Raven II: {len(t)} samples at {rate:.0f} Hz ({seconds:.0f} s)")
    print(f"{'t (s)':>6} {'arm':>5} {'x (mm)':>8} {'y (mm)':>8} {'z (mm)':>8} {'speed (mm/s)':>12}")
    for i in range(0, len(t), len(t) // 5):
        for arm, k in kin.arms.items():
            x, y, z = k[i, 0:3] * 1e3
            speed = np.linalg.norm(k[i, 12:15]) * 1e3
            print(f"{t[i]:6.2f} {arm:>5} {x:8.2f} {y:8.2f} {z:8.2f} {speed:12.2f}")
    return 0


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
            write_log(trial, out / f"{trial.name}.mcap")
            entries.append(index_entry(trial, f"{trial.name}.mcap"))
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

    from twin.mcap_io import LogWarning, info_lines, read_log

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
    from twin.mcap_io import write_trajectory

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
    from twin.mcap_io import read_log, write_trajectory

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
    p.add_argument("--seed", type=int, default=0)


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
    add("demo", cmd_demo, "run the main job (what `make demo` runs)")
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
