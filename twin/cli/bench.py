"""`twin bench`: per-sample latency and throughput of the monitor on one core, side by side
with the published architecture (measurements in bench_stages, table in bench_report). The
simulated log and the replay are wired here: the bench needs scenarios and viz."""

from __future__ import annotations

import argparse
import time
from importlib.resources import files
from pathlib import Path

import numpy as np

from monitors.learn.model_folder import check_compatible, load_bundle
from monitors.learn.recording import Recording, from_trajectory
from robots.errors import InputError
from scenarios.block_transfer import simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.cli import bench_grid, bench_stages
from twin.cli.args import add_command, add_json, add_threads, write_json
from twin.cli.bench_report import format_table
from viz.loops.replay_loop import LogSource, Replay, ReplayWriter, StatusLine, model_monitor

GRASPER_FAULT = files("scenarios") / "library" / "grasper_g5.yaml"


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "bench", cmd_bench)
    p.add_argument(
        "--quick",
        action="store_true",
        help="a 15 s log and fewer samples (about 25 s instead of about 70 s, see README)",
    )
    p.add_argument("--models", metavar="M", help="a model folder (default: train models here)")
    p.add_argument("--size", choices=("tiny", "small", "full"), default="full",
                   help="size of the models trained when --models is not given")  # fmt: skip
    p.add_argument("--duration", type=float, help="log length in s (default 60, quick 15)")
    p.add_argument(
        "--samples", type=int, help="timed samples per stage (default 10000, quick 3000)"
    )
    p.add_argument(
        "--baseline-samples",
        type=int,
        help="samples of the published pipeline (default 10000, quick 1500)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the log and the models")
    p.add_argument(
        "--grid",
        metavar="DIR",
        help="also time the paper-grid campaign and its 1 kHz evaluation (twin/cli/bench_grid.py; "
        "minutes, not with --quick) in DIR",
    )
    p.add_argument(
        "--grid-campaign",
        metavar="C",
        help="with --grid: evaluate this campaign folder, no campaign",
    )
    add_threads(p, default=1)
    add_json(p, "the results")


def bench_log(duration_s: float, seed: int) -> tuple[Recording, Recording]:
    """The bench's recordings: a two-arm Raven II Block Transfer demo at 1 kHz with the
    grasper fault of scenarios/library/grasper_g5.yaml (the faulty run is the one measured),
    and the fault-free demo (both train the bench's models)."""
    rng = np.random.default_rng(seed)
    demo = simulate_demo("raven2", 1, 1, rng, rate_hz=1000.0, duration_s=duration_s, seed=seed)
    scn = load_scenario(Path(str(GRASPER_FAULT)))
    faulty = label(inject(demo, scn, np.random.default_rng([seed, 1])))
    return from_trajectory(faulty, "bench_grasper_g5"), from_trajectory(label(demo), "bench_demo")


def bench_options(args: argparse.Namespace) -> bench_stages.BenchOptions:
    quick = args.quick
    return bench_stages.BenchOptions(
        samples=args.samples or (3000 if quick else 10_000),
        baseline_samples=args.baseline_samples or (1500 if quick else 10_000),
        warmup=100 if quick else 300,
        offline_repeats=1 if quick else 3,
        size=args.size,
        context_epochs=1 if quick else 2,
        detector_epochs=1 if quick else 2,
        seed=args.seed,
        progress=True,  # its stage lines are plain lines already (no bar to make --quiet)
        threads=args.threads,
    )


def cmd_bench(args: argparse.Namespace) -> int:
    """Per-sample latency and throughput of the monitor, side by side with the published
    architecture, on one core (see docs/performance.md)."""
    if args.grid and args.quick:
        raise InputError("--grid takes minutes: not with --quick")
    duration = args.duration or (15.0 if args.quick else 60.0)
    if duration < 10.0:
        raise InputError(f"--duration must be >= 10 s (the simulator's shortest), not {duration:g}")
    opts = bench_options(args)
    t0 = time.perf_counter()
    bench_stages.set_threads(opts.threads)
    bundle = load_bundle(args.models) if args.models else None  # a bad folder fails first
    print(f"bench: simulating a {duration:g} s two-arm 1 kHz Block Transfer log (grasper fault)")
    faulty, clean = bench_log(duration, args.seed)
    if bundle is not None:
        check_compatible(bundle.config, faulty, args.models)
        print(f"bench: models from {args.models}")
    else:
        print(f"bench: training {args.size} models ({opts.context_epochs} epoch(s): speed only)")
        bundle = bench_stages.train_models([faulty, clean], opts)
    result = bench_stages.run_bench(faulty, bundle, opts, [faulty, clean], replay_fast)
    if args.grid:  # the offline jobs as subprocesses, after the per-sample figures
        result |= bench_grid.run_grid(args.grid, campaign=args.grid_campaign)
    result["options"] = {k: v for k, v in vars(args).items() if k not in ("func", "command")}
    result["elapsed_s"] = round(time.perf_counter() - t0, 1)
    print(format_table(result))
    if args.grid:
        print(bench_grid.format_grid(result))
    if args.json:
        write_json(args.json, result)
        print(f"wrote {args.json}")
    return 0


def replay_fast(log: Path, models: Path, out: Path) -> int:
    """What `twin replay LOG --models M --fast --out OUT` runs, without its status and alarm
    lines (samples processed)."""
    source = LogSource.open(log)
    monitor = model_monitor(models, None, source)
    writer = ReplayWriter(out, source, monitor)
    run = Replay(source, monitor, fast=True, writer=writer, status=StatusLine(enabled=False))
    return run.run(linger=0.0).processed


replay_fast.how = (
    "viz.loops.replay_loop: LogSource + Replay(fast=True) + ReplayWriter"
    " (tool poses at 100 Hz), backend fast"
)
