"""Benchmark: the paper-grid campaign on Dask (LocalCluster of 1 and 2 workers, and a scheduler
with two workers started as separate processes) next to the forked pool, plus the overhead
per task (no-op tasks). Not a test; prints one table row per setup.

    .venv/bin/python benchmarks/bench_cluster.py --out /tmp/bench_cluster --runs 60

`--runs N` takes the first N runs of the grid (the same runs as the full 651: run k depends
only on k), `--runs 0` all 651. Every setup writes its logs to a fresh folder under --out.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from scenarios.campaign import load_campaign, run_campaign
from twin.cluster import map_tasks, open_cluster

ROOT = Path(__file__).resolve().parent.parent


def noop(item: int) -> int:
    return item


def _timed_campaign(campaign, out: Path, **kw) -> float:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    run_campaign(campaign, out, progress=False, **kw)
    return time.perf_counter() - t0


def _overhead(cluster, n: int) -> float:
    map_tasks(noop, list(range(20)), cluster=cluster)  # warm: the function reaches workers
    t0 = time.perf_counter()
    map_tasks(noop, list(range(n)), cluster=cluster)
    return (time.perf_counter() - t0) / n


def _start_external(workers: int, log: Path) -> tuple[str, list[subprocess.Popen]]:
    """`dask scheduler` and `dask worker` processes on 127.0.0.1, as on a cluster (their log
    lines go to `log`)."""
    dask = str(Path(sys.executable).parent / "dask")
    env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    sfile = Path(tempfile.mkdtemp(prefix="bench-sched-")) / "scheduler.json"
    sched = [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
    log.parent.mkdir(parents=True, exist_ok=True)
    sink = open(log, "a")  # noqa: SIM115 - the processes keep it open until they end
    run = dict(env=env, stdout=sink, stderr=subprocess.STDOUT)
    procs = [subprocess.Popen([*sched, "--scheduler-file", str(sfile)], **run)]
    deadline = time.monotonic() + 60
    while not sfile.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(0.5)  # the file is written whole before the scheduler serves; be safe
    address = json.loads(sfile.read_text())["address"]
    for _ in range(workers):
        cmd = [dask, "worker", address, "--host", "127.0.0.1", "--nworkers", "1"]
        procs.append(subprocess.Popen([*cmd, "--nthreads", "1", "--no-dashboard"], **run))
    return address, procs


def _wait_workers(cluster, n: int) -> None:
    cluster.client.wait_for_workers(n, timeout=120)


HEAD = "| setup | wall (s) | s per run | overhead per no-op task (ms) |\n|---|---|---|---|"


class _Rows:
    """Table rows, each also printed (flushed) as soon as it is measured."""

    def __init__(self, n_runs: int) -> None:
        self.n_runs, self.lines = n_runs, []
        print(HEAD, flush=True)

    def append(self, row: tuple) -> None:
        name, s, *ov = row
        o = f"{ov[0] * 1e3:.2f}" if ov else "-"
        self.lines.append(f"| {name} | {s:.1f} | {s / self.n_runs:.2f} | {o} |")
        print(self.lines[-1], f"(load {os.getloadavg()[0]:.2f})", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default="scenarios/library/paper_grid.yaml")
    ap.add_argument("--out", required=True, help="a folder for the logs (one per setup)")
    ap.add_argument("--runs", type=int, default=60, help="first N runs (0: all)")
    ap.add_argument("--noop", type=int, default=500, help="no-op tasks for the overhead")
    ap.add_argument("--skip", default="", help="comma list of setups to skip: pool,1,2,ext")
    args = ap.parse_args()
    campaign = load_campaign(args.campaign)
    if args.runs:
        campaign = replace(campaign, runs=args.runs)
    skip = set(args.skip.split(","))
    out = Path(args.out)
    rows = _Rows(args.runs or 651)
    load0 = os.getloadavg()[0]
    if "pool" not in skip:
        rows.append(("forked pool, 2 workers", _timed_campaign(campaign, out / "pool", workers=2)))
    for n in (1, 2):
        if str(n) in skip:
            continue
        with open_cluster(f"local:{n}") as c:
            s = _timed_campaign(campaign, out / f"local{n}", cluster=c)
            rows.append((f"LocalCluster, {n} worker{'s' * (n > 1)}", s, _overhead(c, args.noop)))
    if "ext" not in skip:
        address, procs = _start_external(2, out / "external.log")
        try:
            with open_cluster(address) as c:
                _wait_workers(c, 2)
                s = _timed_campaign(campaign, out / "ext", cluster=c)
                rows.append(("dask scheduler + 2 dask workers", s, _overhead(c, args.noop)))
        finally:
            for p in reversed(procs):
                p.terminate()
            for p in procs:
                p.wait(timeout=30)
    runs = args.runs or "all"
    print(f"\n{runs} runs of {campaign.id}, {campaign.demos.demos} demonstrations at "
          f"{campaign.demos.rate_hz:g} Hz; load average {load0:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after (1 min), {os.cpu_count()} CPUs")  # fmt: skip
    print(HEAD)
    print("\n".join(rows.lines))


if __name__ == "__main__":
    main()
