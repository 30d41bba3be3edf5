"""Real-time performance of the whole monitor: `twin bench` as a script (same flags).

    .venv/bin/python benchmarks/bench_monitor.py [--quick] [--models M] --json out.json

The measurements live in `twin/cli/bench_stages.py` (an installed console script cannot import
benchmarks/); the simulated log and the replay function are wired in `twin/cli/bench.py`. Results
and how to read them: docs/performance.md.
"""

from __future__ import annotations

import sys

from twin.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["bench", *sys.argv[1:]]))
