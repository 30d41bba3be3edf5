"""One context tick of a trained monitor on real JIGSAWS kinematics: features, the gesture
classifier (one model or an ensemble) and the prior, on-CPU µs per tick, one thread.

Issue 14's budget is one context tick <= 200 µs median on one core (docs/performance.md
method: consecutive calls, on-CPU time). `MonitorStream.context_tick` is timed on every model
tick of the given trials, streamed in order as the monitor sees them.

    .venv/bin/twin train $D/Needle_Passing --out np_model          # the preset's ensemble
    .venv/bin/python benchmarks/context_tick.py np_model $D/Needle_Passing --trials 3
    # members of 128 channels, timed with 1, 2 or 3 of them:
    .venv/bin/twin train $D/Needle_Passing --out np128 --context-option channels=128
    .venv/bin/python benchmarks/context_tick.py np128 $D/Needle_Passing --members 2
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from monitors.learn.model_folder import load_bundle
from monitors.types import Sample
from twin.jigsaws.task import read_task


def tick_times(stream, trial, rate_hz: float) -> list[float]:
    """On-CPU µs of `context_tick` at each model tick of one trial (the step's own clock)."""
    kin, out, clock = trial.kinematics, [], -1
    t = kin.t - kin.t[0]
    for i in range(len(t)):
        k = math.floor(t[i] * rate_hz + 1e-9)
        if k <= clock:
            continue
        clock = k
        s = Sample(float(t[i]), kin={a: v[i] for a, v in kin.arms.items()})
        c0 = time.thread_time_ns()
        stream.context_tick(s, s.kin)
        out.append((time.thread_time_ns() - c0) / 1e3)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("models", type=Path, help="a model folder trained on JIGSAWS (twin train)")
    p.add_argument("task_dir", type=Path, help="a JIGSAWS task folder")
    p.add_argument("--trials", type=int, default=3, help="trials to stream (default 3)")
    p.add_argument("--backend", default="fast", help="inference backend (default fast)")
    p.add_argument("--members", type=int, help="time only an ensemble's first N members")
    p.add_argument("--json", type=Path, help="write the figures here")
    a = p.parse_args()
    torch.set_num_threads(1)
    bundle = load_bundle(a.models, a.backend)
    if a.members:  # (the ensemble's mean over fewer members: a cost, not an accuracy)
        bundle.classifier.members = bundle.classifier.members[: a.members]
    monitor = bundle.monitor("learned")
    trials = [t for t in read_task(a.task_dir)][: a.trials]
    times: list[float] = []
    for trial in trials:
        times += tick_times(monitor.stream(), trial, bundle.config.model_rate_hz)
    us = np.asarray(times[1:])  # (the first tick loads the kernels' caches)
    res = {
        "classifier": monitor.describe(),
        "ticks": len(us),
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }
    print(
        f"{res['classifier']}\n{res['ticks']} context ticks on-CPU: median "
        f"{res['median_us']:.1f} µs, p99 {res['p99_us']:.1f} µs, max {res['max_us']:.1f} µs"
    )
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
