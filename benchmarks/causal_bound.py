"""The causal bound of a campaign: what any causal monitor can reach on the method's labels.

Runs a campaign in memory (no files; optionally at a lower simulation rate), labels every run
with the consequence model and prints `monitors.evaluation.safety_metrics.causal_bound` (per-sample
TPR
and F1 bounds, the trial-averaged weighted F1 of the best causal monitor) and the mix of run
kinds (erroneous, benign, fault-free). docs/alarms.md quotes its output.

    .venv/bin/python benchmarks/causal_bound.py scenarios/library/paper_grid.yaml --rate-hz 100
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np

from monitors.evaluation.safety_metrics import RunView, causal_bound
from scenarios.campaign import demo_specs, load_campaign, make_demo, plan_runs
from scenarios.consequence import label
from scenarios.faults import inject


def _view(traj) -> RunView:
    n = len(traj)
    return RunView(traj.t, np.zeros(n, bool), traj.erroneous, traj.fault_active, traj.unsafe)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign")
    ap.add_argument("--rate-hz", type=float, default=None, help="simulate at this rate instead")
    ap.add_argument("--limit", type=int, default=None, help="only the first N runs")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    t0 = time.perf_counter()
    camp = load_campaign(a.campaign)
    if a.rate_hz:
        camp = replace(camp, demos=replace(camp.demos, rate_hz=a.rate_hz))
    demos = [make_demo(s) for s in demo_specs(camp.demos)]
    runs = plan_runs(camp, len(demos))[: a.limit]
    views = [_view(label(d)) for d in demos]  # the fault-free sources count as trials too
    for run in runs:
        rng = np.random.default_rng([camp.seed, run.index])
        views.append(_view(label(inject(demos[run.demo], run.scenario, rng))))
    kinds = {k: sum(v.kind == k for v in views) for k in ("erroneous", "benign", "fault-free")}
    out = causal_bound(views) | {"kinds": kinds, "seconds": time.perf_counter() - t0}
    out |= {"campaign": camp.id, "rate_hz": camp.demos.rate_hz, "runs": len(runs)}
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
