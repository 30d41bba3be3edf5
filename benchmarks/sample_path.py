"""Where one non-tick `MonitorStream.step` spends its time, piece by piece, on-CPU.

Builds the bench's log (`twin bench`: a two-arm Raven II Block Transfer demo at 1 kHz with a
grasper fault), trains the bench's models (or loads `--models`), and times on-CPU
(`time.thread_time_ns`, medians over the samples) the pieces of the per-sample path: the
twin's `step_rows` (the compiled `twin_step` and its Python around it), the copy into the
`ArmRows` mapping the output carries, the envelope's `step_arrays` (the compiled
`envelope_step`), the fusion step and the `MonitorOutput`, then the whole step on the
samples without a model tick. Not a test.

    .venv/bin/python benchmarks/sample_path.py [--samples 6000] [--models FOLDER]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from monitors.learn.model_folder import load_bundle
from monitors.types import MonitorOutput
from twin.cli import bench_stages
from twin.cli.bench import bench_log
from twin.kinematics import ArmRows


def p50_cpu_us(fn: Callable, args: Sequence[tuple]) -> float:
    """Median on-CPU µs of fn(*a) over args."""
    tt = time.thread_time_ns
    out = np.empty(len(args))
    for i, a in enumerate(args):
        c0 = tt()
        fn(*a)
        out[i] = tt() - c0
    return float(np.median(out)) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=6000, help="samples timed per piece")
    ap.add_argument("--models", help="a model folder (default: train the bench's models)")
    args = ap.parse_args()
    bench_stages.set_threads(1)
    faulty, clean = bench_log(15.0, 0)
    if args.models:
        bundle = load_bundle(args.models, backend="fast")
    else:
        opts = bench_stages.BenchOptions(context_epochs=1, detector_epochs=1, progress=False)
        bundle = bench_stages.train_models([faulty, clean], opts)
    m = bundle.monitor("hybrid")
    ss = bench_stages.samples_of(faulty, args.samples)
    res = {}
    tw = m.twin.stream()
    res["twin step_rows"] = p50_cpu_us(tw.step_rows, [(s.t, s.q, s.jaw) for s in ss])
    tw = m.twin.stream()
    index = {a: i for i, a in enumerate(tw.arms)}

    def kin(s):
        return ArmRows(index, tw.step_rows(s.t, s.q, s.jaw).copy())

    res["twin + copy + ArmRows"] = p50_cpu_us(kin, [(s,) for s in ss])
    tw, env = m.twin.stream(), m.envelope.stream()
    inputs = []
    for s in ss:
        K = tw.step_rows(s.t, s.q, s.jaw).copy()
        inputs.append((s.t, K, tw.q_rows.copy(), tw.jaw_rows.copy(), True, s.gesture_truth or None))
    res["envelope step_arrays"] = p50_cpu_us(env.step_arrays, inputs)
    fs = m.fusion.stream()
    res["fusion step"] = p50_cpu_us(fs.step, [(s.t, s.gesture_truth, 0.1, None, False) for s in ss])
    res["MonitorOutput"] = p50_cpu_us(
        lambda s: MonitorOutput(s.t, False, "", None, 0.0, [], False, [], None), [(s,) for s in ss]
    )
    ms, tt = m.stream(), time.thread_time_ns
    cpu, tick = np.empty(len(ss)), np.zeros(len(ss), bool)
    for i, s in enumerate(ss):
        c0 = tt()
        tick[i] = ms.step(s).tick
        cpu[i] = tt() - c0
    res["MonitorStream.step, non-tick samples"] = float(np.median(cpu[~tick])) / 1e3
    print(f"load {os.getloadavg()[0]:.1f}; on-CPU p50 µs over {len(ss)} samples:")
    for k, v in res.items():
        print(f"  {k:40s} {v:6.2f}")


if __name__ == "__main__":
    main()
