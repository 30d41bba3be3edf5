"""What a replay writes and shows besides the monitor itself: the output MCAP file
(`ReplayWriter`: the input topics copied verbatim, tool poses at a display rate, context,
alarms and log lines), the live status line (`StatusLine`) and the end-of-replay summary
(`summarize`, `summary_lines`). `viz.loops.replay_loop` runs the loop that feeds them.
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from monitors.alarms.fusion import Alarm
from monitors.evaluation import metrics
from monitors.monitor import Monitor, Sample, tick_mask
from twin.logs import (
    LogWriter,
)
from twin.logs.blocks import robot_poses
from twin.logs.robot_frames import link_tree
from viz.loops.markers import MARGIN_HZ, AlarmMarkers, Clock, ToolPaths

if TYPE_CHECKING:
    from viz.loops.replay_loop import LogSource, ReplayResult

STATUS_HZ = 10.0
FRAME_BLOCK = 256  # input frames copied per block (a quarter second at 1 kHz)
POSE_HZ = 100.0  # default rate of /robot/<arm>/tool_pose in the output (a display rate)


# ---------------------------------------------------------------- the output file


def pose_mask(t: np.ndarray, rate_hz: float | None) -> list[bool] | None:
    """The samples that get a tool pose at `rate_hz` (the model clock's rule, `tick_mask`:
    where floor((t - t0) * rate) advances); None (every sample) for None or 0."""
    if not rate_hz:
        return None
    return tick_mask(np.asarray(t, dtype=float), float(rate_hz)).tolist()


class ReplayWriter:
    """The replay's MCAP output: input topics, tool poses, context, alarms and log lines.

    The input's frame messages are copied verbatim (`sample(..., raw=...)`); labels and faults
    are written where they change. Tool poses (for viewing in Foxglove) go out at
    `pose_rate_hz` on the log's timeline (default 100 Hz; None or 0: every sample).
    Samples at or before the last time written are skipped, so a replay that seeks back
    (and recomputes the same outputs) keeps the file in time order.
    """

    def __init__(
        self,
        path: str | Path,
        source: LogSource,
        monitor: Monitor,
        pose_rate_hz: float | None = POSE_HZ,
    ) -> None:
        self.source = source
        meta = dict(source.meta)
        meta["replay"] = {"source": str(source.path), "monitor": monitor.describe()}
        present = [
            n
            for n in ("gesture", "erroneous", "error_onset", "fault")
            if getattr(source.log, n) is not None
        ]
        self.w = self._log_writer(path, meta, present, {"rate_hz": f"{source.rate_hz:.9g}"})
        self.path = Path(path)
        self.classes = (
            [str(c) for c in monitor.classifier.classes_] if monitor.uses_context else None
        )
        self.last_t = -math.inf
        self._labels: tuple | None = None
        self._changes = source.label_changes()
        self._poses = pose_mask(source.t, pose_rate_hz)
        self.pose_rate_hz = pose_rate_hz or None
        self.written = 0
        # the input frames, copied in blocks (`LogWriter.raw_block`) into a file; at once elsewhere
        self._block = FRAME_BLOCK if type(self.w) is LogWriter else 1
        self._frames_t: list[float] = []
        self._frames: list[tuple[tuple[str, bytes], ...]] = []
        self._poses_t: list[float] = []  # pose times of the block, with (q, jaw) per arm
        self._poses_q: list[tuple[dict, dict]] = []
        self.markers = AlarmMarkers(list(source.arms))  # Foxglove: a marker per arm
        self.paths = ToolPaths(list(source.arms))  # and the tool's recent path
        self._margin_clock = Clock(MARGIN_HZ)
        self._margin_of: Any = None  # () -> (margin, rule, arm) | None: `watch`
        self._gesture = ""

    def watch(self, stream: Any) -> None:
        """The monitor stream whose envelope margin goes on /monitor/envelope (`MARGIN_HZ`)."""
        self._margin_of = getattr(stream, "envelope_margin", None)

    def _log_writer(self, path, meta: dict, labels: list[str], info: dict) -> LogWriter:
        """Where the messages go: an MCAP file (viz.loops.foxglove_server overrides it: a live
        server)."""
        return LogWriter(path, meta, labels=labels, info=info)

    def sample(
        self, i: int, s: Sample, out, raw: tuple[tuple[str, bytes], ...] | None = None
    ) -> bool:
        """Write one processed sample; False when it was written before (after a seek).
        `raw`: the frame's input messages as bytes (`LogSource.payloads`), copied as they are;
        None: encoded from the sample."""
        if not s.t > self.last_t:
            return False
        if self._changes[i] or self._labels is None:  # else no label changed: nothing to write
            self._write_labels(s.t, self.source.labels(i))
        w = self.w
        if raw is not None:
            self._frames_t.append(s.t)
            self._frames.append(raw)
            if len(self._frames) >= self._block:
                self._write_frames()
        elif s.q is not None:
            w.joint_states(s.t, s.q, s.jaw, self.source.robots)
        else:
            for arm, k in s.kin.items():
                w.kinematics(s.t, arm, k)
        if self._pose_due(i, s.t):  # the arms drawn from their joints (every link on /tf)
            if s.q is not None and self._block > 1:  # in blocks, with the frames
                self._poses_t.append(s.t)
                self._poses_q.append((dict(s.q), dict(s.jaw)))
                if len(self._poses_t) >= FRAME_BLOCK // 8:
                    self._write_poses()
            for arm, k in out.kin.items():
                if s.q is not None and self._block == 1:
                    w.robot_pose(s.t, arm, self.source.robots[arm], s.q[arm], s.jaw[arm])
                elif s.q is None:
                    w.kinematics_pose(s.t, arm, k)
        if out.tick and self.classes is not None and out.posterior is not None:
            post = dict(zip(self.classes, np.asarray(out.posterior).tolist(), strict=True))
            p = float(out.p_unsafe)
            w.context(s.t, out.gesture, post, p if math.isfinite(p) else None)
        if self._margin_of is not None and self._margin_clock.due(s.t):
            m = self._margin_of()
            if m is not None:
                w.envelope_margin(s.t, *m)
        self.paths.push(s.t, out.kin)
        if self.classes is not None and out.gesture:
            self._gesture = out.gesture
        if self.markers.due(s.t):
            if self.classes is None:
                self._gesture = self._labelled(i)
            self._markers(s.t)
        self.last_t = s.t
        self.written += 1
        return True

    def _labelled(self, i: int) -> str:
        g = self.source.log.gesture
        return f"{g[i]} (label)" if g is not None and g[i] else ""

    def _markers(self, t: float) -> None:
        for arm, (state, text) in self.markers.states(self._gesture).items():
            self.w.scene(t, arm, state, text, self.paths.points(arm))

    def _write_frames(self) -> None:
        """The buffered input frames, one block per topic (time order per topic holds), and
        the buffered poses."""
        self._write_poses()
        if not self._frames:
            return
        t, frames = self._frames_t, self._frames
        self._frames_t, self._frames = [], []
        for k, (topic, _) in enumerate(frames[0]):
            self.w.raw_block(topic, t, [f[k][1] for f in frames])

    def _write_poses(self) -> None:
        """The buffered poses as one block (`twin.logs.blocks.robot_poses`)."""
        if self._poses_t:
            t, qs = np.array(self._poses_t), self._poses_q
            self._poses_t, self._poses_q = [], []
            arms = {
                a: (r, np.array([q[a] for q, _ in qs]), np.array([j[a] for _, j in qs], float))
                for a, r in self.source.robots.items()
            }
            if all(link_tree(r) for r in self.source.robots.values()):
                robot_poses(self.w, t, arms)
            else:
                for k, ti in enumerate(t.tolist()):
                    for a, (r, q, j) in arms.items():
                        self.w.robot_pose(ti, a, r, q[k], float(j[k]))

    def _pose_due(self, i: int, t: float) -> bool:
        """Does sample i (time t) get a tool pose? (viz.loops.live_loop decides by t, online)"""
        return self._poses is None or self._poses[i]

    def _write_labels(self, t: float, labels: tuple) -> None:
        g, err, onset, fault = labels
        prev = self._labels or (None, None, None, "")
        if self.source.log.gesture is not None and g != prev[0]:
            self.w.gesture(t, g)
        same_onset = onset == prev[2] or (math.isnan(onset) and prev[2] is not None)
        if self.source.labelled and (err != prev[1] or not same_onset):
            self.w.error(t, err, onset)
        if self.source.log.fault is not None and fault != prev[3]:
            if prev[3]:
                self._fault(t, prev[3], False)
            if fault:
                self._fault(t, fault, True)
        self._labels = labels

    def _fault(self, t: float, label: str, active: bool) -> None:
        parts = self.source.fault_parts(label)
        target = "+".join(p["target"] for p in parts)
        arm = "+".join(p["arm"] for p in parts)
        self.w.fault(t, label, target, None, active, arm)

    def alarm(self, t: float, alarm: Alarm, truth: str, event: str) -> None:
        """An alarm starting or ending at t, on /monitor/alarm and as a /monitor/log line."""
        if not t >= self.last_t:
            return
        self.w.alarm(t, {**alarm.to_dict(), "gesture_truth": truth, "event": event})
        (self.markers.start if event == "start" else self.markers.end)(alarm)
        if self.markers.due(t, changed=True):
            self._markers(t)
        if event == "start":
            self.w.log(t, "warning", f"alarm start: {describe_alarm(alarm, truth)}")
        else:
            self.w.log(t, "info", f"alarm end: {alarm.source} after {t - alarm.start:.2f} s")

    def note(self, t: float, text: str) -> None:
        self.w.log(max(t, 0.0), "info", text)

    def close(self) -> None:
        try:
            self._write_frames()
        finally:
            self.w.close()


def describe_alarm(a: Alarm | dict, truth: str = "") -> str:
    """'envelope in G5: reason' (the labelled gesture where the monitor has none)."""
    d = a if isinstance(a, dict) else a.to_dict()
    g = d.get("gesture") or (f"{truth} (label)" if truth else "?")
    return f"{d['source']} in {g}: {d['reason']}"


# ---------------------------------------------------------------- the status line


class StatusLine:
    """A one-line status, rewritten in place (\\r) on a terminal at <= 10 Hz; on anything
    else only the alarm events are printed, one line each."""

    def __init__(
        self, stream: TextIO | None = None, enabled: bool = True, redraw: bool = True
    ) -> None:
        """`enabled` False: nothing at all; `redraw` False: the alarm lines only (--quiet)."""
        self.stream = stream or sys.stderr
        self.enabled = enabled
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.tty = enabled and redraw and tty
        self._next = 0.0
        self._width = 0

    def update(self, t: float, gesture: str, p: float, active: list[str], force=False) -> None:
        if not self.tty:
            return
        now = time.perf_counter()
        if now < self._next and not force:
            return
        self._next = now + 1.0 / STATUS_HZ
        alarms = ", ".join(active) if active else "none"
        text = f"t {t:8.2f} s  gesture {gesture or '-':>4s}  p_unsafe {p:4.2f}  alarms: {alarms}"
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)

    def event(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
            self._next = 0.0
        self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


# ---------------------------------------------------------------- summary


def summarize(r: ReplayResult) -> dict:
    """The machine-readable summary of a replay (what --json writes)."""
    src, mon = r.source, r.monitor
    lat = r.latency_us
    by_source = Counter(a["source"] for a in r.alarms)
    key = "gesture" if mon.uses_context or mon.config.setup == "perfect-boundaries" else None
    by_gesture: dict[str, dict[str, int]] = {}
    for a in r.alarms:
        g = (a[key] if key else a.get("gesture_truth")) or "?"
        by_gesture.setdefault(g, Counter())[a["source"]] += 1
    s: dict[str, Any] = {
        "log": str(src.path),
        "monitor": mon.describe(),
        "setup": mon.config.setup,
        "envelope_only": not mon.uses_context and not mon.uses_detectors,
        "samples": int(r.processed),
        "log_s": float(r.last_t),
        "wall_s": float(r.wall_s),
        "complete": bool(r.complete),
        "stopped": r.stopped,
        "step_us": {
            "median": float(np.median(lat)) if len(lat) else math.nan,
            "p99": float(np.percentile(lat, 99)) if len(lat) else math.nan,
            "max": float(lat.max()) if len(lat) else math.nan,
        },
        "alarms": r.alarms,
        "alarms_by_source": dict(by_source),
        "alarms_by_gesture": {g: dict(c) for g, c in sorted(by_gesture.items())},
        "alarms_by": "estimated gesture" if key else "labelled gesture",
        "out": str(r.out) if r.out else None,
        "warnings": src.warnings,
    }
    if src.labelled:
        s["erroneous_gestures"] = _detections(r)
    return s


def _detections(r: ReplayResult) -> list[dict]:
    """Per labelled erroneous gesture (up to where the replay got): detected, reaction time."""
    lg = r.source.log
    n = int(np.searchsorted(lg.t, lg.t[0] + r.last_t, side="right")) if r.processed else 0
    t, err = lg.t[:n], np.asarray(lg.erroneous[:n], bool)
    gesture = np.asarray(lg.gesture[:n]) if lg.gesture is not None else None
    onset = np.asarray(lg.error_onset[:n]) if lg.error_onset is not None else None
    react = metrics.reaction_times(t, err, r.alarm[:n], onset, gesture)
    segs = metrics.erroneous_segments(err, gesture)
    out = []
    for (a, b), rt in zip(segs, react, strict=True):
        out.append(
            {
                "gesture": str(gesture[a]) if gesture is not None else "",
                "start": float(t[a]),
                "end": float(t[b - 1]),
                "detected": bool(np.isfinite(rt)),
                "reaction_ms": float(rt * 1e3) if np.isfinite(rt) else None,
            }
        )
    return out


def summary_lines(s: dict) -> list[str]:
    """The one-screen summary printed at the end of `twin replay`."""
    rate = s["log_s"] / s["wall_s"] if s["wall_s"] > 0 else math.inf
    lines = [
        f"replay {s['log']}: {s['samples']} samples, {s['log_s']:.2f} s of log in "
        f"{s['wall_s']:.2f} s ({rate:.1f}x real time)"
        + ("" if s["complete"] else f" — stopped early ({s['stopped']})"),
        f"  monitor: {s['monitor']}",
    ]
    if s["envelope_only"]:
        lines.append("  (no --models: robot envelope rules only; no gesture estimate)")
    st = s["step_us"]
    lines.append(f"  Monitor.step: median {st['median']:.0f} us, p99 {st['p99']:.0f} us")
    n = len(s["alarms"])
    src = ", ".join(f"{k} {v}" for k, v in sorted(s["alarms_by_source"].items()))
    lines.append(f"  alarms: {n}" + (f" ({src})" if n else ""))
    for g, c in s["alarms_by_gesture"].items():
        lines.append(f"    {g:>4s}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())))
    if n:
        lines.append(f"    (grouped by {s['alarms_by']})")
    if "erroneous_gestures" in s:
        eg = s["erroneous_gestures"]
        found = [e for e in eg if e["detected"]]
        lines.append(
            f"  erroneous gestures: {len(eg)} labelled, {len(found)} detected, "
            f"{len(eg) - len(found)} missed"
        )
        for e in eg:
            rt = f"reaction {e['reaction_ms']:+.0f} ms" if e["detected"] else "missed"
            lines.append(f"    {e['gesture']:>4s} {e['start']:7.2f}-{e['end']:.2f} s: {rt}")
        if found:
            lines.append("    (reaction = error time - first alarm; + = before the error)")
    for w in s["warnings"]:
        lines.append(f"  warning: {w}")
    if s["out"]:
        lines.append(f"  wrote {s['out']}")
    return lines
