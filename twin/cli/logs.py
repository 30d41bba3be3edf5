"""`twin info` (what a log holds, as one screen of text or JSON) and `twin import-jigsaws`
(a JIGSAWS task folder as logs)."""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from robots.errors import InputError
from twin.cli.args import add_command, add_json, add_labels, add_quiet, labels_arg, write_json
from twin.cli.bagged import as_log, jaw_skipped, robot_check_lines
from twin.jigsaws.reconstruct import reconstruct_trial, to_trajectory
from twin.jigsaws.task import JigsawsTask, index_entry, log_meta, write_log
from twin.logs import Log, LogWarning, read_log
from twin.progress import progress
from twin.types import gesture_key


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "import-jigsaws", cmd_import_jigsaws)
    p.add_argument(
        "task_dir", metavar="TASK_DIR", help="a JIGSAWS task folder, e.g. jigsaws/Needle_Passing"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (logs, index.json)")
    add_labels(
        p,
        "error labels: 'consensus [PATH]' (default PATH TASK_DIR/error_labels) or "
        "'dsn2020 PATH' (folder of failure_times_G*.csv); put TASK_DIR first",
    )
    p.add_argument(
        "--reconstruct-joints",
        action="store_true",
        help="also recover PSM joint streams (twin.jigsaws.reconstruct), write /robot/joint_states",
    )
    add_quiet(p)
    add_json(p, "index.json's content")
    p = add_command(sub, "info", cmd_info)
    p.add_argument("log", metavar="LOG", help="an MCAP log or a ROS bag (imported on the fly)")
    add_json(p, "the same facts")


# ---------------------------------------------------------------- info


def cmd_info(args: argparse.Namespace) -> int:
    """Print topics, duration, rate, arms, gestures, errors, faults and alarms of a log."""
    with as_log(args.log) as (path, imported), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        log = read_log(path)
        extra = robot_check_lines(log.meta) + jaw_skipped(_jaw_known(log))
        head = [] if imported is None else [f"bag: {args.log} ({imported['format']}), imported"]
        print("\n".join(head + info_lines(log) + extra))
        facts = info_dict(log) | {"warnings": [str(w.message) for w in caught]}
    for w in caught:
        print(f"twin info: warning: {w.message}", file=sys.stderr)
    if imported is not None:
        facts |= {"path": str(args.log), "rosbag": imported}
    write_json(args.json, facts)
    return 0


def _jaw_known(log: Log) -> dict[str, bool]:
    arms = log.trajectory.arms if log.trajectory is not None else {}
    return {a: j.jaw_known for a, j in arms.items()}


def info_dict(log: Log) -> dict[str, Any]:
    """The facts `twin info` prints, as a JSON-ready dict."""
    gestures = Counter(log.gesture.tolist()) if log.gesture is not None else {}
    return {
        "path": str(log.path),
        "bytes": log.path.stat().st_size if log.path.exists() else 0,
        "truncated": log.truncated,
        "meta": log.info,
        "frames": len(log.t),
        "duration_s": log.duration,
        "rate_hz": log.rate_hz,
        "robots": log.robots,
        "kinematics_arms": list(log.kinematics.arms) if log.kinematics is not None else [],
        "topics": log.topics,
        "gesture_frames": dict(gestures),
        "erroneous_frames": int(np.sum(log.erroneous)) if log.erroneous is not None else None,
        "fault_events": len(log.faults),
        "alarm_messages": len(log.alarms),
    }


def info_lines(log: Log) -> list[str]:
    """A one-screen summary of a log: topics, duration, rate, arms, labels, faults, alarms."""
    size = log.path.stat().st_size if log.path.exists() else 0
    lines = [f"log: {log.path} ({size / 1e6:.2f} MB{', TRUNCATED' if log.truncated else ''})"]
    shown = {k: v for k, v in log.info.items() if v and k not in ("format", "format_version")}
    if shown:
        lines.append("meta: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
    n = len(log.t)
    step = float(np.median(np.diff(log.t))) if n > 1 else 0.0
    lines.append(
        f"frames: {n} over {log.duration:.3f} s, rate {log.rate_hz:.6g} Hz"
        + (f" (median step {step * 1e3:.4g} ms)" if n > 1 else "")
    )
    if log.robots:
        lines.append("arms: " + ", ".join(f"{a}={r}" for a, r in log.robots.items()))
    if log.kinematics is not None:
        lines.append(
            f"kinematics: {', '.join(log.kinematics.arms)} ({len(log.kinematics)} "
            "frames, 19 variables)"
        )
    lines.append("topics:")
    lines += [f"  {topic:<28s} {count:>9d}" for topic, count in log.topics.items()]
    lines += _label_lines(log)
    return lines


def _share(mask: np.ndarray) -> str:
    return f"{int(mask.sum())} frames ({100.0 * mask.mean():.1f}%)" if len(mask) else "0 frames"


def _label_lines(log: Log) -> list[str]:
    out = []
    if log.gesture is not None:
        counts = Counter(log.gesture.tolist())
        order = sorted(counts, key=lambda g: (g == "", gesture_key(g)))
        out.append(
            "gestures: "
            + ", ".join(
                f"{g or 'unlabelled'} {counts[g]} ({100.0 * counts[g] / len(log.gesture):.1f}%)"
                for g in order
            )
        )
    if log.erroneous is not None:
        e = log.erroneous.astype(bool)
        segs = int(np.sum(e[1:] & ~e[:-1]) + (e[0] if len(e) else 0))
        onsets = (
            np.unique(log.error_onset[np.isfinite(log.error_onset)])
            if (log.error_onset is not None)
            else np.zeros(0)
        )
        out.append(
            f"errors: {segs} erroneous segments, {_share(e)} erroneous, "
            f"{len(onsets)} onsets" + (f" (first {onsets[0]:.3f} s)" if len(onsets) else "")
        )
    if log.faults:
        on = [f for f in log.faults if f.get("active")]
        out.append(
            f"faults: {len(log.faults)} events, {len(on)} activations: "
            + ", ".join(
                f"{f['scenario_id']}@{f['t']:.3f}s" + (f" {f['target']}" if f.get("target") else "")
                for f in on[:8]
            )
            + (" ..." if len(on) > 8 else "")
        )
        if log.fault is not None:
            out.append(f"  fault active: {_share(log.fault != '')}")
    if log.contexts:
        out.append(f"contexts: {len(log.contexts)} estimates")
    starts = log.alarm_starts()
    ended = len(log.alarms) - len(starts)
    out.append(f"alarms: {len(starts)}" + (f" ({ended} end events)" if ended else ""))
    for a in starts[:10]:
        keys = ("gesture", "source", "arm", "reason", "score")
        extra = ", ".join(f"{k}={a[k]}" for k in keys if a.get(k) not in (None, ""))
        out.append(f"  t={a['t']:.3f}s {extra}")
    if len(starts) > 10:
        out.append(f"  ... {len(starts) - 10} more")
    if log.messages:
        levels = Counter(m["level"] for m in log.messages)
        names = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
        out.append(
            f"log messages: {len(log.messages)} ("
            + ", ".join(f"{names.get(k, k)} {v}" for k, v in sorted(levels.items()))
            + ")"
        )
    return out


# ---------------------------------------------------------------- import-jigsaws


def cmd_import_jigsaws(args: argparse.Namespace) -> int:
    """JIGSAWS task folder -> one kinematics-level MCAP log per trial + index.json."""
    if not Path(args.task_dir).is_dir():
        raise InputError(f"no such folder: {args.task_dir}")
    kind, path = labels_arg(args.labels)
    t0 = time.perf_counter()
    out = Path(args.out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        task = JigsawsTask(args.task_dir, kind, path)
        out.mkdir(parents=True, exist_ok=True)
        entries = []
        for trial in progress(task, task.task, "trial", total=len(task)):
            joints, figures = _reconstruct(trial) if args.reconstruct_joints else (None, None)
            write_log(trial, out / f"{trial.name}.mcap", joints)
            entries.append(index_entry(trial, f"{trial.name}.mcap"))
            if figures:
                entries[-1]["reconstruction"] = figures
    index = {
        "task": task.task,
        "source": str(task.dir),
        "labels": kind,
        "labels_path": str(task.labels_path) if task.labels_path else None,
        "rate_hz": 30.0,
        "trials": entries,
        "totals": _totals(entries),
        "warnings": [str(w.message) for w in caught],
    }
    write_json(out / "index.json", index)
    write_json(args.json, index)
    _print_import_summary(index, out, time.perf_counter() - t0)
    return 0


def _totals(entries: list[dict[str, Any]]) -> dict[str, int]:
    return {
        "trials": len(entries),
        "transcribed": sum(e["transcribed"] for e in entries),
        "frames": sum(e["n_frames"] for e in entries),
        "gesture_segments": sum(sum(e["gestures"].values()) for e in entries),
        "labelled_segments": sum(e["labelled_segments"] for e in entries),
        "erroneous_segments": sum(e["erroneous_segments"] for e in entries),
    }


def _reconstruct(trial) -> tuple:
    """A trial's joint streams (twin.jigsaws.reconstruct) and their per-arm figures for
    index.json."""
    recon = reconstruct_trial(trial.kinematics, sweep=False)
    traj = to_trajectory(trial.kinematics, recon, meta=log_meta(trial))
    figures = {
        arm: {
            "position_residual_max_mm": float(r.position_residual.max() * 1e3),
            "orientation_residual_max_deg": float(np.degrees(r.orientation_residual.max())),
            "inside_limits": float(r.fraction_inside_limits),
            "min_margin_fraction": float(r.min_margin_fraction),
        }
        for arm, r in recon.items()
    }
    return traj, figures


def _print_import_summary(index: dict, out: Path, seconds: float) -> None:
    tot, entries = index["totals"], index["trials"]
    gestures: Counter = Counter()
    for e in entries:
        gestures.update(e["gestures"])
    hours = tot["frames"] / index["rate_hz"] / 3600
    print(
        f"{index['task']}: {tot['trials']} trials ({tot['transcribed']} transcribed), "
        f"{tot['frames']} frames ({hours:.2f} h at {index['rate_hz']:.0f} Hz)"
    )
    print(f"  users: {' '.join(sorted({e['user'] for e in entries}))}")
    order = sorted(gestures, key=gesture_key)
    print(
        f"  gesture segments: {tot['gesture_segments']} "
        f"({', '.join(f'{g} {gestures[g]}' for g in order)})"
    )
    if index["labels"]:
        print(
            f"  error labels ({index['labels']}, {index['labels_path']}): "
            f"{tot['labelled_segments']} segments labelled, "
            f"{tot['erroneous_segments']} erroneous"
        )
    else:
        print("  error labels: none read")
    for w in index["warnings"][:5]:
        print(f"  warning: {w}")
    if len(index["warnings"]) > 5:
        print(f"  ... {len(index['warnings']) - 5} more warnings in index.json")
    print(f"  wrote {tot['trials']} MCAP logs and index.json to {out} in {seconds:.1f} s")
