"""Throughput of `twin import-rosbag` (read, convert, check the robot, write the log).

Bags are written first with the test suite's writers (tests/test_rosbag.py): a Raven II
ROS 1 bag at 1 kHz (both arms, uw_kinetic raven_state) and a dVRK PSM ROS 1 bag at ~100 Hz (joints,
jaw, setpoints, measured_cp). Rates are samples per CPU-second of this process
(`time.process_time`), best of --repeat runs; wall-clock alongside.

    .venv/bin/python benchmarks/bench_rosbag.py [--raven-s 10] [--psm-s 60] [--repeat 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import test_rosbag as T  # noqa: E402

from twin.cli import rosbag as cli_rosbag  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--raven-s", type=float, default=10.0)
    ap.add_argument("--psm-s", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        bags = {
            "raven2 ros1 1 kHz": T.raven_bag(
                d / "raven", "ros1", "uw_kinetic", seconds=args.raven_s
            )[0],
            "dvrk_psm ros1 100 Hz": T.dvrk_bag(d / "psm", "ros1", seconds=args.psm_s, jaw=True)[0],
        }
        for name, bag in bags.items():
            best = None
            for _ in range(args.repeat):
                c0, w0 = time.process_time(), time.perf_counter()
                result = cli_rosbag.import_rosbag(bag, d / "out.mcap")
                cpu, wall = time.process_time() - c0, time.perf_counter() - w0
                best = min(best or (cpu, wall), (cpu, wall))
            n = result["samples"]
            print(
                f"{name}: {n} samples, {n / best[0]:,.0f} samples/CPU-s "
                f"({best[0]:.2f} CPU-s, {best[1]:.2f} s wall)"
            )


if __name__ == "__main__":
    main()
