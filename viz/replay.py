"""Replay of a log through the twin and the monitor (`twin replay`) and playback of a
recorded log (`twin view`).

`LogSource` reads and checks a whole log once (`read_log`: a corrupt one is refused before
anything runs), then streams its frames sample by sample from the checked arrays — joint-level
logs frame by frame, kinematics-level logs (JIGSAWS) row by row — and, for the output file,
the frames' original message bytes (`twin.logs.iter_payloads`), which are copied verbatim
instead of being decoded and encoded again. `Replay` feeds each sample to `Monitor.step` — the
real-time path — paced at wall-clock speed times `speed` or as fast as possible, and sends what
it computes to three optional sinks: an MCAP file (`ReplayWriter`: the input topics plus tool
poses at a display rate, context, alarms and log lines), the live status line (`StatusLine`)
and the browser view (`viz.view.View`, whose playback controls it obeys). `Playback` of a
recorded log shows the log's own labels, context and alarms.

Whatever stops a replay (the end, Ctrl-C, a bad message half-way), the output file is closed
and complete up to the last sample processed.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import warnings
from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from monitors import metrics
from monitors.data import Recording, from_trajectory
from monitors.envelope import Envelope
from monitors.fusion import Alarm
from monitors.monitor import Monitor, MonitorConfig, Sample, tick_mask
from twin.logs import (
    JOINT_STATES,
    LogError,
    LogWarning,
    LogWriter,
    iter_payloads,
    kinematics_topic,
    read_log,
)
from twin.types import N_KIN, Kinematics

STATUS_HZ = 10.0
POSE_HZ = 100.0  # default rate of /robot/<arm>/tool_pose in the output (a display rate)
PUBLISH_HZ = 120.0  # frames handed to the view per wall second (it shows <= 60 of them)
POLL_S = 0.02  # how often a paused replay looks at the controls


# ---------------------------------------------------------------- the source


@dataclass
class LogSource:
    """A log to replay: its frame times, labels, faults and metadata, and a sample stream."""

    path: Path
    log: Any  # twin.logs.Log
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def open(cls, path: str | Path) -> LogSource:
        """Read and check the whole log (LogError when it is corrupt)."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LogWarning)
            log = read_log(path)
        return cls(Path(path), log, [str(w.message) for w in caught])

    @property
    def joints(self) -> bool:
        return self.log.trajectory is not None

    @property
    def t(self) -> np.ndarray:
        return self.log.t

    @property
    def meta(self) -> dict:
        return self.log.meta

    @property
    def robots(self) -> dict[str, str]:
        return dict(self.log.robots)

    @property
    def arms(self) -> tuple[str, ...]:
        if self.joints:
            return tuple(self.log.trajectory.arms)
        return tuple(self.log.kinematics.arms)

    @property
    def rate_hz(self) -> float:
        return float(self.log.rate_hz)

    @property
    def labelled(self) -> bool:
        return self.log.erroneous is not None

    def labels(self, i: int) -> tuple[str, bool, float, str]:
        """(gesture, erroneous, error onset, fault label) at frame i."""
        lg = self.log
        i = min(i, len(lg.t) - 1)
        return (
            str(lg.gesture[i]) if lg.gesture is not None else "",
            bool(lg.erroneous[i]) if lg.erroneous is not None else False,
            float(lg.error_onset[i]) if lg.error_onset is not None else math.nan,
            str(lg.fault[i]) if lg.fault is not None else "",
        )

    def fault_parts(self, label: str) -> list[dict]:
        """The faults behind a fault label ("a+b"): id, target and arm from meta/faults."""
        if not label:
            return []
        known = {f.get("id"): f for f in self.meta.get("scenario", {}).get("faults", [])}
        for ev in self.log.faults:  # a live /faults message may carry target and arm itself
            if ev.get("target"):
                known.setdefault(ev.get("scenario_id"), {"target": ev["target"], "arm": ev["arm"]})
        parts = []
        for fid in label.split("+"):
            f = known.get(fid, {})
            parts.append({"id": fid, "target": f.get("target", ""), "arm": f.get("arm", "")})
        return parts

    def recording(self, kinematics: bool = True) -> Recording:
        """The log as a Recording (e.g. for `Monitor.run`, or `check_compatible` to judge it
        against a model). `kinematics=False` skips the twin's batch run over a joint-level
        log (0.2 s for 60 s at 1 kHz) and leaves zeros in its place: enough for
        `check_compatible`, which looks at arms, robots, rate and gestures only."""
        lg = self.log
        if self.joints and not kinematics:
            zeros = np.broadcast_to(np.zeros(N_KIN), (len(lg.t), N_KIN))  # no memory
            kin = Kinematics(lg.t, {a: zeros for a in lg.trajectory.arms})
            return from_trajectory(lg.trajectory, self.path.stem, kin=kin)
        if self.joints:
            return from_trajectory(lg.trajectory, self.path.stem)
        n = len(lg.t)
        gesture = lg.gesture if lg.gesture is not None else np.full(n, "")
        return Recording(
            self.path.stem,
            lg.kinematics,
            None,
            np.asarray(gesture).astype("<U8"),
            np.zeros(n, bool) if lg.erroneous is None else np.asarray(lg.erroneous, bool),
            np.full(n, np.nan) if lg.error_onset is None else np.asarray(lg.error_onset),
            meta=dict(lg.meta),
        )

    @cached_property
    def gestures(self) -> list[str]:
        """The labelled gesture per frame ("" where none), as Python strings."""
        g = self.log.gesture
        return [""] * len(self.t) if g is None else [str(x) for x in g]

    def samples(self) -> Iterator[tuple[int, Sample]]:
        """(frame index, Sample) in time order, from the start: the frames `open` read and
        checked (the same values a frame-by-frame decode of the file gives)."""
        g = self.gestures
        if self.joints:
            arms = self.log.trajectory.arms
            names = tuple(arms)
            Q = [arms[a].q for a in names]
            J = [arms[a].jaw.tolist() for a in names]
            for i, ti in enumerate(self.t.tolist()):
                q = {a: Qa[i] for a, Qa in zip(names, Q, strict=True)}
                jaw = {a: Ja[i] for a, Ja in zip(names, J, strict=True)}
                yield i, Sample(ti, q=q, jaw=jaw, gesture_truth=g[i])
            return
        kin = self.log.kinematics
        for i, ti in enumerate(kin.t.tolist()):
            yield i, Sample(ti, kin={a: k[i] for a, k in kin.arms.items()}, gesture_truth=g[i])

    @property
    def frame_topics(self) -> tuple[str, ...]:
        """The input topics that carry the frames (what the output copies per sample)."""
        if self.joints:
            return (JOINT_STATES,)
        return tuple(kinematics_topic(a) for a in self.arms)

    def payloads(self) -> Iterator[tuple[tuple[str, bytes], ...]]:
        """Per frame, in step with `samples()`: the ((topic, message bytes), ...) of the frame
        as the file holds them (one joint-state message, or one kinematics message per arm)."""
        topics = self.frame_topics
        stream = iter_payloads(self.path, topics, warn=False)  # open() reported truncation
        if len(topics) == 1:
            yield from zip(stream)  # 1-tuples, made in C
            return
        pending = {tp: deque() for tp in topics}
        for tp, data in stream:
            pending[tp].append(data)
            if all(pending.values()):
                yield tuple((x, pending[x].popleft()) for x in topics)

    def label_changes(self) -> list[bool]:
        """Per frame: does any label (gesture, error, onset, fault) differ from the frame
        before? Frame 0 counts as a change."""
        lg, n = self.log, len(self.t)
        ch = np.zeros(n, dtype=bool)
        ch[:1] = True
        for x in (lg.gesture, lg.erroneous, lg.fault):
            if x is not None:
                x = np.asarray(x)
                ch[1:] |= x[1:] != x[:-1]
        if lg.error_onset is not None:
            o = np.asarray(lg.error_onset, dtype=float)
            same = (o[1:] == o[:-1]) | (np.isnan(o[1:]) & np.isnan(o[:-1]))
            ch[1:] |= ~same
        return ch.tolist()


