"""The replay's own cost per sample, without the monitor: `LogSource.open` + `Replay(fast=True)`
(+ `ReplayWriter` to MCAP) + close, with the monitor stream's outputs computed beforehand
(its `step` hands them back, ~0.1 µs), so what is timed is the replay's reading, loop and
writing only. On-CPU time of the main thread (`thread_time`: the output's writer thread
compresses and writes on another core) and wall time, best of --repeat, without and with
the output file. The envelope-only monitor is used (the outputs' content does not change
the cost; context messages at model ticks add ~0.2 µs per sample with a model).

    .venv/bin/python benchmarks/replay_share.py LOG.mcap [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from viz.loops.replay_loop import LogSource, Replay, ReplayWriter, StatusLine, envelope_monitor


class _Canned:
    """A monitor stream that returns outputs computed before (the replay's `_stream`)."""

    def __init__(self, outs: list) -> None:
        self._it = iter(outs)
        self.events: list = []

    def step(self, _sample) -> object:
        return next(self._it)


def once(log: Path, monitor, out: Path | None) -> tuple[float, float, float, int]:
    """(open, loop + close) on-CPU seconds of the main thread, wall seconds, samples."""
    c0, w0 = time.thread_time(), time.perf_counter()
    source = LogSource.open(log)
    c1 = time.thread_time()
    writer = ReplayWriter(out, source, monitor) if out else None
    run = Replay(source, monitor, fast=True, writer=writer, status=StatusLine(enabled=False))
    run.run(linger=0.0)
    return c1 - c0, time.thread_time() - c1, time.perf_counter() - w0, run.processed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path, help="a joint-level MCAP log (e.g. from twin simulate)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case (best is printed)")
    args = ap.parse_args()
    source = LogSource.open(args.log)
    monitor = envelope_monitor(source)
    stream = monitor.stream()
    outs = [stream.step(s) for _, s in source.samples()]
    monitor.stream = lambda: _Canned(outs)  # every replay below gets the same outputs
    with tempfile.TemporaryDirectory() as tmp:
        for out in (None, Path(tmp) / "out.mcap"):
            best = min(
                (once(args.log, monitor, out) for _ in range(args.repeat)),
                key=lambda r: r[0] + r[1],
            )
            o, loop, wall, n = best
            print(
                f"{'with output' if out else 'no output  '}: open {o / n * 1e6:5.1f} + loop/close "
                f"{loop / n * 1e6:5.1f} = {(o + loop) / n * 1e6:5.1f} us/sample on-CPU (main "
                f"thread), wall {wall / n * 1e6:5.1f} us/sample (best of {args.repeat})"
            )


if __name__ == "__main__":
    main()
