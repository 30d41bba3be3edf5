"""Loading a model folder for a command, with `--fallback envelope`.

A model folder that is missing or damaged (`monitors.learn.model_folder.ModelError` from loading it)
ends the command with exit 2 — unless the user asked for `--fallback envelope`: then one
warning on stderr names the problem and the command goes on with the robot envelope rules
only (no gesture estimate, no learned detector). A model that loads but does not fit the
data (robots, arms, features, rate, gestures) is never a fallback case: exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from monitors.envelope.envelope import Envelope
from monitors.learn.model_fit import check_data
from monitors.learn.model_folder import ModelError, load_bundle
from monitors.learn.recording import Recording
from monitors.learn.train import MonitorBundle
from monitors.monitor import MonitorConfig

FALLBACKS = ("envelope",)


def add_fallback(p: argparse.ArgumentParser) -> None:
    """--fallback: what to do when --models is missing or damaged (default: exit 2)."""
    p.add_argument(
        "--fallback",
        choices=FALLBACKS,
        help="when the --models folder is missing or damaged: warn and use the robot envelope "
        "rules only (default: exit 2)",
    )


def warn_fallback(command: str, exc: ModelError) -> None:
    """The one warning of a fallback."""
    print(
        f"twin {command}: warning: {' '.join(str(exc).split())}; --fallback envelope: "
        "robot envelope rules only (no gesture estimate, no learned detector)",
        file=sys.stderr,
        flush=True,
    )


def envelope_bundle(recs: Sequence[Recording]) -> MonitorBundle:
    """An envelope-only bundle for the data (unfitted robot limits; JIGSAWS: PSM arms)."""
    first = recs[0]
    robots = first.robots
    arms = tuple(first.kin.arms)
    rate = float(np.median([r.rate_hz for r in recs]))
    config = MonitorConfig(setup="envelope", robots=robots, arms=arms, input_rate_hz=rate)
    envelope = Envelope(robots or dict.fromkeys(arms, "dvrk_psm"), rate)
    info = {"data": {"recordings": []}, "fallback": "envelope"}  # it has seen nothing
    return MonitorBundle(config, envelope, None, None, None, None, ("envelope",), {}, info)


def load_model(args: argparse.Namespace, recs: Sequence[Recording]) -> MonitorBundle:
    """`twin evaluate --models`: the bundle, checked against every recording (ModelError on
    a misfit); with --fallback envelope a missing/damaged folder gives `envelope_bundle`."""
    try:
        bundle = load_bundle(args.models)
    except ModelError as exc:
        if getattr(args, "fallback", None) != "envelope":
            raise
        warn_fallback(args.command, exc)
        bundle = envelope_bundle(recs)
        args.setups = "envelope"
        return bundle
    check_data(bundle.config, recs, str(args.models))
    return bundle


def model_protocol(bundle: MonitorBundle, model: dict) -> dict:
    """results.json's protocol facts of a fixed model: how it was trained, what was left out."""
    info = bundle.info
    return {
        "train_config": info.get("train_config", {}),
        "model_config": bundle.config.to_dict(),
        "model_data": {k: v for k, v in (info.get("data") or {}).items() if k != "recordings"},
        "fallback": info.get("fallback", ""),
        "left_out_as_trained_on": model.get("left_out_as_trained_on", 0),
        "left_out_reason": model.get("left_out_reason", ""),
    }


def replay_monitor(
    source, models, setup: str | None, backend: str, fallback: str | None, command: str
):
    """`twin replay/view --models`: the model folder's monitor checked against the log (as
    `viz.loops.replay_loop.model_monitor`); with --fallback envelope a missing/damaged folder gives
    the
    envelope-only monitor (`viz.loops.replay_loop.envelope_monitor`) after one warning."""
    import torch

    from monitors.learn.model_folder import check_compatible
    from monitors.monitor import Monitor
    from viz.loops.replay_loop import envelope_monitor, model_monitor

    if fallback != "envelope":
        return model_monitor(models, setup, source, backend)
    torch.set_num_threads(1)  # one stream, small tensors (see model_monitor)
    try:
        monitor = Monitor.load(models, setup, backend=backend)
    except ModelError as exc:
        warn_fallback(command, exc)
        return envelope_monitor(source)
    check_compatible(monitor.config, source.recording(kinematics=False), model=str(models))
    return monitor
