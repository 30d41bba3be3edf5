"""Throughput of the MCAP joint-state log (twin/logs/): encoders, compression, read paths.

Joint-state messages as the twin writes them: two arms (raven2_left/right) x 6 joints + jaw,
full-precision float64 values. Rates are messages per CPU-second of this one process
(`time.process_time`, so other load on a shared machine counts less), best of --repeat runs;
wall-clock rates are printed alongside. Targets: write >= 50,000/s, read >= 100,000/s.

    .venv/bin/python benchmarks/bench_mcap.py [--n 100000] [--repeat 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import orjson

import robots
from twin import logs as mcap_io
from twin.logs.topics import gc_paused
from twin.types import ArmJoints, Trajectory


def make_trajectory(n: int, rng: np.random.Generator) -> Trajectory:
    arms = {}
    for arm, name in (("left", "raven2_left"), ("right", "raven2_right")):
        r = robots.load(name)
        q = r.lower + (r.upper - r.lower) * rng.random((n, r.nq))
        jaw = r.jaw_lower + (r.jaw_upper - r.jaw_lower) * rng.random(n)
        arms[arm] = ArmJoints(name, q, jaw)
    return Trajectory(np.arange(n) * 1e-3, arms, meta={"robot": "raven2", "rate_hz": 1000})


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best (CPU seconds, wall seconds) over `repeat` runs."""
    best_cpu = best_wall = float("inf")
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return best_cpu, best_wall


def encoder_rows(traj: Trajectory, repeat: int) -> list[dict]:
    """Payload encoders alone (no MCAP): stdlib json vs orjson, per-arm vs columnar layout."""
    n = len(traj)
    t = traj.t.tolist()
    q = {a: j.q.tolist() for a, j in traj.arms.items()}
    jaw = {a: j.jaw.tolist() for a, j in traj.arms.items()}
    robots_ = traj.robots()

    def per_arm(i: int) -> dict:
        return {
            "t": t[i],
            "arms": {a: {"robot": robots_[a], "position": q[a][i], "jaw": jaw[a][i]} for a in q},
        }

    def columnar(i: int) -> dict:
        return {
            "t": t[i],
            "arm": list(q),
            "robot": list(robots_.values()),
            "position": [q[a][i] for a in q],
            "jaw": [jaw[a][i] for a in q],
        }

    rows = []
    for name, layout, dumps in (
        ("stdlib json, per-arm objects", per_arm, lambda m: json.dumps(m).encode()),
        ("orjson, per-arm objects (chosen)", per_arm, orjson.dumps),
        ("orjson, columnar arrays", columnar, orjson.dumps),
    ):
        size = len(dumps(layout(0)))
        cpu, wall = timed(lambda d=dumps, f=layout: [d(f(i)) for i in range(n)], repeat)
        rows.append(
            {
                "case": f"encode: {name}",
                "msgs_per_s": n / cpu,
                "wall_msgs_per_s": n / wall,
                "bytes_per_msg": size,
            }
        )
    blobs = [orjson.dumps(per_arm(i)) for i in range(n)]
    with gc_paused():
        cpu, wall = timed(lambda: [orjson.loads(b) for b in blobs], repeat)
    rows.append(
        {
            "case": "decode: orjson, per-arm objects (GC paused)",
            "msgs_per_s": n / cpu,
            "wall_msgs_per_s": n / wall,
            "bytes_per_msg": len(blobs[0]),
        }
    )
    cpu, wall = timed(lambda: [orjson.loads(b) for b in blobs], repeat)
    rows.append(
        {
            "case": "decode: orjson, per-arm objects (GC on)",
            "msgs_per_s": n / cpu,
            "wall_msgs_per_s": n / wall,
            "bytes_per_msg": len(blobs[0]),
        }
    )
    return rows


def log_rows(traj: Trajectory, repeat: int, folder: Path) -> list[dict]:
    """write_trajectory / read_log / iter_payloads for each chunk compression (the writer
    adds tool poses and /tf at 100 Hz; one zstd row without them, pose_hz=None)."""
    n = len(traj)
    rows = []
    for comp in ("none", "lz4", "zstd"):
        path = folder / f"bench_{comp}.mcap"
        cpu, wall = timed(
            lambda p=path, c=comp: mcap_io.write_trajectory(p, traj, compression=c), repeat
        )
        size = path.stat().st_size
        rows.append(
            {
                "case": f"write_trajectory, {comp}",
                "msgs_per_s": n / cpu,
                "wall_msgs_per_s": n / wall,
                "bytes_per_msg": size / n,
            }
        )
        cpu, wall = timed(lambda p=path: mcap_io.read_log(p), repeat)
        rows.append(
            {
                "case": f"read_log, {comp}",
                "msgs_per_s": n / cpu,
                "wall_msgs_per_s": n / wall,
                "bytes_per_msg": size / n,
            }
        )
    path = folder / "bench_noposes.mcap"
    cpu, wall = timed(lambda: mcap_io.write_trajectory(path, traj, pose_hz=None), repeat)
    rows.append(
        {
            "case": "write_trajectory, zstd, no poses/tf",
            "msgs_per_s": n / cpu,
            "wall_msgs_per_s": n / wall,
            "bytes_per_msg": path.stat().st_size / n,
        }
    )
    path = folder / "bench_zstd.mcap"
    topics = (mcap_io.JOINT_STATES,)
    cpu, wall = timed(lambda: sum(1 for _ in mcap_io.iter_payloads(path, topics)), repeat)
    rows.append(
        {
            "case": "iter_payloads (joint states), zstd",
            "msgs_per_s": n / cpu,
            "wall_msgs_per_s": n / wall,
            "bytes_per_msg": path.stat().st_size / n,
        }
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="joint-state messages")
    ap.add_argument("--repeat", type=int, default=3, help="runs per case (best is kept)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu", type=int, default=None, help="pin to this CPU core")
    ap.add_argument("--json", metavar="PATH", help="write the rows as JSON")
    args = ap.parse_args(argv)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    traj = make_trajectory(args.n, np.random.default_rng(args.seed))
    with tempfile.TemporaryDirectory(prefix="bench_mcap_") as tmp:
        rows = encoder_rows(traj, args.repeat) + log_rows(traj, args.repeat, Path(tmp))
    print(f"{args.n} joint-state messages (2 arms x 6 joints + jaw), best of {args.repeat}")
    print(f"{'case':<46s} {'msg/s (CPU)':>12s} {'msg/s (wall)':>13s} {'B/msg':>7s}")
    for r in rows:
        print(
            f"{r['case']:<46s} {r['msgs_per_s']:>12,.0f} {r['wall_msgs_per_s']:>13,.0f} "
            f"{r['bytes_per_msg']:>7.1f}"
        )
    if args.json:
        meta = {
            "n": args.n,
            "repeat": args.repeat,
            "python": sys.version.split()[0],
            "load_avg": os.getloadavg(),
        }
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
