"""The `twin` command line: the one place that wires robots, twin, scenarios, monitors and viz.

Each subcommand is a `cmd_<name>(args) -> int` function registered in `build_parser`.
Errors a user can cause (bad file, bad flag, missing model) raise `UserError` or one of the
known input errors and end with one clear message on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import numpy as np


class UserError(Exception):
    """An error the user can fix (bad file, bad flag, missing model): exit code 2."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input, not a bug (imported lazily: keeps --help fast)."""
    from robots import RobotError
    from twin.types import TwinInputError

    known: list[type[BaseException]] = [UserError, RobotError, TwinInputError, FileNotFoundError]
    for module, name in (
        ("twin.mcap_io", "LogError"),
        ("twin.jigsaws", "JigsawsError"),
        ("scenarios.schema", "ScenarioError"),
        ("monitors.model_io", "ModelError"),
    ):
        try:
            known.append(getattr(__import__(module, fromlist=[name]), name))
        except (ImportError, AttributeError):
            pass
    return tuple(known)


# ---------------------------------------------------------------- robots, fk


def cmd_robots(args: argparse.Namespace) -> int:
    """List the built-in arm models with their joints and limits."""
    import robots

    for name in robots.builtin_names():
        r = robots.load(name)
        jaw = f"[{r.jaw_lower:.4f}, {r.jaw_upper:.4f}] rad"
        print(f"{name}: {r.nq} dof + jaw {jaw}, tool frame {r.tool_frame}")
        for j, lo, hi in zip(r.joint_names, r.lower, r.upper, strict=True):
            print(f"  {j:<20s} [{lo: .6f}, {hi: .6f}]")
    print("example:<name> loads any arm shipped by example-robot-data, e.g. example:panda")
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    """Print the tool pose (4x4, base frame) for joint values q."""
    import robots

    robot = robots.load(args.robot)
    if len(args.q) != robot.nq:
        raise UserError(
            f"{args.robot} has {robot.nq} joints {robot.joint_names}, got {len(args.q)} values"
        )
    q = np.array(args.q, dtype=float)
    if not np.isfinite(q).all():
        raise UserError("joint values must be finite")
    if not robot.within_limits(q):
        print("warning: q is outside the joint limits", file=sys.stderr)
    T = robot.tool_pose(q, args.jaw)
    np.set_printoptions(precision=6, suppress=True)
    print(f"{robot.tool_frame} in {args.robot} base frame (m):")
    print(T)
    return 0


# ---------------------------------------------------------------- parser

Command = Callable[[argparse.Namespace], int]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twin",
        description="Kinematic twin of surgical robots with a context-aware safety monitor.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name: str, func: Command, help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        p.set_defaults(func=func)
        return p

    add("robots", cmd_robots, "list the arm models with dof and limits")
    p = add("fk", cmd_fk, "print the tool pose of a robot for joint values")
    p.add_argument("robot", help="robot name, e.g. dvrk_psm, raven2_left, example:panda")
    p.add_argument("q", nargs="+", type=float, help="joint values (rad or m)")
    p.add_argument("--jaw", type=float, default=0.0, help="grasper opening (rad)")
    # COMMANDS: further subcommands are registered below this line.
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except _user_errors() as exc:
        print(f"twin {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"twin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
