"""`--preset` of `twin train` and `twin evaluate`: the data's preset (monitors/learn/presets.py)
fills every flag the user did not give; a flag given on the command line always wins."""

from __future__ import annotations

import argparse
import sys

from monitors.learn.presets import PRESETS, Preset, choose, detect

# The built-in defaults of the flags a preset sets (used with `--preset none`, and for any
# flag the preset leaves alone). Their parser default is None: "not given".
BASE = {
    "size": "full",
    "model_rate": None,
    "context_epochs": 60,
    "detector_epochs": 15,
    "decimate": 1,
    "threads": None,
    "threshold_mode": "policy",
    "refit_context": True,
    "context_members": 1,
}
OPTION_FLAGS = {
    "context": "context_option",
    "detectors": "detector_option",
    "prior": "prior_option",
}


def add_preset(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="settings for the kind of data: jigsaws-30hz (30 Hz kinematics), raven-1khz "
        "(~1 kHz joint logs) or none (built-in defaults) (default: chosen from the data); "
        "flags given explicitly override the preset's values",
    )
    for action in p._actions:  # --threads (added before): its default now comes from here
        if action.dest == "threads":
            action.help = "torch threads (default: the preset's, 1; with --preset none torch's)"


def preset_help(base: object) -> str:
    """The '(default: ...)' tail of a flag a preset may set."""
    return f"(default: the preset's, else {base})"


def apply_preset(args: argparse.Namespace, out=None, keep_rate: bool = False) -> Preset:
    """Resolve the preset (named, or detected from args.data), fill the flags left unset,
    print what was chosen and why; returns the preset. `keep_rate` (twin train): no preset
    decimation, as a model folder only monitors logs at the rate it was trained on."""
    kind = args.data_kind = detect(args.data)  # (the evaluation's tick storage uses it too)
    if args.preset:
        preset, why = choose(kind, args.preset), "named by --preset"
    elif kind is not None:
        preset, why = choose(kind), f"from the data: {kind.describe()}"
    else:
        preset, why = PRESETS["none"], "no data recognised"
    if keep_rate and args.decimate is None:
        args.decimate = 1
    for dest, base in BASE.items():
        if hasattr(args, dest) and getattr(args, dest) is None:
            setattr(args, dest, preset.values.get(dest, base))
    for part, dest in OPTION_FLAGS.items():
        given = list(getattr(args, dest, None) or [])
        options = preset.options.get(part, {})
        if part == "context" and getattr(args, "classifier", "tcn") != "tcn":
            options = {}  # the presets' classifier options are the TCN's (channels, layers...)
        preset_items = [f"{k}={v}" for k, v in options.items()]
        setattr(args, dest, preset_items + given)  # later items win: the user's
    print(f"preset: {preset.name} ({why})", file=out or sys.stdout, flush=True)
    if args.threads is not None:
        import torch  # (as twin.cli.args.apply_common: only model commands import torch)

        torch.set_num_threads(args.threads)
    args.preset_used = preset.name
    return preset
