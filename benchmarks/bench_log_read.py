"""How fast a 1 kHz two-arm log is read (`read_log`, messages per second) and replayed
(`twin replay --fast --out`, envelope only, x real time), on a simulated Raven II Block
Transfer demo written by `write_trajectory` (the default encoding, and JSON for comparison).

    .venv/bin/python benchmarks/bench_log_read.py [--duration 26.5] [--repeat 5]
"""

from __future__ import annotations

import argparse
import inspect
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scenarios.block_transfer import simulate_demo
from twin.logs import read_log, write_trajectory


def best(fn, repeat: int) -> float:
    """Best wall seconds of `repeat` runs."""
    out = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def replay_fast(log: Path, d: Path) -> float:
    """x real time of `twin replay LOG --fast --out OUT` (no models: envelope rules), from
    its --json summary (log seconds / wall seconds of the replay loop)."""
    js = d / "replay.json"
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(log), "--fast", "--quiet"]
    subprocess.run([*cmd, "--out", str(d / "out.mcap"), "--json", str(js)], check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    s = json.loads(js.read_text())
    return s["log_s"] / s["wall_s"]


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
            w = best(lambda p=path, k=kw: write_trajectory(p, demo, **k), 2)
            log = read_log(path)
            n = sum(log.topics.values())
            r = best(lambda p=path: read_log(p), args.repeat)
            print(
                f"{enc:8s} {n} messages, {path.stat().st_size / 1e6:.2f} MB: "
                f"write_trajectory {w * 1e3:.0f} ms; read_log {r * 1e3:.1f} ms = "
                f"{n / r / 1e6:.2f} M msg/s"
            )
            x = max(replay_fast(path, Path(d)) for _ in range(args.replays))
            print(f"{enc:8s} replay --fast --out (envelope only): {x:.1f}x real time")


if __name__ == "__main__":
    main()
