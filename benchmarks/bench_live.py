"""CPU cost per sample of the live monitor's stages, in one process, without the network:
CDR encoding of the CRTK JointStates (what a robot's publisher pays), their decoding (what the
subscriber pays), conversion + online pairing, and `MonitorStream.step` (envelope only).

    .venv/bin/python benchmarks/bench_live.py LOG.mcap [--arms PSM1=left,PSM2=right]

Prints microseconds per sample for each stage and their sum: the sustainable input rate on
one idle core is about 1e6 / sum. docs/live.md quotes the figures.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from twin.logs import read_log
from twin.ros.bag import parse_arms
from twin.ros.bag_io import joint_columns
from twin.ros.dds import JointState, joint_state
from twin.ros.ros2_client import Msg, Pairer, arm_robots
from viz.loops.live_loop import LiveSource
from viz.loops.replay_loop import envelope_monitor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a joint-level project log (MCAP)")
    ap.add_argument("--arms", default="PSM1=left,PSM2=right", help="NS=ARM,...")
    ap.add_argument("--samples", type=int, default=3000, help="samples to time")
    args = ap.parse_args()
    traj = read_log(args.log).trajectory
    arms = tuple(parse_arms(args.arms).values())
    robot = "raven2" if traj.arms[arms[0]].robot.startswith("raven2") else "dvrk_psm"
    robots_by_arm = arm_robots(robot, arms)
    import robots

    names = {a: list(robots.load(r).joint_names) for a, r in robots_by_arm.items()}
    n = min(args.samples, len(traj.t))
    ns = (np.asarray(traj.t[:n]) * 1e9).astype(np.int64)
    timings = {}

    c0 = time.perf_counter()
    raw = []
    for i in range(n):
        for a in arms:
            raw.append((a, "js", joint_state(ns[i], names[a], traj.arms[a].q[i]).serialize()))
            raw.append((a, "jaw", joint_state(ns[i], ["jaw"], [traj.arms[a].jaw[i]]).serialize()))
    timings["encode (publisher)"] = time.perf_counter() - c0

    c0 = time.perf_counter()
    msgs = [(a, k, JointState.deserialize(b)) for a, k, b in raw]
    timings["decode (subscriber)"] = time.perf_counter() - c0

    rob = {a: robots.load(r) for a, r in robots_by_arm.items()}
    cols = {a: joint_columns(names[a], rob[a], "bench") for a in arms}
    pairer = Pairer(arms, {(a, "jaw") for a in arms})
    c0 = time.perf_counter()
    paired = []
    for a, k, m in msgs:
        pos = np.asarray(m.position, dtype=float)
        v = float(pos[0]) if k == "jaw" else pos[cols[a]]
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        paired += pairer.push(Msg(a, k, stamp, v, time.perf_counter()))
    paired += pairer.flush()
    timings["convert + pair"] = time.perf_counter() - c0

    src = LiveSource(Path("bench"), robots_by_arm, arms, float(traj.meta.get("rate_hz", 1000)))
    stream = envelope_monitor(src).stream()
    from monitors.monitor import Sample

    c0 = time.perf_counter()
    t0 = paired[0].stamp
    for p in paired:
        stream.step(Sample((p.stamp - t0) * 1e-9, q=p.q, jaw=p.jaw))
    timings["MonitorStream.step"] = time.perf_counter() - c0

    print(f"{args.log}: {n} samples, {len(arms)} arms, {len(paired)} paired")
    total = 0.0
    for k, v in timings.items():
        us = v / n * 1e6
        total += us if k != "encode (publisher)" else 0.0
        print(f"  {k:22s} {us:8.1f} us/sample")
    print(f"  monitor side total     {total:8.1f} us/sample (~{1e6 / total:.0f} samples/s)")


if __name__ == "__main__":
    main()
