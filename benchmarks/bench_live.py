"""CPU cost per sample of the live monitor's stages, in one process, without the network:
CDR encoding of the CRTK JointStates (what a robot's publisher pays), their decoding in bulk
(`CdrJointStates`, what the subscriber pays per sample when a wake-up brings 8 messages),
conversion + online pairing, `MonitorStream.step` (envelope only), and on ROS 1 the bulk
decoding + conversion of Raven II `ravenstate` frames (`Ros1Subscriber`'s path).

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
from twin.ros.dds import CdrJointStates, joint_state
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
    msgs = []
    batch = 4 * len(arms) * 2  # messages per wake-up: a few samples' worth
    for b0 in range(0, len(raw), batch):
        group = raw[b0 : b0 + batch]
        for a in arms:
            for k in ("js", "jaw"):
                rows = [r for aa, kk, r in group if aa == a and kk == k]
                block = np.frombuffer(b"".join(rows), np.uint8).reshape(len(rows), -1)
                lay = CdrJointStates(rows[0])
                stamps, pos = lay.read(block)
                msgs += [(a, k, st, p) for st, p in zip(stamps, pos, strict=True)]
    msgs.sort(key=lambda m: m[2])
    timings["decode in bulk (subscriber)"] = time.perf_counter() - c0

    rob = {a: robots.load(r) for a, r in robots_by_arm.items()}
    cols = {a: joint_columns(names[a], rob[a], "bench") for a in arms}
    pairer = Pairer(arms, {(a, "jaw") for a in arms})
    c0 = time.perf_counter()
    paired = []
    for a, k, stamp, pos in msgs:
        v = float(pos[0]) if k == "jaw" else pos[cols[a]]
        paired += pairer.push(Msg(a, k, int(stamp), v, time.perf_counter()))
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

    if robot == "raven2":
        timings["ROS 1 ravenstate decode"] = _ravenstate(traj, n)
    print(f"{args.log}: {n} samples, {len(arms)} arms, {len(paired)} paired")
    total = 0.0
    for k, v in timings.items():
        us = v / n * 1e6
        total += us if k not in ("encode (publisher)", "ROS 1 ravenstate decode") else 0.0
        print(f"  {k:22s} {us:8.1f} us/sample")
    print(f"  monitor side total     {total:8.1f} us/sample (~{1e6 / total:.0f} samples/s)")


def _ravenstate(traj, n: int) -> float:
    """Seconds to split, decode and convert n ravenstate frames, 8 per wake-up."""
    from twin.ros import messages as M
    from twin.ros.bag import RAVEN_FIELDS, raven_arm
    from twin.ros.ros1_client import raven_rows
    from twin.ros.ros1_decode import FixedLayout, split_frames

    store = M.typestore(1, M.RAVEN_VARIANTS[0])
    rows = raven_rows(traj, {"gold": "left", "green": "right"}, store)[:n]
    lay = FixedLayout(store, M.RAVEN_TYPE, 0)
    data = rows.tobytes()
    step = 8 * lay.dtype.itemsize
    c0 = time.perf_counter()
    for b0 in range(0, len(data), step):
        blocks, _ = split_frames(bytearray(data[b0 : b0 + step]))
        for block in blocks:
            r = lay.rows(block)
            field = {k: r[k].astype(float) for k in RAVEN_FIELDS}
            for arm in (0, 1):
                raven_arm(field, arm)
    return time.perf_counter() - c0


if __name__ == "__main__":
    main()
