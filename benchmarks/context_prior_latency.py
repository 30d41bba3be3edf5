"""Time one tick of the gesture priors (Markov and explicit-duration filters), one thread.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/context_prior_latency.py --steps 3000

The duration prior is fitted on synthetic transcriptions sized like JIGSAWS (10 gestures,
log-normal durations with medians 1-12 s, 10 Hz model rate), so its duration table has a
few hundred bins per gesture; `--max-s` sets the longest median. Reports median and p99 of
`step(p)` in microseconds for the Markov filter, the plain duration filter and the default
prior (`monitors.context.priors.fit_prior("duration")`: the duration filter fed lag-compensated
probabilities) (the budget is one context tick <= 200 us median on one core).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from monitors.context.duration import DurationPrior
from monitors.context.markov import MarkovPrior
from monitors.context.priors import fit_prior


def names(n: int) -> list[str]:
    return [f"G{i + 1}" for i in range(n)]


def synthetic_labels(rng: np.random.Generator, n_classes: int, max_s: float, rate: float):
    medians = np.linspace(1.0, max_s, n_classes) * rate
    gestures = names(n_classes)
    seqs = []
    for _ in range(20):
        g = rng.integers(0, n_classes, 40)
        d = np.maximum(1, rng.lognormal(np.log(medians[g]), 0.5)).astype(int)
        seqs.append([gestures[k] for k, n in zip(g, d, strict=True) for _ in range(n)])
    return seqs


def time_steps(step, probs: np.ndarray) -> np.ndarray:
    out = np.empty(len(probs))
    for i, p in enumerate(probs):
        t0 = time.perf_counter()
        step(p)
        out[i] = time.perf_counter() - t0
    return out * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--classes", type=int, default=10)
    ap.add_argument("--max-s", type=float, default=12.0)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    seqs = synthetic_labels(rng, a.classes, a.max_s, 10.0)
    probs = rng.dirichlet(np.ones(a.classes), size=a.steps)
    priors = {
        "markov": MarkovPrior().fit(seqs, 10.0),
        "duration": DurationPrior(freq_power=0.5).fit(seqs, 10.0),
        "default": fit_prior("duration", seqs, 10.0, names(a.classes)),  # + lag compensation
    }
    print(f"duration table: {a.classes} gestures x {priors['duration'].max_ticks_} ticks")
    for name, prior in priors.items():
        s = prior.stream()
        time_steps(s.step, probs[:200])  # warm-up
        us = time_steps(s.step, probs)
        print(
            f"{name:9s} step: median {np.median(us):7.1f} us, p99 {np.percentile(us, 99):7.1f} us"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
