"""`twin demo`, the main job: simulate a campaign, train the hybrid monitor, evaluate every
setup on held-out demonstrations, replay one faulty run (with the browser view)."""

from __future__ import annotations

import argparse
import sys
import time
from importlib.resources import files
from pathlib import Path

import numpy as np

from monitors.evaluation.evaluate import SETUPS, Evaluation, aggregate, evaluate_bundle, summarize
from monitors.evaluation.report import report_markdown
from monitors.learn.model_folder import fingerprint, save_bundle
from monitors.learn.recording import Recording, load_folder
from monitors.learn.splits import folds, validation_split
from monitors.learn.train import MonitorBundle, TrainConfig, train
from twin.cli.args import add_command, add_threads, write_json
from twin.cli.learn_report import REACTION_SIGN, evaluate_plots
from twin.cli.play import replay_log
from twin.cli.scenarios import campaign_run

DEMO_CAMPAIGN = files("scenarios") / "library" / "demo_campaign.yaml"
# What the method reports for its simulated Raven II Block Transfer (DSN 2020, Table VII/VIII),
# in the table's order: AUC, F1, mean reaction (ms; its -1,693 ms is late, after the error).
PAPER_BLOCK_TRANSFER = {"learned": (0.86, 0.88, -1693.0), "non-context": (0.74, 0.73, None)}


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "demo", cmd_demo)
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument(
        "--no-view", action="store_true", help="headless: replay --fast, no browser view"
    )
    p.add_argument("--port", type=int, default=8765, help="dashboard port on 127.0.0.1")
    p.add_argument(
        "--quick", action="store_true", help="tiny models (a smoke test of the pipeline)"
    )
    add_threads(p)


def cmd_demo(args: argparse.Namespace) -> int:
    """Simulate, inject faults, train, evaluate, replay with the view."""
    t0 = time.perf_counter()
    out = Path(args.out)
    _step(1, "simulate 6 Block Transfer demos (2 subjects, Raven II, 1 kHz) + 24 faulty runs")
    campaign_run(str(DEMO_CAMPAIGN), out / "campaign", workers=2, overwrite=True)
    _step(2, "train the hybrid monitor on 4 demos' runs (2 demos held out)")
    bundle, test = demo_train(out, args.quick)
    _step(3, "evaluate every setup on the held-out demos")
    demo_evaluate(bundle, test, out)
    _step(4, "replay one held-out faulty run through MonitorStream.step")
    if args.no_view:
        port, linger, fast, quiet = None, None, True, True
    else:  # interactive: keep the view up until Ctrl-C; otherwise close it at the end
        port, linger, fast, quiet = args.port, None if sys.stdin.isatty() else 0.0, False, False
    summary, complete = replay_log(
        pick_log(test), out / "models", out=out / "replay.mcap", fast=fast, port=port,
        linger=linger, quiet=quiet,
    )  # fmt: skip
    write_json(str(out / "replay.json"), summary)
    print(f"\ndemo done in {time.perf_counter() - t0:.0f} s; everything is under {out.resolve()}")
    return 0 if complete else 130


def _step(k: int, what: str) -> None:
    print(f"\n== {k}/4 {what}", flush=True)


def demo_train(out: Path, quick: bool) -> tuple[MonitorBundle, list[Recording]]:
    """Train on two of three k-fold parts of the campaign; the third is held out."""
    recs = load_folder(out / "campaign", progress=True)
    _, train_part, test = next(folds(recs, "kfold", k=3))
    fit, val = validation_split(train_part, "kfold")
    cfg = TrainConfig(  # the demo's own settings (README's demo figures), not a preset's
        size="tiny" if quick else "small",
        context_epochs=4 if quick else 12,
        detector_epochs=3 if quick else 10,
        preset="none",
    )
    bundle = train(fit, val, cfg, setups=SETUPS)  # the report compares every setup
    bundle.info["data"] = fingerprint(train_part)
    save_bundle(bundle, out / "models")
    timings = ", ".join(
        f"{k.removesuffix('_s')} {v:.0f} s" for k, v in bundle.info["timings"].items()
    )
    print(f"trained {bundle.monitor().describe()}\n  ({timings}); model in {out / 'models'}")
    return bundle, test


def demo_evaluate(bundle: MonitorBundle, test: list[Recording], out: Path) -> dict:
    """Every setup on the held-out recordings: results.json (strict JSON), report.md with the
    plots (the writer of `twin evaluate`) and a table in evaluate's column order."""
    ev = evaluate_bundle(bundle, test)
    res = summarize(ev)
    write_json(str(out / "results.json"), res)
    report = write_demo_report(out, bundle, ev, res, test)
    print(REACTION_SIGN)
    head = f"{'setup':<20s} {'AUC':>5s} {'F1':>5s} {'reaction ms':>11s} {'early %':>7s}"
    print(f"{head}  paper (AUC, F1, reaction ms)")
    for setup in ev.setups:  # (those the model serves)
        r = res["setups"][setup]
        paper = PAPER_BLOCK_TRANSFER.get(setup)
        ref = (
            "" if paper is None else "  " + ", ".join("-" if v is None else f"{v:g}" for v in paper)
        )
        print(
            f"{setup:<20s} {r['auc']:5.2f} {r['f1']:5.2f} {r['reaction_ms_mean']:+11.0f} "
            f"{r['early_pct']:7.0f}{ref}"
        )
    print(f"gesture accuracy {res['gesture']['accuracy']:.1%} (paper: 95.16% on its simulator)")
    print(f"(per-sample metrics on {len(test)} held-out recordings; tables and plots: {report})")
    return res


def write_demo_report(
    out: Path, bundle: MonitorBundle, ev: Evaluation, res: dict, test: list[Recording]
) -> Path:
    """report.md and the PNG plots of the held-out evaluation, as `twin evaluate` writes them."""
    protocol = {
        "data": str(out / "campaign"),
        "command": "twin demo",
        "split": "kfold (the demo: 1 of 3 folds held out)",
        "n_folds": 1,
        "seeds": [0],
        "n_recordings": bundle.info.get("n_train", 0) + bundle.info.get("n_val", 0) + len(test),
        "n_test_recordings": res["n_test_recordings"],
        "n_test_samples": res["n_test_samples"],
        "input_rate_hz": float(np.median([r.rate_hz for r in test])),
        "decimate": 1,
        "train_config": bundle.info.get("train_config", {}),
    }
    results = aggregate({0: res}, protocol)
    plots = evaluate_plots(out, ev, test, 0)
    path = out / "report.md"
    path.write_text(report_markdown(results, plots))
    return path


def pick_log(test: list[Recording]) -> str:
    """A held-out run whose fault caused an error (the most interesting one to watch)."""
    faulty = [r for r in test if r.faulty and r.erroneous.any()] or [r for r in test if r.faulty]
    return (faulty or list(test))[0].path
