"""`twin simulate` (demonstrations), `twin inject` (one fault scenario into one log) and
`twin campaign` (a grid of scenarios over demonstrations)."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from robots.errors import InputError
from scenarios import block_transfer as bt
from scenarios.campaign import MANIFEST, load_campaign, run_campaign, summary_markdown
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.cli.args import (
    SETUPS,
    add_command,
    add_json,
    add_overwrite,
    add_quiet,
    pose_rate,
    positive_int,
    prepare_out,
    setup_name,
    write_json,
)
from twin.cli.cluster import add_cluster_arg, cluster_from_args
from twin.cluster import Cluster
from twin.logs import POSE_HZ, read_log, write_trajectory
from twin.progress import progress

TASKS = ("block_transfer",)  # the simulator's tasks (suturing is not implemented)
CAMPAIGN_OWNS = ("demos", "runs", "campaign.json", "summary.md")


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "simulate", cmd_simulate)
    p.add_argument("--task", default="block_transfer", choices=TASKS, help="the surgical task")
    p.add_argument(
        "--robot",
        type=setup_name,
        default="raven2",
        metavar="{raven2,dvrk_psm}",
        help="two arms of this robot: raven2 (raven2_left + raven2_right) or dvrk_psm (two "
        "PSMs; the older spelling dvrk is accepted)",
    )
    p.add_argument("--subjects", type=positive_int, default=2, help="number of simulated operators")
    p.add_argument(
        "--demos", type=positive_int, default=20, help="demonstrations in all (over subjects)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--rate", type=float, default=1000.0, help="output rate in Hz (1..10000)")
    p.add_argument(
        "--ik-rate", type=float, default=200.0, help="IK rate in Hz before interpolation"
    )
    p.add_argument(
        "--duration", type=float, help="fixed demonstration length in s (10..600), for tests"
    )
    p.add_argument(
        "--pose-rate",
        type=pose_rate,
        default=POSE_HZ,
        metavar="HZ",
        help="rate of the tool poses and every link on /tf, for Foxglove ('all': every sample)",
    )
    add_overwrite(p)
    add_quiet(p)
    add_json(p)
    p = add_command(sub, "inject", cmd_inject)
    p.add_argument("scenario", metavar="SCENARIO.yaml", help="a scenario file")
    p.add_argument("log", metavar="LOG", help="a fault-free MCAP log")
    p.add_argument("--out", required=True, metavar="LOG", help="the faulty, labelled log")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (ranges, noise)")
    add_json(p, "the faults and errors")
    p = add_command(sub, "campaign", cmd_campaign)
    p.add_argument("campaign", metavar="CAMPAIGN.yaml", help="a campaign file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes")
    add_cluster_arg(p)
    add_overwrite(p)
    add_quiet(p)
    add_json(p, "the totals")


# ---------------------------------------------------------------- simulate


def simulate_owns(task: str) -> tuple[str, ...]:
    """The files `twin simulate` writes into its folder (what --overwrite removes)."""
    return (f"{task}_*_S*_T*.mcap",)


def cmd_simulate(args: argparse.Namespace) -> int:
    """Simulated demonstrations -> one MCAP log per demonstration (truth gestures labelled)."""
    for flag, v in (("--rate", args.rate), ("--ik-rate", args.ik_rate)):
        if not 1.0 <= v <= 10000.0:
            raise InputError(f"{flag} must be in 1..10000 Hz, got {v}")
    if args.duration is not None and not 10.0 <= args.duration <= 600.0:
        raise InputError(f"--duration must be in 10..600 s, got {args.duration}")
    t0 = time.perf_counter()
    out = prepare_out(args.out, simulate_owns(args.task), args.overwrite)
    setup = SETUPS[args.robot]
    plan = bt.demo_plan(args.subjects, args.demos)
    metas, files, samples = [], [], 0
    kw = {"ik_rate_hz": args.ik_rate, "duration_s": args.duration}
    for subject, trial in progress(plan, f"simulate {args.robot}", "demo"):
        rng = bt.demo_rng(args.seed, subject, trial)
        traj = bt.simulate_demo(setup, subject, trial, rng, args.rate, seed=args.seed, **kw)
        name = f"{args.task}_{setup}_{traj.meta['subject']}_T{trial:02d}.mcap"
        write_trajectory(out / name, traj, pose_hz=args.pose_rate or math.inf)  # 0: all
        metas.append(traj.meta)
        files.append(name)
        samples += len(traj)
    s = bt.summary(metas) | {"files": files, "samples": samples}
    s["seconds"] = time.perf_counter() - t0
    write_json(args.json, s)
    _print_simulate_summary(args, s, out)
    return 0


def _print_simulate_summary(args: argparse.Namespace, s: dict, out: Path) -> None:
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
    scenario = load_scenario(args.scenario)
    traj = read_log(args.log).require_trajectory()
    if Path(args.out).resolve() == Path(args.log).resolve():
        raise InputError(f"--out {args.out}: must differ from the input log")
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
    summary = {"scenario": scenario.id, "out": args.out, "samples": len(faulty)}
    write_json(args.json, summary | {"faults": faulty.meta["scenario"]["faults"], "errors": errors})
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    """A grid of scenarios over fault-free demonstrations, in parallel worker processes."""
    with cluster_from_args(args) as cluster:
        result = campaign_run(args.campaign, args.out, args.workers, args.overwrite, cluster)
    write_json(args.json, result["totals"] | {"seconds": result["seconds"]})
    return 0


def campaign_run(
    path: str | Path,
    out: str | Path,
    workers: int = 1,
    overwrite: bool = False,
    cluster: Cluster | None = None,
) -> dict:
    """Run the campaign file into `out` (see `prepare_out`; a folder holding an earlier
    run's manifest resumes it), print its summary once; returns campaign.json's content plus
    the seconds it took."""
    campaign = load_campaign(path)
    resume = not overwrite and Path(out, MANIFEST).is_file()
    folder = Path(out) if resume else prepare_out(out, CAMPAIGN_OWNS, overwrite)
    t0 = time.perf_counter()
    result = run_campaign(campaign, folder, workers=workers, cluster=cluster)
    seconds = time.perf_counter() - t0
    print(summary_markdown(result), end="")
    print(
        f"wrote {len(result['runs'])} logs, campaign.json and summary.md to {out} "
        f"in {seconds:.1f} s ({f'cluster {cluster.spec}' if cluster else f'{workers} workers'})"
    )
    return result | {"seconds": seconds}
