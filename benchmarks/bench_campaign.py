"""Benchmark: wall time of the paper-sized campaign (651 runs over 20 demonstrations, 1 kHz).

Runs `scenarios/library/paper_grid.yaml` (or another campaign) through the same code path as
`twin campaign`, logs included, and prints the wall time, the load average before and after
(other processes on the machine slow it down) and the totals. Not a test.

    .venv/bin/python benchmarks/bench_campaign.py --out /tmp/bench_campaign --workers 2
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

from scenarios.campaign import load_campaign, run_campaign, summary_markdown


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default="scenarios/library/paper_grid.yaml")
    ap.add_argument("--out", required=True, help="output folder (one MCAP per run)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rate", type=float, help="override the demonstrations' rate (Hz)")
    ap.add_argument("--no-logs", action="store_true", help="skip writing the MCAP logs")
    args = ap.parse_args()
    campaign = load_campaign(args.campaign)
    if args.rate:
        campaign = replace(campaign, demos=replace(campaign.demos, rate_hz=args.rate))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    result = run_campaign(campaign, None if args.no_logs else args.out, workers=args.workers)
    seconds = time.perf_counter() - t0
    print(summary_markdown(result))
    print(
        f"{len(result['runs'])} runs, {args.workers} workers, {campaign.demos.rate_hz:g} Hz: "
        f"{seconds:.1f} s wall ({seconds / 60:.1f} min); "
        f"load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f} (1 min), "
        f"{os.cpu_count()} CPUs"
    )


if __name__ == "__main__":
    main()
