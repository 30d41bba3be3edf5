"""How fast a 1 kHz two-arm log is read (`read_log`, messages per second) and replayed
(`twin replay --fast --out`, envelope only, x real time), on a simulated Raven II Block
Transfer demo written by `write_trajectory` (the default encoding, and JSON for comparison).

    .venv/bin/python benchmarks/bench_log_read.py [--duration 26.5] [--repeat 5]
"""

from __future__ import annotations

import argparse
import inspect
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.block_transfer import simulate_demo
from twin.logs import read_log, write_trajectory


def best(fn, repeat: int) -> tuple[float, float]:
    """Best (wall seconds, CPU seconds of this process) of `repeat` runs (CPU time counts
    less of the other load on a shared machine)."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def replay_fast(log: Path, d: Path) -> tuple[float, float]:
    """x real time of `twin replay LOG --fast --out OUT` (no models: envelope rules): log
    seconds / wall seconds of the replay loop (its --json summary), and log seconds / CPU
    seconds of the whole command (start-up included, every thread)."""
    js = d / "replay.json"
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(log), "--fast", "--quiet"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([*cmd, "--out", str(d / "out.mcap"), "--json", str(js)], check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    s = json.loads(js.read_text())
    return s["log_s"] / s["wall_s"], s["log_s"] / cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=26.5)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--replays", type=int, default=2, help="replay runs (best kept)")
    args = ap.parse_args()
    demo = simulate_demo(
        "raven2", 1, 1, np.random.default_rng(0), rate_hz=1000.0, duration_s=args.duration
    )
    encodings = ["default"]
    if "encoding" in inspect.signature(write_trajectory).parameters:
        encodings.append("json")
    with tempfile.TemporaryDirectory() as d:
        for enc in encodings:
            path = Path(d) / f"{enc}.mcap"
            kw = {} if enc == "default" else {"encoding": enc}
            w, _ = best(lambda p=path, k=kw: write_trajectory(p, demo, **k), 2)
            log = read_log(path)
            n = sum(log.topics.values())
            r, rc = best(lambda p=path: read_log(p), args.repeat)
            print(
                f"{enc:8s} {n} messages, {path.stat().st_size / 1e6:.2f} MB: "
                f"write_trajectory {w * 1e3:.0f} ms; read_log {r * 1e3:.1f} ms wall = "
                f"{n / r / 1e6:.2f} M msg/s, {rc * 1e3:.1f} ms CPU = {n / rc / 1e6:.2f} M msg/s"
            )
            runs = [replay_fast(path, Path(d)) for _ in range(args.replays)]
            x, xc = max(a for a, _ in runs), max(b for _, b in runs)
            print(
                f"{enc:8s} replay --fast --out (envelope only): {x:.1f}x real time (wall), "
                f"{xc:.1f}x per CPU-second (whole command)"
            )


if __name__ == "__main__":
    main()
