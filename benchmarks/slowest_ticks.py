"""Which model-tick samples of `MonitorStream.step` are the slowest, on-CPU, and where.

The bench's `max_tick` is the slowest tick sample of one pass over its 60 s log; this script
lists the slowest few per pass (sample index, tick number, the gesture before and at it), so
one can tell a stream's first sample (start-up: empty rings, first calls) from a cold tick
in the steady state.

    .venv/bin/python benchmarks/slowest_ticks.py            # the bench's log, quick models
    .venv/bin/python benchmarks/slowest_ticks.py --top 5 --passes 3
"""

from __future__ import annotations

import argparse

import numpy as np

from twin.cli.bench import bench_log
from twin.cli.bench_stages import BenchOptions, samples_of, set_threads, time_calls, train_models


def slowest(m, ss, top: int) -> list[str]:
    """One pass (after a 300-sample warm-up on another stream): the `top` slowest ticks."""
    warm = m.stream("fast")
    for s in ss[:300]:
        warm.step(s)
    ms = m.stream("fast")
    outs = []
    _, cpu = time_calls(lambda s: outs.append(ms.step(s)), [(s,) for s in ss])
    idx = np.flatnonzero([o.tick for o in outs])
    lines = []
    for i in idx[np.argsort(cpu[idx])[::-1][:top]]:
        k = int(np.searchsorted(idx, i))
        before = outs[idx[k - 1]].gesture if k else "-"
        lines.append(
            f"  sample {i:6d}  tick {k:5d}  {cpu[i]:7.0f} µs  {before} -> {outs[i].gesture}"
        )
    rest = cpu[idx[1:]]
    lines.append(
        f"  ticks: p50 {np.median(cpu[idx]):.0f}, p99 {np.percentile(cpu[idx], 99):.0f}, "
        f"max {cpu[idx].max():.0f} µs; without the stream's first sample max {rest.max():.0f}"
    )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=8, help="ticks listed per pass (default: 8)")
    ap.add_argument("--passes", type=int, default=2, help="passes over the log (default: 2)")
    args = ap.parse_args(argv)
    set_threads(1)
    rec, fit = bench_log(60.0, 0)
    m = train_models([fit], BenchOptions(context_epochs=1, detector_epochs=1)).monitor("hybrid")
    ss = samples_of(rec)
    for p in range(args.passes):
        print(f"pass {p + 1} (on-CPU µs of the tick samples):")
        print("\n".join(slowest(m, ss, args.top)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
