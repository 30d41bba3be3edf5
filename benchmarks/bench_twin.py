"""Benchmark of the twin: streaming step and batch run for two Raven II arms, and IK.

Run: `.venv/bin/python benchmarks/bench_twin.py [--samples 20000] [--json out.json]`.
One thread; numbers are µs per two-arm sample (step) and samples per second (run).
Targets (issue 2, this 2-core machine): step <= 20 µs median, batch >= 200,000 samples/s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import robots
from twin import ArmJoints, Trajectory, Twin
from twin.ik import IK

ARMS = {"left": "raven2_left", "right": "raven2_right"}


def demo_trajectory(n: int, rate: float = 1000.0) -> Trajectory:
    t = np.arange(n) / rate
    arms = {}
    for k, (arm, name) in enumerate(ARMS.items()):
        r = robots.load(name)
        mid, half = (r.lower + r.upper) / 2, (r.upper - r.lower) / 4
        q = mid + half * np.sin(2 * np.pi * 0.2 * t[:, None] + np.arange(6) + k)
        arms[arm] = ArmJoints(name, q, 0.4 + 0.3 * np.sin(t))
    return Trajectory(t, arms)


def bench_step(traj: Trajectory) -> np.ndarray:
    twin = Twin.for_trajectory(traj).stream()
    qs = {a: j.q for a, j in traj.arms.items()}
    jaws = {a: j.jaw for a, j in traj.arms.items()}
    lat = np.empty(len(traj))
    clock = time.perf_counter_ns
    for i, t in enumerate(traj.t):
        q_i = {a: q[i] for a, q in qs.items()}
        jaw_i = {a: j[i] for a, j in jaws.items()}
        t0 = clock()
        twin.step(t, q_i, jaw_i)
        lat[i] = clock() - t0
    return lat / 1e3


def bench_run(traj: Trajectory, repeats: int = 5) -> float:
    twin = Twin.for_trajectory(traj)
    twin.run(traj)  # warm-up: compiles the chains
    best = min(_timed(lambda: twin.run(traj)) for _ in range(repeats))
    return len(traj) / best


def _timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def bench_ik(n: int = 500, seed: int = 0) -> dict:
    robot = robots.load("raven2_left")
    ik = IK(robot)
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    iters, times, ok = [], [], 0
    for _ in range(n):
        q0 = robot.lower + span * (0.1 + 0.8 * rng.random(6))
        goal = np.clip(q0 + rng.normal(0, 0.02, 6) * span, robot.lower, robot.upper)
        T = robot.tool_pose(goal)
        t0 = time.perf_counter()
        res = ik.solve(T, q0)
        times.append(time.perf_counter() - t0)
        iters.append(res.iterations)
        ok += res.success
    return {
        "converged": ok / n,
        "iterations_median": float(np.median(iters)),
        "time_us_median": float(np.median(times) * 1e6),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    traj = demo_trajectory(args.samples)
    lat = bench_step(traj)
    res = {
        "twin_step_us": {
            "p50": float(np.median(lat)),
            "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()),
        },
        "twin_run_samples_per_s": bench_run(traj),
        "ik": bench_ik(),
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform()},
    }
    s = res["twin_step_us"]
    print(
        f"twin step, 2 arms ({args.samples} samples): median {s['p50']:.1f} µs, "
        f"p99 {s['p99']:.1f} µs, max {s['max']:.0f} µs"
    )
    print(f"twin run (batch), 2 arms: {res['twin_run_samples_per_s']:,.0f} samples/s")
    ik = res["ik"]
    print(
        f"IK (raven2_left, targets near the start): {ik['converged']:.1%} converged, "
        f"median {ik['iterations_median']:.0f} iterations, {ik['time_us_median']:.0f} µs"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
