"""Shared pieces of the command modules: the help formatter, the common flags (`--json`,
`--quiet`, `--threads`, `--overwrite`, `--speed`), advanced options (hidden from `--help`,
listed by `--help-all`), the robot vocabulary and checked argument types."""

from __future__ import annotations

import argparse
import math
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NoReturn

from robots.errors import InputError
from twin import jsonio
from twin.progress import set_plain

Command = Callable[[argparse.Namespace], int]

COMMANDS = {  # name -> one-line help (the top-level help lists them without importing)
    "robots": "list the arm models with dof and limits",
    "fk": "print the tool pose of a robot for joint values",
    "demo": "run the main job (what `make demo` runs)",
    "import-jigsaws": "import a JIGSAWS task folder as MCAP logs",
    "import-rosbag": "import a ROS bag (ROS 1 .bag, ROS 2 .db3/.mcap) of dVRK PSMs or a Raven II",
    "info": "print topics, duration, rate, gestures, faults, alarms of a log",
    "simulate": "simulate task demonstrations as MCAP logs",
    "inject": "inject a fault scenario into a log (faults + error labels)",
    "campaign": "run a fault-injection campaign (one log per run)",
    "train": "train a monitor on logs or a JIGSAWS folder",
    "evaluate": "train per fold and evaluate every setup (report, plots)",
    "replay": "replay a log through the twin and the monitor (alarms, MCAP)",
    "view": "play a log in the browser view (recorded labels and alarms)",
    "bench": "latency per sample and throughput of the monitor (one core)",
    "monitor": "monitor a robot live on ROS 2 (CRTK topics in, /twin/alarm out), or publish a log",
}

# One robot vocabulary: the names robots.load knows. A simulated set-up is two arms of one
# robot, named by the robot: raven2 (raven2_left + raven2_right) or dvrk_psm (two PSMs).
SETUPS = {"raven2": "raven2", "dvrk_psm": "dvrk"}  # CLI name -> the simulator's set-up name
SETUP_ALIASES = {"dvrk": "dvrk_psm"}  # older spelling, still accepted
ARM_ALIASES = {"dvrk": "dvrk_psm"}


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (and exit 2), like every user error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class HelpFormatter(argparse.HelpFormatter):
    """Help that shows every option's default (unless the help text already says it or
    there is none to show: a flag, or an option that is off unless given)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or not action.option_strings
            or any(default is v for v in (None, False, argparse.SUPPRESS))  # 0 is shown
            or isinstance(action, argparse._HelpAction | argparse._VersionAction)
        ):
            return text
        return f"{text} (default: %(default)s)"


# The section --help-all adds: options --help leaves out (each says which path it acts on).
ADVANCED = "advanced options (research knobs, not needed for the default pipeline)"


class HelpAll(argparse._HelpAction):
    """`--help-all`: the help with the advanced options shown, in their own section."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        hidden = [a for a in parser._actions if hasattr(a, "advanced_help")]
        for action in hidden:
            action.help = action.advanced_help
        try:
            parser.print_help()
        finally:
            for action in hidden:  # (a parser built once may be asked again)
                action.help = argparse.SUPPRESS
        parser.exit()


def add_advanced(p: argparse.ArgumentParser, *flags: str, help: str, **kw: Any) -> argparse.Action:
    """An advanced option: accepted as any other, but hidden from `--help` (which shows what a
    user of the default pipeline needs); `--help-all` (added with the first one) lists it."""
    group = next((g for g in p._action_groups if g.title == ADVANCED), None)
    if group is None:
        p.add_argument(
            "--help-all", action=HelpAll, help="show this help and the advanced options, then exit"
        )
        group = p.add_argument_group(ADVANCED)
    action = group.add_argument(*flags, help=argparse.SUPPRESS, **kw)
    action.advanced_help = help  # type: ignore[attr-defined]
    return action


def add_command(
    sub: argparse._SubParsersAction, name: str, func: Command
) -> argparse.ArgumentParser:
    """Subcommand `name` (help from COMMANDS) with the project's help formatter; `func(args)
    -> int` runs it."""
    p = sub.add_parser(
        name, help=COMMANDS[name], description=COMMANDS[name], formatter_class=HelpFormatter
    )
    p.set_defaults(func=func)
    return p


def add_json(p: argparse.ArgumentParser, what: str = "the summary") -> None:
    p.add_argument("--json", metavar="PATH", help=f"write {what} as JSON (NaN as null)")


QUIET_HELP = (
    "progress as one plain line per step, with no redrawn bar or status line (as when "
    "stderr is not a terminal)"
)


def add_quiet(p: argparse.ArgumentParser) -> None:
    """`--quiet`, one meaning in every command: QUIET_HELP (`apply_common` sets it)."""
    p.add_argument("--quiet", action="store_true", help=QUIET_HELP)


