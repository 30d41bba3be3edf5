"""`--preset` of `twin train` and `twin evaluate`: which preset (monitors/learn/presets.py) the
data gets, said before the data are read. The settings themselves are resolved by
`monitors.learn.train.train` from what the flags gave (a flag given always wins), so the CLI
and the Python API train the same model; the CLI keeps the data-loading part (`--decimate`)
and the torch threads of the whole command."""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from monitors.learn.presets import BASE, PRESETS, Preset, choose, detect


def add_preset(p: argparse.ArgumentParser) -> None:
    """`--preset NAME` (default: chosen from the data)."""
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="settings for the kind of data: jigsaws-30hz (30 Hz kinematics), raven-1khz "
        "(~1 kHz joint logs) or none (built-in defaults) (default: chosen from the data); "
        "flags given explicitly override the preset's values",
    )


def preset_help(base: object) -> str:
    """The '(default: ...)' tail of a flag a preset may set."""
    return f"(default: the preset's, else {base})"


def apply_preset(
    args: argparse.Namespace, out: TextIO | None = None, keep_rate: bool = False
) -> Preset:
    """The preset of the data (named by --preset, or detected from args.data), printed with
    why; sets `args.decimate` when not given (`keep_rate`, twin train: 1, as a model folder
    only monitors logs at the rate it was trained on) and torch's threads for the command
    (--threads, else the preset's). Returns the preset."""
    kind = args.data_kind = detect(args.data)  # (the evaluation's tick storage uses it too)
    if args.preset:
        preset, why = choose(kind, args.preset), "named by --preset"
    elif kind is not None:
        preset, why = choose(kind), f"from the data: {kind.describe()}"
    else:
        preset, why = PRESETS["none"], "no data recognised"
    if args.decimate is None:
        args.decimate = 1 if keep_rate else preset.values.get("decimate", 1)
    print(f"preset: {preset.name} ({why})", file=out or sys.stdout, flush=True)
    threads = args.threads
    if threads is None:
        threads = preset.values.get("threads", BASE["threads"])
    if threads is not None:
        import torch  # (as twin.cli.args.apply_common: only model commands import torch)

        torch.set_num_threads(threads)
    args.preset_used = preset.name
    return preset
