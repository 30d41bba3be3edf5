"""Where a model tick's time goes: each stage of `MonitorStream.context_tick` and
`detector_tick`, on-CPU (thread_time) µs, three ways on the bench's log and models:

- back to back (the stage called on consecutive samples: its caches warm),
- cold (4 MB read between calls: the L2 holds none of its weights or code),
- in the loop (wrappers around the stages while `MonitorStream.step` runs over the whole
  log at 1 kHz, a tick every 50 samples: what a tick sample really pays).

    .venv/bin/python benchmarks/bench_ticks.py                    # trains quick models
    .venv/bin/python benchmarks/bench_ticks.py --models FOLDER    # a model folder
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from collections.abc import Callable, Sequence

import numpy as np

from monitors.learn.model_folder import load_bundle, save_bundle
from twin.cli.bench import bench_log
from twin.cli.bench_stages import BenchOptions, samples_of, set_threads, train_models

SWEEP = np.ones(4 * 2**20 // 8)  # 4 MB: more than this core's L2 (2 MB)


def on_cpu(fn: Callable, args: Sequence[tuple], cold: bool) -> np.ndarray:
    fn(*args[0])
    out = np.empty(len(args))
    tt = time.thread_time_ns
    for i, a in enumerate(args):
        if cold:
            SWEEP.sum()
        c0 = tt()
        fn(*a)
        out[i] = tt() - c0
    return out / 1e3


def wrap(obj, name: str, key: str, rec: dict[str, list[int]]) -> None:
    f = getattr(obj, name)
    tt = time.thread_time_ns

    def timed(*a, **k):
        c0 = tt()
        r = f(*a, **k)
        rec.setdefault(key, []).append(tt() - c0)
        return r

    setattr(obj, name, timed)


def line(name: str, us: np.ndarray) -> str:
    p50, p99 = np.percentile(us, [50, 99])
    return f"{name:<34}{p50:>8.1f}{p99:>8.1f}{us.max():>8.0f}{len(us):>7}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--models", help="a model folder (default: quick bench models)")
    p.add_argument("--duration", type=float, default=15.0, help="log length in s")
    a = p.parse_args()
    set_threads(1)
    faulty, clean = bench_log(a.duration, 0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = a.models
        if folder is None:
            folder = tmp
            opts = BenchOptions(context_epochs=1, detector_epochs=1, progress=False)
            save_bundle(train_models([faulty, clean], opts), folder, onnx=True)
        m = load_bundle(folder, backend="fast").monitor("hybrid")
    ss = samples_of(faulty)
    st = m.stream()
    kins = [st._kin_sample(s) for s in ss[:2000]]
    x = [st._features.step(k) for k in kins]
    probs = [st._cls.step(v) for v in x]
    g = str(m.detectors.models_ and sorted(m.detectors.models_)[0])
    stages = [
        ("features (FeatureStream)", st._features.step, [(k,) for k in kins]),
        ("classifier step", st._cls.step, [(v,) for v in x]),
        ("prior step", st._filter.step, [(q,) for q in probs]),
        ("context_tick (all of the above)", st.context_tick, list(zip(ss, kins, strict=False))),
        ("gesture features", st._det._features.step, [(k, g) for k in kins]),
        ("detector_tick (features + model)", st._det.step, [(k, g) for k in kins]),
    ]
    head = f"{'on-CPU µs':<34}{'p50':>8}{'p99':>8}{'max':>8}{'n':>7}"
    for cold in (False, True):
        print(("cold (4 MB swept between calls)" if cold else "back to back") + "\n" + head)
        for name, fn, args in stages:
            print(line(name, on_cpu(fn, args, cold)))
    rec: dict[str, list[int]] = {}
    st = m.stream()
    for obj, name, key in ((st._features, "step", "features"), (st._cls, "step", "classifier"),
                           (st._filter, "step", "prior"), (st, "context_tick", "context_tick"),
                           (st._det._features, "step", "gesture features"),
                           (st, "detector_tick", "detector_tick")):  # fmt: skip
        wrap(obj, name, key, rec)
    steps, ticks, tt = np.empty(len(ss)), np.zeros(len(ss), bool), time.thread_time_ns
    gc.collect()
    gc.freeze()
    for i, s in enumerate(ss):
        c0 = tt()
        ticks[i] = st.step(s).tick
        steps[i] = tt() - c0
    gc.unfreeze()
    print(f"in the loop ({len(ss)} samples, {int(ticks.sum())} ticks)\n" + head)
    for key, v in rec.items():
        print(line(key, np.array(v) / 1e3))
    print(line("MonitorStream.step, tick samples", steps[ticks] / 1e3))
    print(line("MonitorStream.step, other samples", steps[~ticks] / 1e3))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
