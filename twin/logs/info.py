"""`twin info`: a one-screen summary of a log (topics, duration, rate, labels, faults, alarms).

Alarms are counted by their start events: a replayed log holds one /monitor/alarm message when
an alarm starts and one when it ends (`end` set), and only the first is an alarm.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from twin.logs.reader import Log


def alarm_starts(alarms: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The alarm events that start an alarm (not the end events of a replay)."""
    return [a for a in alarms if not _is_end(a)]


def _is_end(a: dict[str, Any]) -> bool:
    return a.get("event") == "end"  # viz/replay.py writes event "start" and "end"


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
        order = sorted(counts, key=lambda g: (g == "", int(g[1:]) if g[1:].isdigit() else 99, g))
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
    starts = alarm_starts(log.alarms)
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