def add_threads(
    p: argparse.ArgumentParser,
    default: int | None = None,
    advanced: bool = False,
    shown: str | None = None,
) -> None:
    """`--threads N` (torch threads); `advanced`: hidden from --help; `shown`: the default's
    wording when it is not `default` itself."""
    shown = shown or ("torch's choice" if default is None else str(default))
    kw = {"type": positive_int, "default": default, "metavar": "N"}
    text = f"torch threads (default: {shown}; on a shared machine 1 is often fastest)"
    if advanced:
        add_advanced(p, "--threads", help=text, **kw)
    else:
        p.add_argument("--threads", help=text, **kw)


def add_speed(p: argparse.ArgumentParser | argparse._ActionsContainer, what: str) -> None:
    """`--speed X`: times real time (the recorded timeline played X times faster), one name and
    one range (`check_speed`) in every command that paces a log."""
    p.add_argument(
        "--speed",
        type=finite_float,
        default=1.0,
        metavar="X",
        help=f"{what} at X times real time ({SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g})",
    )


def add_overwrite(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="write into a non-empty --out folder, first removing what this command writes "
        "there (other files are left alone)",
    )


def apply_common(args: argparse.Namespace) -> None:
    """What the common flags set before a command runs: plain progress lines, torch threads."""
    set_plain(bool(getattr(args, "quiet", False)))
    threads = getattr(args, "threads", None)
    if threads is not None:
        # Imported here: only commands that run models have --threads (and import torch
        # anyway); at the top it would cost `twin fk` or `twin info` seconds.
        import torch

        torch.set_num_threads(threads)  # oversubscribed cores make torch many times slower


def write_json(path: str | None, obj: Any) -> None:
    """`--json PATH`: strict JSON (NaN and inf as null); nothing when no path was given."""
    if path:
        jsonio.write_json(path, obj)


def prepare_out(
    folder: str | Path, owned: Iterable[str], overwrite: bool, flag: str = "--out"
) -> Path:
    """An output folder that is empty or new; with `overwrite`, one whose entries matching the
    glob patterns in `owned` (what the command writes) are removed first. A non-empty folder
    without `overwrite` is refused: stale files of an earlier run would mix with new ones."""
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise InputError(f"{flag} {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise InputError(
                f"{flag} {out}: folder is not empty (use --overwrite to replace what this "
                "command wrote there)"
            )
        for pattern in owned:
            for entry in out.glob(pattern):
                shutil.rmtree(entry) if entry.is_dir() else entry.unlink()
    out.mkdir(parents=True, exist_ok=True)
    return out


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse type)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, not {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, not {text!r}")
    return v


SPEED_RANGE = (0.01, 100.0)


def check_speed(speed: float) -> None:
    """`--speed` in SPEED_RANGE (InputError otherwise: exit 2 with one line)."""
    lo, hi = SPEED_RANGE
    if not lo <= speed <= hi:
        raise InputError(f"--speed must be in {lo:g}..{hi:g}, got {speed:g}")


def finite_float(text: str) -> float:
    """A finite number (argparse type): NaN and inf are refused."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, not {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, not {text!r}")
    return v


def setup_name(text: str) -> str:
    """A simulated set-up by robot name (raven2, dvrk_psm; the old `dvrk` is accepted)."""
    name = SETUP_ALIASES.get(text, text)
    if name not in SETUPS:
        known = ", ".join(SETUPS)
        raise argparse.ArgumentTypeError(
            f"unknown robot {text!r} (known: {known}; dvrk = dvrk_psm)"
        )
    return name


def arm_name(text: str) -> str:
    """An arm as robots.load names it (the old `dvrk` is accepted for dvrk_psm)."""
    return ARM_ALIASES.get(text, text)


def labels_arg(labels: list[str] | None) -> tuple[str | None, str | None]:
    """`--labels KIND [PATH]` as (kind, path)."""
    if not labels:
        return None, None
    if len(labels) > 2:
        raise InputError(f"--labels takes KIND [PATH], got {len(labels)} values")
    return labels[0], labels[1] if len(labels) > 1 else None


def add_labels(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("--labels", nargs="+", metavar=("KIND", "PATH"), help=help)


def pose_rate(text: str) -> float:
    """--pose-rate: Hz >= 0, or 'all' (= 0: a tool pose for every sample)."""
    if text.strip().lower() == "all":
        return 0.0
    try:
        hz = float(text)
    except ValueError:
        hz = math.nan
    if not (hz >= 0.0 and math.isfinite(hz)):
        raise argparse.ArgumentTypeError(f"must be a rate in Hz >= 0 or 'all', not {text!r}")
    return hz
