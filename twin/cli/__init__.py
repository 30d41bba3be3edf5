"""The `twin` command line, the project's composition root: the only code that imports every
layer (robots, twin, scenarios, monitors, viz) and wires them into commands.

One module per command group, each with `register(sub)`: robots (robots, fk), logs (info,
import-jigsaws), scenarios (simulate, inject, campaign), learn (train, evaluate), play
(replay, view), rosbag (import-rosbag), bench, demo, monitor (monitor). Every error a user can
cause derives from
`robots.errors.InputError`; `main` turns it into one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable

from robots.errors import InputError
from twin.cli import shutdown
from twin.cli.args import COMMANDS, HelpFormatter, Parser, apply_common
from twin.cluster import TaskFailures

# Command group module -> its commands. A run imports only the group of its command: all of
# them together cost seconds (torch, scipy, matplotlib, meshcat), which `twin fk`, `twin
# robots` or `twin info` should not pay. Each group module imports its needs at the top.
GROUPS = {
    "robots": ("robots", "fk"),
    "demo": ("demo",),
    "logs": ("import-jigsaws", "info"),
    "rosbag": ("import-rosbag",),
    "scenarios": ("simulate", "inject", "campaign"),
    "learn": ("train", "evaluate"),
    "play": ("replay", "view"),
    "bench": ("bench",),
    "monitor": ("monitor",),
}


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The `twin` parser. `commands`: only the groups holding these are imported and fully
    built (the others are listed with their help); None: every group."""
    parser = Parser(
        prog="twin",
        description="Kinematic twin of surgical robots with a context-aware safety monitor.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = None if commands is None else set(commands)
    for group, names in GROUPS.items():
        if wanted is None or wanted & set(names):
            importlib.import_module(f"twin.cli.{group}").register(sub)
        else:
            for name in names:
                sub.add_parser(name, help=COMMANDS[name])
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command and return its exit code: user errors (bad flags included) print one
    line `twin CMD: error: ...` on stderr and return 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser([command] if command in COMMANDS else [])
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad flag (2, one line already printed)
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    old = shutdown.install()  # SIGTERM ends a command as Ctrl-C does (children, files closed)
    return shutdown.finish(_run(args), old)


def _run(args: argparse.Namespace) -> int:
    try:
        apply_common(args)
        return int(args.func(args) or 0)
    except InputError as exc:
        return _fail(args.command, str(exc))
    except TaskFailures as exc:  # some runs failed twice; the others are written
        print(
            f"twin {args.command}: {exc}\nrun the same command again to redo only these",
            file=sys.stderr,
        )
        return 1
    except FileNotFoundError as exc:  # a path the user named (an OSError, not an InputError)
        return _fail(args.command, f"no such file: {exc.filename or exc}")
    except KeyboardInterrupt as exc:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return 143 if isinstance(exc, shutdown.Terminated) else 130


def _fail(command: str, message: str) -> int:
    first = " ".join(message.split())  # one line, whatever the message held
    print(f"twin {command}: error: {first}", file=sys.stderr)
    return 2
