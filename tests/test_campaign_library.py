"""The generalisation and fault-free campaigns of scenarios/library, and an empty grid."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.block_transfer import demo_rng, simulate_demo
from scenarios.campaign import load_campaign, plan_runs, run_campaign
from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import ScenarioError

LIBRARY = Path(__file__).resolve().parents[1] / "scenarios" / "library"


def test_generalisation_campaign_has_the_faults_the_grid_lacks():
    camp = load_campaign(LIBRARY / "generalisation.yaml")
    grid = load_campaign(LIBRARY / "paper_grid.yaml")
    faults = [f for b in camp.blocks for s in b.scenarios for f in s.faults]
    assert {f.target for f in faults} >= {"grasper_angle", "joint", "cartesian", "freeze", "drop"}
    assert all(f.window.kind == "gesture" for f in faults)
    assert {f.joint for f in faults if f.target == "joint"} >= {"wrist", "insertion"}
    assert any(f.target == "cartesian" and f.window.gesture == "G11" for f in faults)
    assert camp.demos.seed != grid.demos.seed  # demonstrations the grid never saw
    assert len(plan_runs(camp, camp.demos.demos)) == 16 * 10


def test_every_generalisation_scenario_applies_to_a_simulated_demo():
    demo = simulate_demo("raven2", 1, 1, demo_rng(1, 1, 1), 50.0, duration_s=20, seed=1)
    camp = load_campaign(LIBRARY / "generalisation.yaml")
    kinds = set()
    for block in camp.blocks:
        for scn in block.scenarios:
            run = label(inject(demo, scn, np.random.default_rng(0)))
            assert run.fault_active.any(), scn.id
            onset = np.flatnonzero(run.fault_active)[0]
            assert not run.unsafe[:onset].any(), scn.id
            kinds.add("error" if run.meta["errors"] else "benign")
    assert kinds == {"error", "benign"}


def test_fault_free_campaign_has_40_or_more_demonstrations():
    camp = load_campaign(LIBRARY / "fault_free.yaml")
    assert camp.blocks == () and camp.demos.demos >= 40
    assert plan_runs(camp, camp.demos.demos) == []


def test_empty_grid_writes_the_demonstrations_only(tmp_path):
    spec = tmp_path / "free.yaml"
    spec.write_text(
        "id: free\ndemos:\n  simulate: {robot: raven2, subjects: 1, demos: 2, seed: 4,"
        " rate_hz: 50, duration_s: 20}\ngrid: []\n"
    )
    res = run_campaign(load_campaign(spec), tmp_path / "out", progress=False)
    assert res["runs"] == [] and res["totals"]["runs"] == 0
    assert len(sorted((tmp_path / "out" / "demos").glob("*.mcap"))) == 2
    spec.write_text(spec.read_text() + "runs: 3\n")
    with pytest.raises(ScenarioError, match="runs: expected no runs with an empty grid"):
        load_campaign(spec)
