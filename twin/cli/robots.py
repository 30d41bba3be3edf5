"""`twin robots` (the arm models) and `twin fk` (a tool pose for joint values)."""

from __future__ import annotations

import argparse
import sys

import numpy as np

import robots as robot_models
from robots.errors import InputError
from twin.cli.args import add_command, add_json, arm_name, finite_float, write_json


def register(sub: argparse._SubParsersAction) -> None:
    add_command(sub, "robots", cmd_robots)
    add_json(sub.choices["robots"], "the models, joints and limits")
    p = add_command(sub, "fk", cmd_fk)
    p.add_argument(
        "robot",
        type=arm_name,
        help="arm name as `twin robots` lists it: dvrk_psm (alias dvrk), raven2_left, "
        "raven2_right, or example:<name> (example-robot-data, e.g. example:panda)",
    )
    p.add_argument("q", nargs="+", type=finite_float, help="joint values (rad or m)")
    p.add_argument("--jaw", type=finite_float, default=0.0, help="grasper opening (rad)")
    add_json(p, "the pose")


def robot_table() -> list[dict]:
    """Every built-in arm: name, dof, jaw range, tool frame, joints with limits."""
    rows = []
    for name in robot_models.builtin_names():
        r = robot_models.load(name)
        joints = [
            {"name": j, "lower": float(lo), "upper": float(hi)}
            for j, lo, hi in zip(r.joint_names, r.lower, r.upper, strict=True)
        ]
        jaw = [float(r.jaw_lower), float(r.jaw_upper)]
        rows.append(
            {"name": name, "dof": r.nq, "jaw": jaw, "tool_frame": r.tool_frame, "joints": joints}
        )
    return rows


def cmd_robots(args: argparse.Namespace) -> int:
    """List the built-in arm models with their joints and limits."""
    rows = robot_table()
    for r in rows:
        lo, hi = r["jaw"]
        print(
            f"{r['name']}: {r['dof']} dof + jaw [{lo:.4f}, {hi:.4f}] rad, "
            f"tool frame {r['tool_frame']}"
        )
        for j in r["joints"]:
            print(f"  {j['name']:<20s} [{j['lower']: .6f}, {j['upper']: .6f}]")
    print("example:<name> loads any arm shipped by example-robot-data, e.g. example:panda")
    write_json(args.json, {"robots": rows})
    return 0


def cmd_fk(args: argparse.Namespace) -> int:
    """Print the tool pose (4x4, base frame) for joint values q."""
    robot = robot_models.load(args.robot)
    if len(args.q) != robot.nq:
        raise InputError(
            f"{args.robot} has {robot.nq} joints {robot.joint_names}, got {len(args.q)} values"
        )
    q = np.array(args.q, dtype=float)
    if not robot.within_limits(q):
        print("warning: q is outside the joint limits", file=sys.stderr)
    T = robot.tool_pose(q, args.jaw)
    np.set_printoptions(precision=6, suppress=True)
    print(f"{robot.tool_frame} in {args.robot} base frame (m):")
    print(T)
    write_json(
        args.json,
        {
            "robot": args.robot,
            "q": q,
            "jaw": args.jaw,
            "tool_frame": robot.tool_frame,
            "within_limits": bool(robot.within_limits(q)),
            "pose": T,
        },
    )
    return 0
