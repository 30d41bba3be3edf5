"""Shared fixtures: the simulated Raven II demonstrations and MCAP logs several test modules
replay (a grasper fault in G5 and fault-free demos, 100 Hz, 12 s), a small campaign folder of
such demos and their faulty runs, and the perfect-boundaries envelope monitor learned on the
clean demos."""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np
import pytest

from monitors.envelope.envelope import Envelope
from monitors.monitor import Monitor, MonitorConfig
from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario, parse_scenario
from twin.logs import write_trajectory
from twin.types import Trajectory

# pytest started as a background job (`cmd &` in a script) inherits SIGINT ignored, and so
# would every command a test starts, which then never sees the Ctrl-C the test sends: catch
# it here (a caught signal is reset to its default in a child), so they get it as from a tty
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parents[1]
SIM_RATE = 100.0


def sim_demo(subject: int, trial: int, rate: float = SIM_RATE) -> Trajectory:
    """A simulated two-arm Raven II Block Transfer demonstration (12 s, seed 0)."""
    rng = demo_rng(0, subject, trial)
    return simulate_demo("raven2", subject, trial, rng, rate, duration_s=12.0, seed=0)


@pytest.fixture(scope="session")
def sim_logs(tmp_path_factory) -> dict:
    """A faulty (grasper opens in G5) and two clean labelled demonstrations; the faulty one
    and the first clean one written as MCAP logs."""
    d = tmp_path_factory.mktemp("sim_logs")
    scenario = load_scenario(ROOT / "scenarios/library/grasper_g5.yaml")
    faulty = label(inject(sim_demo(1, 1), scenario, np.random.default_rng(0)))
    clean = [label(sim_demo(1, 2)), label(sim_demo(2, 1))]
    write_trajectory(d / "faulty.mcap", faulty)
    write_trajectory(d / "clean.mcap", clean[0])
    return {"dir": d, "faulty": d / "faulty.mcap", "clean": clean, "traj": faulty}


# A grasper that creeps open 300 ms into G5 for 2 s: the fault of the small campaign.
GRASPER_G5 = {
    "id": "grasper_g5",
    "faults": [
        {"id": "grasper", "target": "grasper_angle", "arm": "transfer",
         "window": {"at": "G5", "offset_ms": 300, "duration_ms": 2000},
         "value": {"ramp": [1.2, 1.3], "theta": 0.001}},
    ],
}  # fmt: skip


@pytest.fixture(scope="session")
def small_campaign(tmp_path_factory) -> tuple[Path, dict[str, Trajectory]]:
    """A campaign folder: 4 fault-free demos (2 subjects x 2 trials) in demos/ and each with
    the GRASPER_G5 fault in runs/; returns (folder, {run name: faulty trajectory})."""
    root = tmp_path_factory.mktemp("small_campaign")
    (root / "demos").mkdir()
    (root / "runs").mkdir()
    scn = parse_scenario(GRASPER_G5, "test")
    trajs = {}
    for s, k in ((1, 1), (2, 1), (1, 2), (2, 2)):
        demo = sim_demo(s, k)
        faulty = label(inject(demo, scn, np.random.default_rng(k)))
        write_trajectory(root / "demos" / f"S{s}_T{k}.mcap", label(demo))
        write_trajectory(root / "runs" / f"S{s}_T{k}_fault.mcap", faulty)
        trajs[f"S{s}_T{k}_fault"] = faulty
    return root, trajs


def envelope_monitor(clean: list[Trajectory], rate: float = SIM_RATE) -> Monitor:
    """The per-gesture envelope learned on clean demos, acting on the labelled gestures."""
    robots = clean[0].robots()
    env = Envelope(robots, rate)
    env.fit(clean)
    cfg = MonitorConfig(
        setup="perfect-boundaries", robots=robots, arms=tuple(robots), input_rate_hz=rate
    )
    return Monitor(cfg, envelope=env)


@pytest.fixture(scope="session")
def clean_envelope_monitor(sim_logs) -> Monitor:
    """`envelope_monitor` of the shared clean demos (a Monitor holds no stream state)."""
    return envelope_monitor(sim_logs["clean"])


# A tiny two-alternative grasper campaign (2 subjects x 2 demos at 50 Hz): the campaign,
# cluster and resume tests run it.
TINY_CAMPAIGN = """
id: tiny
seed: 5
demos:
  simulate: {robot: raven2, subjects: 2, demos: 2, seed: 1, rate_hz: 50, duration_s: 20}
grid:
  - name: grasper
    columns: {grasper target: either}
    product:
      - - {id: drop, target: grasper_angle, arm: transfer, window: {start: 0.55, end: 0.70},
           value: {ramp: [1.3, 1.4], theta: 0.001}}
        - {id: stuck, target: grasper_angle, arm: transfer, window: {start: 0.65, end: 0.90},
           value: {ramp: [0.3, 0.4], theta: 0.001}}
"""
