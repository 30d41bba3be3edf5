"""The default detector learns the causal truth through `train()`: the fault-free prefix of an
erroneous gesture (its samples before the fault began, the same motion as a fault-free run)
is never taught as erroneous, so the detector's score there stays at the fault-free level;
taught the method's gesture-level labels it learns "this gesture is error-prone" and scores
the same motion high."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import sim_demo

from monitors.learn.recording import from_trajectory
from monitors.learn.train import TrainConfig, train
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import parse_scenario

# The jaw opens 1.5 s into the carry (G5 lasts ~3 s): a long fault-free prefix.
LATE_G5 = {
    "id": "late_g5",
    "faults": [
        {"id": "grasper", "target": "grasper_angle", "arm": "transfer",
         "window": {"at": "G5", "offset_ms": 1500, "duration_ms": 1500},
         "value": {"ramp": [1.2, 1.3], "theta": 0.002}},
    ],
}  # fmt: skip
PAIRS = ((1, 1), (2, 1), (1, 2), (2, 2), (1, 3), (2, 3))


@pytest.fixture(scope="module")
def late_fault_campaign():
    """(demos, runs): 6 fault-free demonstrations and each with the late G5 fault."""
    scn = parse_scenario(LATE_G5, "test")
    demos, runs = [], []
    for s, k in PAIRS:
        demo = sim_demo(s, k)
        demos.append(from_trajectory(label(demo), f"S{s}_T{k}"))
        faulty = label(inject(demo, scn, np.random.default_rng(k)))
        runs.append(from_trajectory(faulty, f"S{s}_T{k}_fault"))
    return demos, runs


def _prefix_scores(cfg: TrainConfig, demos, runs) -> tuple[float, float, float]:
    """Mean detector score (true gestures) of the held-out run on its fault-free prefix, on
    its unsafe samples, and on the held-out fault-free demonstration's other gestures."""
    bundle = train(demos[:4] + runs[:4], demos[4:5] + runs[4:5], cfg)
    run, demo = runs[5], demos[5]
    p_run = bundle.trace(run).p["truth"]
    p_demo = bundle.trace(demo).p["truth"]
    prefix = run.erroneous & ~run.unsafe
    assert prefix.sum() > 100  # 1.5 s at 100 Hz
    # (the demo's own G5 prefix is the same motion, so a causal detector scores it exactly
    # as the run's prefix: the fault-free level is that of its other, labelled gestures)
    other = (demo.gesture != "G5") & (demo.gesture != "")
    return float(p_run[prefix].mean()), float(p_run[run.unsafe].mean()), float(p_demo[other].mean())


def test_the_default_detector_keeps_fault_free_prefixes_at_the_fault_free_level(
    late_fault_campaign,
):
    demos, runs = late_fault_campaign
    small = dict(size="tiny", context_epochs=2, progress=False)
    prefix, unsafe, fault_free = _prefix_scores(TrainConfig(**small), demos, runs)
    m_prefix, _, m_fault_free = _prefix_scores(
        TrainConfig(**small, target_mode="method"), demos, runs
    )
    assert prefix <= fault_free + 0.05  # the prefix scores as fault-free motion does
    assert unsafe > prefix + 0.3  # and the fault itself is what the detector learned
    assert m_prefix > m_fault_free + 0.2  # the method's labels teach the prefix as erroneous
