"""Soak test: a long two-arm 1 kHz replay through the full monitor, with MCAP output.

A simulated Raven II Block Transfer demonstration of `--minutes` (default 10) at 1 kHz, with a
grasper fault, is written as a log; a tiny monitor (gesture classifier, Markov prior, error
detectors, envelope: setup hybrid) is trained on three short 1 kHz demonstrations; then
`twin replay LOG --models M --fast --out OUT.mcap` runs in this process (viz.loops.replay_loop, the
CLI's own path) while a thread samples this process's RSS every second. Checked:

- no sample lost: the output's /robot/joint_states count and timestamps equal the input's;
- memory flat: the RSS in the last fifth of the replay against the RSS after its first
  fifth (warm-up), in MiB; failed when it grew by more than `--max-growth-mib` (default 50).

    nice .venv/bin/python benchmarks/soak.py [--minutes 10] [--json out.json]

Exit status 1 when a check fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from monitors.learn.model_folder import save_bundle
from monitors.learn.recording import from_trajectory
from monitors.learn.train import TrainConfig, train
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from twin.logs import read_log, write_trajectory
from viz.loops.replay_loop import LogSource, Replay, ReplayWriter, model_monitor

ROOT = Path(__file__).resolve().parents[1]
RATE = 1000.0


def build(folder: Path, minutes: float) -> tuple[Path, Path]:
    """The long faulty log and a tiny model folder trained on short demos."""
    scn = load_scenario(ROOT / "scenarios/library/grasper_g5.yaml")
    long = simulate_demo("raven2", 1, 1, demo_rng(0, 1, 1), RATE, duration_s=minutes * 60, seed=0)
    log = folder / "long.mcap"
    write_trajectory(log, label(inject(long, scn, np.random.default_rng(0))))
    short = []
    for k, (s, trial) in enumerate(((1, 2), (2, 1), (2, 2))):
        d = simulate_demo("raven2", s, trial, demo_rng(0, s, trial), RATE, duration_s=12.0, seed=0)
        short.append(label(d))
        short.append(label(inject(d, scn, np.random.default_rng(k + 1))))
    recs = [from_trajectory(t, f"r{i}") for i, t in enumerate(short)]
    cfg = TrainConfig(size="tiny", context_epochs=2, detector_epochs=1, progress=False)
    bundle = train(recs[:4], recs[4:], cfg)
    models = folder / "models"
    save_bundle(bundle, models)
    return log, models


class RssSampler(threading.Thread):
    """This process's RSS (MiB) every `period` s, with the replay's progress beside it."""

    def __init__(self, replay: Replay, period: float = 1.0) -> None:
        super().__init__(daemon=True)
        self.replay, self.period = replay, period
        self.samples: list[tuple[float, int, float]] = []  # (wall s, processed, RSS MiB)
        self._halt = threading.Event()
        self._proc = psutil.Process()

    def run(self) -> None:
        t0 = time.perf_counter()
        while not self._halt.wait(self.period):
            rss = self._proc.memory_info().rss / 2**20
            self.samples.append((time.perf_counter() - t0, self.replay.processed, rss))

    def stop(self) -> None:
        self._halt.set()
        self.join()


def soak(minutes: float, max_growth_mib: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        log, models = build(Path(tmp), minutes)
        build_s = time.perf_counter() - t0
        source = LogSource.open(log)
        monitor = model_monitor(models, "hybrid", source, "fast")
        out = Path(tmp) / "out.mcap"
        writer = ReplayWriter(out, source, monitor)
        replay = Replay(source, monitor, fast=True, writer=writer)
        sampler = RssSampler(replay)
        sampler.start()
        t1 = time.perf_counter()
        result = replay.run()
        wall = time.perf_counter() - t1
        sampler.stop()
        got = read_log(out)
        t_in, t_out = source.t, got.t
        n = len(t_in)
        rss = np.array([s[2] for s in sampler.samples])
        done = np.array([s[1] for s in sampler.samples])
        warm = rss[(done >= n / 5) & (done < 2 * n / 5)]
        late = rss[done >= 4 * n / 5]
        growth = float(np.median(late) - np.median(warm)) if len(warm) and len(late) else None
        res = {
            "minutes": minutes,
            "samples_in": int(n),
            "samples_out": int(got.topics.get("/robot/joint_states", 0)),
            "timestamps_equal": bool(len(t_out) == n and np.array_equal(t_in, t_out)),
            "complete": bool(result.complete),
            "alarms": len(result.alarms),
            "setup": monitor.config.setup,
            "replay_wall_s": wall,
            "build_s": build_s,
            "us_per_sample": wall / n * 1e6,
            "rss_mib_start": float(rss[0]) if len(rss) else None,
            "rss_mib_after_warmup": float(np.median(warm)) if len(warm) else None,
            "rss_mib_last_fifth": float(np.median(late)) if len(late) else None,
            "rss_mib_max": float(rss.max()) if len(rss) else None,
            "rss_growth_mib": growth,
            "rss_samples": len(rss),
        }
        res["ok"] = bool(
            res["timestamps_equal"]
            and res["samples_out"] == n
            and res["complete"]
            and growth is not None
            and growth <= max_growth_mib
        )
        return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the replayed log")
    ap.add_argument("--max-growth-mib", type=float, default=50.0, help="allowed RSS growth")
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args(argv)
    res = soak(args.minutes, args.max_growth_mib)
    print(json.dumps(res, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