def envelope_monitor(source: LogSource) -> Monitor:
    """The robot envelope rules only (no model): setup 'envelope', an unfitted Envelope."""
    robots = source.robots or {a: "dvrk_psm" for a in source.arms}  # JIGSAWS: PSM arms
    config = MonitorConfig(
        setup="envelope",
        robots=source.robots or None,
        arms=source.arms,
        input_rate_hz=source.rate_hz,
    )
    return Monitor(config, envelope=Envelope(robots, source.rate_hz))


def model_monitor(
    models: str | Path, setup: str | None, source: LogSource, backend: str = "fast"
) -> Monitor:
    """The monitor of a model folder, checked against the log (ModelError on a mismatch).
    `backend`: see `monitors.model_io.load_bundle` ("fast": the fastest per part on one core;
    the same gestures, p_unsafe and alarms as eager "torch" to float32 rounding)."""
    import torch

    from monitors.model_io import check_compatible

    # one stream, small tensors: extra intra-op threads only spin (a 20 Hz tick of the tiny
    # TCN took 64 ms with 2 threads on a loaded 2-core machine, 0.5 ms with 1)
    torch.set_num_threads(1)
    monitor = Monitor.load(models, setup, backend=backend)
    check_compatible(monitor.config, source.recording(kinematics=False), model=str(models))
    return monitor


