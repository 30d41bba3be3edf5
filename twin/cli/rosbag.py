"""`twin import-rosbag`: a ROS bag of a real arm -> a project MCAP log, with the twin checking
the robot (pose_check, pose_consistency, tracking_error) in the summary.

A command module of the CLI (composition root): `register(sub)` adds the subcommand;
`import_rosbag(...)` is the work, usable by `twin replay`/`twin info` to import a bag on the
fly. Exit code 2 on a bad bag or flag (BagError, an InputError).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import robots
from monitors.envelope.robot_checks import (
    PoseConsistency,
    TrackingError,
    best_pose_lag,
    pose_check,
    tracking_summary,
)
from twin.cli.args import COMMANDS, HelpFormatter, add_json, pose_rate
from twin.fk import batch_poses
from twin.jsonio import write_json
from twin.logs import POSE_HZ, LogWriter
from twin.logs.trajectory import write_robot_data
from twin.ros.bag import BagRecording, read_bag
from twin.types import Trajectory


def check_robot(rec: BagRecording, fit_seconds: float | None = 2.0) -> dict[str, Any]:
    """Per arm: pose_check + pose_consistency (where the bag has the robot's pose) and
    tracking_error (where it has setpoints)."""
    traj = rec.trajectory
    out: dict[str, Any] = {}
    for arm, record in rec.arms.items():
        robot = robots.load(record.robot)
        q = traj.arms[arm].q
        res: dict[str, Any] = {}
        if record.measured_pose is not None:
            twin_T = batch_poses(robot, q)
            lag, pose = 0.0, record.measured_pose
            if record.measured_cp is not None:  # own stamps: find the cycle offset
                lag, pose = best_pose_lag(traj.t, twin_T, *record.measured_cp, fit_seconds)
            rule = PoseConsistency(fit_seconds=fit_seconds).fit(traj.t, twin_T, pose)
            res["paired_pose"] = pose  # at the chosen lag: what the log's measured_pose holds
            res["pose_check"] = pose_check(rule.base_transform_, twin_T, pose)
            res["pose_check"]["pair_lag_s"] = lag
            fired = rule.run(arm, twin_T, pose)
            res["pose_consistency"] = _fired(fired, traj.t, rule.jump_mm, "mm over baseline")
            res["pose_consistency"]["baseline_mm"] = rule.baseline_mm_
            res["pose_consistency"]["bound_deg"] = rule.jump_deg
        if record.setpoint_q is not None:
            prismatic = np.array([_prismatic(robot, j) for j in robot.joint_names])
            rule = TrackingError().fit(robot.joint_names, prismatic)
            res["tracking_error"] = tracking_summary(rule, arm, q, record.setpoint_q, traj.t)
        out[arm] = res
    return out


def _prismatic(robot: robots.Robot, joint: str) -> bool:
    return robot.model.joints[robot.model.getJointId(joint)].shortname().startswith("JointModelP")


def _fired(fired: np.ndarray, t: np.ndarray, bound: float, unit: str) -> dict[str, Any]:
    first = np.flatnonzero(fired)
    return {
        "fired_samples": int(fired.sum()),
        "first_fired_t": float(t[first[0]]) if first.size else None,
        "bound": bound,
        "unit": unit,
    }


def summary(rec: BagRecording, checks: dict[str, Any]) -> dict[str, Any]:
    """The machine-readable result of an import (written by --json)."""
    traj = rec.trajectory
    arms = {}
    for arm, record in rec.arms.items():
        known = traj.arms[arm].jaw_known
        arms[arm] = {
            "source": record.source,
            "robot": record.robot,
            "topics": record.topics,
            "jaw": "measured" if known else "unknown",
            **{k: v for k, v in checks.get(arm, {}).items() if k != "paired_pose"},
        }
    skipped = [n for n in rec.notes if "jaw" in n]
    return {
        "bag": str(rec.path),
        "format": rec.format,
        "samples": len(traj),
        "duration_s": traj.duration,
        "rate_hz": traj.rate_hz,
        "start_ns": rec.start_ns,
        "dropped_samples": rec.dropped,
        "arms": arms,
        "skipped": skipped,
        "notes": rec.notes,
        "events": len(rec.events),
    }


def with_robot_data(rec: BagRecording, checks: dict[str, Any]) -> Trajectory:
    """The recording's trajectory with each arm's own poses (paired at the chosen cycle lag)
    and joint setpoints attached (`ArmJoints.measured_pose`, `setpoint_q`)."""
    traj = rec.trajectory
    arms = {
        arm: replace(
            a,
            measured_pose=checks.get(arm, {}).get("paired_pose"),
            setpoint_q=rec.arms[arm].setpoint_q if arm in rec.arms else None,
        )
        for arm, a in traj.arms.items()
    }
    return replace(traj, arms=arms)


def write_log(
    path: Path,
    rec: BagRecording,
    result: dict[str, Any],
    traj: Trajectory,
    pose_hz: float = POSE_HZ,
) -> Path:
    """The project log: /robot/joint_states, the robot's own poses and setpoints
    (/robot/<arm>/measured_pose, /robot/setpoint_joint_states), the bag's state/error texts
    and rule firings on /monitor/log; the arms drawn (tool poses, every link on /tf) at
    `pose_hz` (0: every sample)."""
    meta = dict(traj.meta)
    meta["robot_checks"] = {a: result["arms"][a] for a in rec.arms}
    if rec.start_ns > 0:  # absolute time: Foxglove shows the recording's own date
        meta["epoch_ns"] = int(rec.start_ns)
    robots_by_arm = traj.robots()
    logs = list(rec.events)
    for arm, res in result["arms"].items():
        for rule in ("pose_consistency",):
            if res.get(rule, {}).get("first_fired_t") is not None:
                logs.append(
                    (res[rule]["first_fired_t"], "warning", "twin", f"{rule} fired on {arm}")
                )
        for joint, r in res.get("tracking_error", {}).items():
            if r["first_fired_t"] is not None:
                text = f"tracking_error fired on {arm} {joint}"
                logs.append((r["first_fired_t"], "warning", "twin", text))
    info = {"robot": meta["robot"]}
    with LogWriter(path, meta, labels=[], info=info, pose_hz=pose_hz or math.inf) as w:
        for t, level, name, text in sorted(logs):
            w.log(t, level, text, name=name)
        for i, t in enumerate(traj.t.tolist()):
            w.joint_states(
                t,
                {a: j.q[i] for a, j in traj.arms.items()},
                {a: float(j.jaw[i]) for a, j in traj.arms.items()},
                robots_by_arm,
            )
        write_robot_data(w, traj)
    return path


def import_rosbag(
    bag: str | Path,
    out: str | Path,
    robot: str | None = None,
    arms: str | None = None,
    fit_seconds: float | None = 2.0,
    pose_hz: float = POSE_HZ,
) -> dict[str, Any]:
    """Read, check and write one bag (the arms drawn at `pose_hz`, 0: every sample); returns
    the summary."""
    rec = read_bag(bag, robot=robot, arms=arms)
    checks = check_robot(rec, fit_seconds)
    result = summary(rec, checks)
    write_log(Path(out), rec, result, with_robot_data(rec, checks), pose_hz)
    result["out"] = str(out)
    return result


def _fit_seconds(text: str) -> float | None:
    if text == "all":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not seconds or 'all'") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("must be > 0 (or 'all')")
    return value


def check_lines(arm: str, a: dict[str, Any]) -> list[str]:
    """Text lines of one arm's robot checks (the summary's arm entry, or a log's
    `twin.meta` `robot_checks` entry: what `twin info` prints)."""
    lines = [f"  {arm} <- {a['source']} ({a['robot']}), jaw {a['jaw']}"]
    pc = a.get("pose_check")
    if pc and pc.get("samples"):
        fired = a["pose_consistency"]["fired_samples"]
        lines.append(
            f"    pose_check: median {pc['median_mm']:.3f} mm, p99 {pc['p99_mm']:.3f} mm, "
            f"max {pc['max_mm']:.3f} mm, median {pc['median_deg']:.3f} deg, "
            f"max {pc['max_deg']:.3f} deg; pose_consistency fired {fired} samples"
        )
    elif pc is not None:
        lines.append("    pose_check: no sample with both a joint state and a robot pose")
    if te := a.get("tracking_error"):
        worst = ", ".join(f"{j} {r['max']:.3g}" for j, r in te.items() if r["max"] is not None)
        fired = [j for j, r in te.items() if r["fired_samples"]] or ["none"]
        lines.append(
            f"    tracking_error max: {worst or 'no setpoints'}; fired: {', '.join(fired)}"
        )
    return lines


def print_summary(result: dict[str, Any], file: Any = None) -> None:
    """One screen: samples, rate, per arm the jaw, pose check and tracking."""
    lines = [
        f"{result['bag']} ({result['format']}): {result['samples']} samples, "
        f"{result['duration_s']:.2f} s at {result['rate_hz']:.1f} Hz, "
        f"{result['dropped_samples']} dropped"
    ]
    for arm, a in result["arms"].items():
        lines += check_lines(arm, a)
    lines += [f"  note: {note}" for note in result["notes"]]
    print("\n".join(lines), file=file or sys.stdout)


def cmd_import_rosbag(args: argparse.Namespace) -> int:
    """Import a ROS bag (dVRK CRTK topics or Raven II ravenstate) into a project log."""
    result = import_rosbag(
        args.bag, args.out, args.robot, args.arms, args.fit_seconds, args.pose_rate
    )
    if args.json:
        write_json(args.json, result)
    print_summary(result)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `import-rosbag` to the CLI."""
    p = sub.add_parser(
        "import-rosbag",
        help=COMMANDS["import-rosbag"],
        description=COMMANDS["import-rosbag"],
        formatter_class=HelpFormatter,
    )
    p.add_argument("bag", help="the bag: a .bag file, a ROS 2 bag folder, .db3 or .mcap")
    p.add_argument("--out", required=True, metavar="LOG.mcap", help="the project log to write")
    p.add_argument(
        "--robot",
        choices=("dvrk_psm", "raven2"),
        help="which robot the bag holds (default: from the topics)",
    )
    p.add_argument(
        "--arms",
        metavar="SRC=ARM,...",
        help="which bag arm is which twin arm (default PSM1=left,PSM2=right; Raven "
        "gold=left,green=right)",
    )
    p.add_argument(
        "--fit-seconds",
        type=_fit_seconds,
        default=2.0,
        metavar="S",
        help="fit the base transform over the first S seconds (default 2; 'all': all of it)",
    )
    p.add_argument(
        "--pose-rate",
        type=pose_rate,
        default=POSE_HZ,
        metavar="HZ",
        help="rate of the tool poses and every link on /tf, for Foxglove (default 100; 'all': "
        "every sample)",
    )
    add_json(p)
    p.set_defaults(func=cmd_import_rosbag)
