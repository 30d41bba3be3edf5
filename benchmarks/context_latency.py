"""Per-tick latency of the gesture classifiers' streaming step on one CPU thread.

Times `model.stream().step(x)` in eager torch (inference_mode; oneDNN on and off) and the
exported ONNX step in onnxruntime (1 thread), and the TCN's backend "fast" (the step
compiled with numba), for the LSTM baseline and the causal TCN at their evaluation sizes
(untrained weights: latency does not depend on their values).

    .venv/bin/python benchmarks/context_latency.py --steps 2000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from monitors.context.classifier import LSTMGestureClassifier, OnnxStream, TCNGestureClassifier


def untrained(model, n_features: int, rng: np.random.Generator):
    """Fit for zero epochs so that the learned attributes exist (shapes only)."""
    X = [rng.normal(size=(50, n_features)).astype(np.float32) for _ in range(2)]
    y = [np.array(["G1", "G2"] * 25) for _ in range(2)]
    return model.fit(X, y)


def time_stream(stream, xs: np.ndarray) -> tuple[float, float]:
    for x in xs[:100]:  # warm-up
        stream.step(x)
    ts = []
    for x in xs:
        t0 = time.perf_counter()
        stream.step(x)
        ts.append(time.perf_counter() - t0)
    ts = np.array(ts) * 1e6
    return float(np.median(ts)), float(np.percentile(ts, 99))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--features", type=int, default=52)
    a = p.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(a.steps, a.features)).astype(np.float32)
    models = {
        "lstm 512-96": LSTMGestureClassifier(hidden=(512, 96), dense=64, epochs=0),
        "tcn 64x10": TCNGestureClassifier(channels=64, layers=10, epochs=0),
        "tcn 128x6": TCNGestureClassifier(channels=128, layers=6, epochs=0),
    }
    print(f"{'model':<14}{'backend':<28}{'median us':>10}{'p99 us':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, m in models.items():
            untrained(m, a.features, rng)
            for mkldnn in (True, False):
                torch.backends.mkldnn.enabled = mkldnn
                med, p99 = time_stream(m.stream(), xs)
                print(
                    f"{name:<14}{'torch eager, mkldnn=' + str(mkldnn):<28}{med:>10.1f}{p99:>10.1f}"
                )
            torch.backends.mkldnn.enabled = True
            o = OnnxStream(m.export_onnx(Path(tmp) / "step.onnx"), n_threads=1)
            med, p99 = time_stream(o, xs)
            print(f"{name:<14}{'onnxruntime, 1 thread':<28}{med:>10.1f}{p99:>10.1f}")
            if isinstance(m, TCNGestureClassifier):
                med, p99 = time_stream(m.stream("fast"), xs)
                print(f"{name:<14}{'fast (numba)':<28}{med:>10.1f}{p99:>10.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
