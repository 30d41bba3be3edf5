"""On-CPU cost per sample of the live ROS 1 path for Raven II, without the network: a log's
`ravenstate` frames (as `--source replay:LOG --ros1 --robot raven2` encodes them), one frame
per wake-up as they arrive at 1 kHz, through `Ros1Subscriber.take` (split, decode, convert)
and `LiveMonitor._step` (pairing, `MonitorStream.step` with pose and setpoint, alarms): the
objects `twin monitor --source ros1 --robot raven2 --rate 1000` runs. docs/live.md quotes it.

    .venv/bin/python benchmarks/live_ros1_path.py LOG.mcap [--profile N]

Prints per-sample wall and on-CPU (thread) time of both parts, the slowest samples, and with
`--profile N` a cProfile of the first N samples (cumulative).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from pathlib import Path

import numpy as np

from twin.logs import read_log
from twin.ros import messages as M
from twin.ros.ros1_client import Ros1Subscriber, definition, raven_rows
from twin.ros.ros1_wire import Subscription
from viz.loops.live_loop import LiveMonitor, LiveSource
from viz.loops.replay_loop import envelope_monitor

ARMS = {"gold": "left", "green": "right"}
ROBOTS = {"left": "raven2_left", "right": "raven2_right"}


class _Node:
    """What `Ros1Subscriber` uses of a node, without a master."""

    def subscribe(self, topic: str, msgtype: str, md5sum: str = "*", start: bool = True):
        return Subscription(self, topic, msgtype, md5sum)

    def register(self, sub) -> None:
        pass

    def poll(self, timeout_s: float) -> None:
        pass

    def close(self) -> None:
        pass


class _Null:
    def publish(self, obj: dict) -> None:
        pass


def _loop(sub: Ros1Subscriber) -> LiveMonitor:
    meta = {"robot": "raven2", "task": "", "rate_hz": 1000.0, "source": "bench"}
    src = LiveSource(Path("ros1:bench"), ROBOTS, ("left", "right"), 1000.0, meta)
    loop = LiveMonitor(envelope_monitor(src), sub, _Null(), _Null(), src)
    loop.warm()
    return loop


def _feed(loop: LiveMonitor, inbox, frame: bytes) -> tuple[float, float, float]:
    c0, k0 = time.perf_counter(), time.thread_time()
    inbox.append((0, frame, c0))
    msgs = loop.sub.take()
    c1 = time.perf_counter()
    for m in msgs:
        for p in loop.pairer.push_sample(m):
            loop._step(p)
    c2 = time.perf_counter()
    if c2 >= loop._next_status:
        loop._heartbeat(c2)
    return (c1 - c0) * 1e6, (c2 - c1) * 1e6, (time.thread_time() - k0) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", help="a two-arm Raven II project log (MCAP)")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile N samples")
    args = ap.parse_args()
    traj = read_log(args.log).trajectory
    store = M.typestore(1, M.RAVEN_VARIANTS[0])
    rows = raven_rows(traj, ARMS, store)
    ns = (1_700_000_000 * 10**9 + np.round(np.asarray(traj.t) * 1e9)).astype(np.int64)
    rows["hdr"]["stamp"]["sec"], rows["hdr"]["stamp"]["nanosec"] = divmod(ns, 10**9)
    frames = [rows[i : i + 1].tobytes() for i in range(len(rows))]  # length-prefixed frames
    sub = Ros1Subscriber(_Node(), ARMS, ROBOTS)
    wire = sub._inputs[("*", "raven")][0].sub
    text, md5 = definition(store, M.RAVEN_TYPE)
    wire.headers[0] = {"md5sum": md5, "message_definition": text}
    loop = _loop(sub)
    t = np.array([_feed(loop, wire.inbox, f) for f in frames])
    take, step, cpu = t.T
    total = take + step

    def q(x: np.ndarray) -> str:
        return f"p50 {np.median(x):.0f} / p99 {np.percentile(x, 99):.0f} / max {x.max():.0f} us"

    print(f"{args.log}: {len(frames)} samples (1 frame per wake-up)")
    print(f"  take (split + decode + convert), wall: {q(take)}")
    print(f"  _step (pair + monitor + alarms), wall: {q(step)}")
    print(f"  both, wall: {q(total)}; on-CPU: {q(cpu)}")
    top = sorted(np.argsort(total)[::-1][:8].tolist())
    print("  slowest (sample: take, _step, on-CPU us):",
          ", ".join(f"{i}: {take[i]:.0f}, {step[i]:.0f}, {cpu[i]:.0f}" for i in top))  # fmt: skip
    if args.profile:
        loop = _loop(sub)
        pr = cProfile.Profile()
        pr.enable()
        for f in frames[: args.profile]:
            _feed(loop, wire.inbox, f)
        pr.disable()
        pstats.Stats(pr).sort_stats("cumulative").print_stats(25)


if __name__ == "__main__":
    main()