# ---------------------------------------------------------------- the output file


def _pose(k: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(k[3:12]).reshape(3, 3)
    T[:3, 3] = k[0:3]
    return T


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
        self.w = LogWriter(path, meta, labels=present, info={"rate_hz": f"{source.rate_hz:.9g}"})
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
            for topic, data in raw:
                w.raw(topic, s.t, data)
        elif s.q is not None:
            w.joint_states(s.t, s.q, s.jaw, self.source.robots)
        else:
            for arm, k in s.kin.items():
                w.kinematics(s.t, arm, k)
        if self._poses is None or self._poses[i]:
            for arm, k in out.kin.items():
                w.tool_pose(s.t, arm, _pose(k))
        if out.tick and self.classes is not None and out.posterior is not None:
            post = dict(zip(self.classes, np.asarray(out.posterior).tolist(), strict=True))
            w.context(s.t, out.gesture, post)
        self.last_t = s.t
        self.written += 1
        return True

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
        if event == "start":
            self.w.log(t, "warning", f"alarm start: {describe_alarm(alarm, truth)}")
        else:
            self.w.log(t, "info", f"alarm end: {alarm.source} after {t - alarm.start:.2f} s")

    def note(self, t: float, text: str) -> None:
        self.w.log(max(t, 0.0), "info", text)

    def close(self) -> None:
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

    def __init__(self, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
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


# ---------------------------------------------------------------- the replay


@dataclass
class ReplayResult:
    """What a replay did: per-frame alarm flags, alarm events, step latencies."""

    source: LogSource
    monitor: Monitor
    alarm: np.ndarray  # per frame of the log
    alarms: list[dict]  # Alarm.to_dict() + gesture_truth
    latency_us: np.ndarray  # Monitor.step wall time per processed sample
    processed: int = 0
    last_t: float = 0.0
    wall_s: float = 0.0
    complete: bool = False
    stopped: str = ""  # why it stopped early ("interrupted", an error message)
    out: Path | None = None


class Replay:
    """A log through `Monitor.step`, paced, with optional writer, status line and view."""

    def __init__(
        self,
        source: LogSource,
        monitor: Monitor,
        *,
        speed: float = 1.0,
        fast: bool = False,
        writer: ReplayWriter | None = None,
        status: StatusLine | None = None,
        view=None,
    ) -> None:
        self.source, self.monitor = source, monitor
        self.speed, self.fast = float(speed), bool(fast)
        self.writer, self.status, self.view = writer, status, view
        self.playback = view.playback if view is not None else None
        if self.playback is not None:
            self.playback.speed = self.speed  # the page's speed control starts from ours
        n = len(source.t)
        self.alarm_flags = np.zeros(n, dtype=bool)
        self._lat = np.zeros(n, dtype=np.float64)
        self._nlat = 0
        self.processed = 0
        self._stop_event = threading.Event()
        self._t0 = float(source.t[0]) if n else 0.0

    # ---- the stream ----------------------------------------------------------------------
    def _restart(self) -> None:
        self.monitor.reset()
        self._it = self.source.samples()
        # the frames' input messages, copied verbatim into the output
        self._raw = self.source.payloads() if self.writer is not None else None
        self._open: list[Alarm] = []
        self._truth: dict[int, str] = {}  # id(alarm) -> labelled gesture at its start
        self._alarm_arms: set[str] = set()
        self._t = self._t0
        self._last_out = None
        self._last_sample: Sample | None = None
        self._last_i = 0

    def _step(self) -> bool:
        """Process the next sample; False at the end of the log."""
        try:
            i, s = next(self._it)
        except StopIteration:
            return False
        raw = None
        if self._raw is not None:
            raw = next(self._raw, None)
            if raw is None:
                raise LogError(f"{self.source.path}: fewer frame messages than when it was opened")
        c0 = time.perf_counter()
        out = self.monitor.step(s)
        c1 = time.perf_counter()
        if self._nlat < len(self._lat):
            self._lat[self._nlat] = (c1 - c0) * 1e6
            self._nlat += 1
        self.alarm_flags[i] = out.alarm
        self.processed += 1
        self._t, self._last_out, self._last_sample, self._last_i = s.t, out, s, i
        fresh = self.writer.sample(i, s, out, raw) if self.writer is not None else False
        if out.new_alarms or self._open:
            self._alarm_events(s, out, fresh)
        elif self._alarm_arms:  # no alarm open: what _alarm_events would leave
            self._alarm_arms.clear()
        return True

    def _alarm_events(self, s: Sample, out, fresh: bool) -> None:
        if out.violations:
            self._alarm_arms.update(v.arm for v in out.violations if v.arm)
        for a in out.new_alarms:
            truth = s.gesture_truth
            self._truth[id(a)] = truth
            self._open.append(a)
            if fresh:
                if self.writer is not None:
                    self.writer.alarm(s.t, a, truth, "start")
                if self.status is not None:
                    self.status.event(f"{s.t:8.2f} s  ALARM {describe_alarm(a, truth)}")
        for a in [a for a in self._open if a.end is not None]:
            self._open.remove(a)
            if fresh and self.writer is not None:
                self.writer.alarm(s.t, a, self._truth.get(id(a), ""), "end")
        if not self._open:
            self._alarm_arms.clear()

    # ---- the loop ------------------------------------------------------------------------
    def run(self, linger: float | None = 0.0) -> ReplayResult:
        """Replay to the end (or until stopped). With a view, keep serving its controls for
        `linger` seconds after the end (None: until Ctrl-C or `stop()`)."""
        wall0 = time.perf_counter()
        stopped, ended = "", False
        self._stop_event.clear()
        self._restart()
        try:
            self._play()
            ended = not self._stop_event.is_set()
            self._summary_time = time.perf_counter() - wall0
            if self.view is not None and ended:
                self._linger(linger)
        except KeyboardInterrupt:
            stopped = "" if ended else "interrupted"
        except LogError as exc:
            stopped = str(exc)
            out = f"; {self.writer.path} holds the replay up to there" if self.writer else ""
            raise LogError(f"{exc} (replay stopped at t = {self._t:.3f} s{out})") from None
        except BaseException as exc:
            stopped = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if not ended and not stopped:
                stopped = "stopped"
            self._finish(stopped)
        return self.result(time.perf_counter() - wall0, complete=not stopped)

    def stop(self) -> None:
        """Ask a running `run()` (in another thread) to finish soon, as Ctrl-C would."""
        self._stop_event.set()

    def _finish(self, stopped: str) -> None:
        if self.status is not None:
            self.status.done()
        if self.writer is not None:
            if stopped:
                note = "interrupted" if stopped == "interrupted" else f"stopped: {stopped}"
                self.writer.note(self.writer.last_t, f"replay {note} at t = {self._t:.3f} s")
            self.writer.close()
        self._stopped = stopped

    def _play(self) -> None:
        """Run the stream to its end, paced, obeying the view's controls."""
        anchor = None  # (wall, log time, speed) the pacing is measured from
        next_pub = 0.0
        stopped, controls = self._stop_event.is_set, self.playback is not None
        quiet = self.view is None and self.fast and not (self.status and self.status.tty)
        while not stopped():
            if controls:
                anchor = self._controls(anchor)
            if not self._step():
                self._publish(finished=True)
                return
            if quiet:  # --fast, no view, no status line: nothing else to do per sample
                continue
            now = time.perf_counter()
            if self.view is not None and (now >= next_pub or self._last_out.new_alarms):
                self._publish()
                next_pub = now + 1.0 / PUBLISH_HZ
            if self.status is not None and self.status.tty:  # else update() does nothing
                self._status()
            if not self.fast:
                if anchor is None:
                    anchor = (now, self._t, self._speed())
                wall, t0, speed = anchor
                ahead = (self._t - t0) / speed - (now - wall)
                if ahead > 0.001:
                    time.sleep(ahead)

    def _speed(self) -> float:
        return self.playback.speed if self.playback is not None else self.speed

    def _controls(self, anchor):
        """Pause, speed and seek from the view; returns the (possibly reset) pacing anchor."""
        pb = self.playback
        if pb is None:
            return anchor
        if anchor is not None and anchor[2] != pb.speed:
            anchor = None
        if pb.seek_to is not None:
            self._seek(pb.take_seek())
            anchor = None
        while not pb.playing and not self._stop_event.is_set():
            time.sleep(POLL_S)
            if pb.seek_to is not None:
                self._seek(pb.take_seek())
            anchor = None
        return anchor

    def _seek(self, target: float | None) -> None:
        """Restart the monitor stream if the target lies behind, then fast-forward to it."""
        if target is None:
            return
        target = self._t0 + target
        if target < self._t:
            self._restart()
            self.view.clear_history(target - self._t0)
        while self._t < target and not self._stop_event.is_set() and self._step():
            pass
        self._publish(finished=self._t >= float(self.source.t[-1]))

    def _linger(self, linger: float | None) -> None:
        """After the end: keep the view up; a seek or play replays from there."""
        pb = self.playback
        pb.playing = False
        end = None if linger is None else time.perf_counter() + linger
        while (end is None or time.perf_counter() < end) and not self._stop_event.is_set():
            time.sleep(POLL_S)
            if pb.seek_to is not None or pb.playing:
                if pb.seek_to is None:
                    pb.apply("seek", 0.0)  # play at the end: from the start
                self._play()
                pb.playing = False

    def _status(self) -> None:
        o = self._last_out
        active = [f"{a.source}" for a in self._open]
        self.status.update(
            self._t, o.gesture or self._last_sample.gesture_truth, o.p_unsafe, active
        )

    def _publish(self, finished: bool = False) -> None:
        if self.view is None or self._last_out is None:
            return
        from viz.view import ViewFrame

        o, s = self._last_out, self._last_sample
        label = self.source.labels(self._last_i)
        events = self.monitor.fusion.events
        alarms = [a.to_dict() | {"gesture_truth": self._truth.get(id(a), "")} for a in events]
        arms = set(self._alarm_arms) or set(self.source.arms)
        q = s.q if s.q is not None else None
        self.view.publish(
            ViewFrame(
                t=s.t - self._t0,
                q=q,
                jaw=s.jaw or {},
                gesture=o.gesture,
                gesture_truth=label[0],
                p_unsafe=o.p_unsafe,
                alarm=o.alarm,
                alarm_arms=frozenset(arms if o.alarm else ()),
                rules=[
                    {"arm": v.arm, "rule": v.rule, "explanation": v.explanation}
                    for v in o.violations
                ],
                alarms=alarms,
                fault=fault_text(self.source.fault_parts(label[3])),
                fault_targets=fault_targets(self.source.fault_parts(label[3])),
                erroneous=label[1],
                finished=finished,
                kin=o.kin,
            )
        )

    # ---- the result ----------------------------------------------------------------------
    def result(self, wall_s: float, complete: bool) -> ReplayResult:
        alarms = [
            a.to_dict() | {"gesture_truth": self._truth.get(id(a), "")}
            for a in self.monitor.fusion.events
        ]
        return ReplayResult(
            self.source,
            self.monitor,
            self.alarm_flags,
            alarms,
            self._lat[: self._nlat].copy(),
            self.processed,
            self._t - self._t0,
            getattr(self, "_summary_time", wall_s),
            complete,
            getattr(self, "_stopped", ""),
            self.writer.path if self.writer is not None else None,
        )


def fault_text(parts: list[dict]) -> str:
    """'grasper_angle (left)' for the active fault(s); '' when none."""
    out = []
    for p in parts:
        what = p["target"] or p["id"]
        out.append(f"{what} ({p['arm']})" if p["arm"] else what)
    return ", ".join(out)


def fault_targets(parts: list[dict]) -> dict[str, str]:
    """{arm: target} of the active faults, for the scene's highlight."""
    return {p["arm"]: p["target"] for p in parts if p["arm"] and p["target"]}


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


# ---------------------------------------------------------------- playback of a recording


class Playback:
    """`twin view` without a model: the log's own labels, context and alarms, paced."""

    def __init__(self, source: LogSource, view, speed: float = 1.0) -> None:
        self.source, self.view = source, view
        self.view.playback.speed = speed
        lg = source.log
        self.alarms = sorted(lg.alarms, key=lambda a: a.get("t", 0.0))
        self.contexts = lg.contexts
        self._ctx_t = np.array([c.get("t", 0.0) for c in self.contexts])
        self._kin = lg.kinematics

    def frame(self, i: int, finished: bool = False):
        from viz.view import ViewFrame

        src, lg = self.source, self.source.log
        t = float(src.t[i])
        g, err, _, fault = src.labels(i)
        q = jaw = None
        if src.joints:
            tr = lg.trajectory
            q = {a: tr.arms[a].q[i] for a in tr.arms}
            jaw = {a: float(tr.arms[a].jaw[i]) for a in tr.arms}
        k = int(np.searchsorted(self._ctx_t, t, side="right")) - 1
        est = self.contexts[k].get("gesture", "") if k >= 0 else ""
        alarms = _recorded_alarms(self.alarms, t)
        active = [a for a in alarms if a.get("end") is None]
        parts = src.fault_parts(fault)
        kin = {a: K[i] for a, K in self._kin.arms.items()} if self._kin is not None else None
        return ViewFrame(
            t=t - float(src.t[0]),
            q=q,
            jaw=jaw or {},
            gesture=est,
            gesture_truth=g,
            p_unsafe=float(active[-1].get("score", 0.0)) if active else 0.0,
            alarm=bool(active),
            alarm_arms=frozenset({a.get("arm") for a in active if a.get("arm")} or src.arms)
            if active
            else frozenset(),
            alarms=alarms,
            fault=fault_text(parts),
            fault_targets=fault_targets(parts),
            erroneous=err,
            finished=finished,
            kin=kin,
        )

    def run(self, linger: float | None = None) -> None:
        """Play to the end, then serve the controls for `linger` s (None: until Ctrl-C);
        play at the end starts again from the beginning."""
        pb, t = self.view.playback, self.source.t
        last = len(t) - 1
        i, anchor, deadline, at_end = 0, None, None, False
        self.view.publish(self.frame(0))
        while deadline is None or time.perf_counter() < deadline:
            seek = pb.take_seek()
            if seek is not None:
                i = min(int(np.searchsorted(t, t[0] + seek)), last)
                self.view.clear_history(seek)
                self.view.publish(self.frame(i))
                anchor, at_end = None, False
            if pb.playing and at_end:
                i, at_end = 0, False
                self.view.clear_history()
            if i >= last and not at_end:
                at_end, pb.playing = True, False
                self.view.publish(self.frame(i, finished=True))
                if linger is not None:
                    deadline = time.perf_counter() + linger
            if not pb.playing:
                anchor = None
                time.sleep(POLL_S)
                continue
            now = time.perf_counter()
            if anchor is None or anchor[2] != pb.speed:
                anchor = (now, float(t[i]), pb.speed)
            target = anchor[1] + (now - anchor[0]) * anchor[2]
            i = max(min(int(np.searchsorted(t, target, side="right")) - 1, last), 0)
            self.view.publish(self.frame(i))
            time.sleep(1.0 / 60.0)


def _recorded_alarms(alarms: list[dict], t: float) -> list[dict]:
    """Alarms started by time t, as they stood at t (end None while still active)."""
    out: dict[tuple, dict] = {}
    for a in alarms:
        if a.get("t", 0.0) > t:
            break
        key = (a.get("start"), a.get("source"))
        d = dict(a)
        if d.get("end") is not None and d["end"] > t:
            d["end"] = None
        out[key] = d
    return list(out.values())
