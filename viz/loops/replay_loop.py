"""Replay of a log through the twin and the monitor (`twin replay`).

`LogSource` reads and checks a whole log once (`read_log`: a corrupt one is refused before
anything runs), then streams its frames sample by sample from the checked arrays — joint-level
logs frame by frame, kinematics-level logs (JIGSAWS) row by row — and, for the output file,
the frames' original message bytes (kept by that one read: `read_log(keep_payloads=True)`),
copied verbatim instead of being decoded and encoded again. `Replay` feeds each sample to a
`MonitorStream` (`Monitor.stream().step`, the real-time path), paced at wall-clock speed
times `speed` or as fast as possible, and sends what it computes to three optional sinks: an
MCAP file (`ReplayWriter`), the live status line (`StatusLine`) — both in
`viz.loops.outputs`, with the summary — and the browser view (`viz.view.View`, whose
playback controls it obeys).
`viz.playback.Playback` shows a recorded log's own labels, context and alarms (`twin view`).

Whatever stops a replay (the end, Ctrl-C, a bad message half-way), the output file is closed
and complete up to the last sample processed.
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from monitors.alarms.fusion import Alarm
from monitors.envelope.envelope import Envelope
from monitors.envelope.robot_rows import sample_fields
from monitors.learn.recording import Recording, from_trajectory
from monitors.monitor import Monitor, MonitorConfig, Sample
from twin.logs import (
    JOINT_STATES,
    LogError,
    LogWarning,
    kinematics_topic,
    read_log,
)
from twin.types import N_KIN, Kinematics, gesture_array
from viz.loops.outputs import (  # noqa: F401 - re-exported: the replay's public names
    POSE_HZ,
    STATUS_HZ,
    ReplayWriter,
    StatusLine,
    describe_alarm,
    pose_mask,
    summarize,
    summary_lines,
)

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
            log = read_log(path, keep_payloads=True)  # the output copies them: one read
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
            gesture_array(gesture),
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
            extra = sample_fields(arms)  # robot checks and jaw status of real recordings
            if all(j.measured_pose is None and j.setpoint_q is None for j in arms.values()):
                fixed = extra(0)  # no per-frame robot data: the same fields for every frame
                for i, ti in enumerate(self.t.tolist()):
                    q = {a: Qa[i] for a, Qa in zip(names, Q, strict=True)}
                    jaw = {a: Ja[i] for a, Ja in zip(names, J, strict=True)}
                    yield i, Sample(ti, q, jaw, None, g[i], **fixed)
                return
            for i, ti in enumerate(self.t.tolist()):
                q = {a: Qa[i] for a, Qa in zip(names, Q, strict=True)}
                jaw = {a: Ja[i] for a, Ja in zip(names, J, strict=True)}
                yield i, Sample(ti, q=q, jaw=jaw, gesture_truth=g[i], **extra(i))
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
        kept = [self.log.payloads.get(tp, []) for tp in topics]
        for row in zip(*kept, strict=True):  # the reader keeps one per frame and topic
            yield tuple(zip(topics, row, strict=True))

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
    `backend`: see `monitors.learn.model_folder.load_bundle` ("fast": the fastest per part on one
    core;
    the same gestures, p_unsafe and alarms as eager "torch" to float32 rounding)."""
    import torch

    from monitors.learn.model_folder import check_compatible

    # one stream, small tensors: extra intra-op threads only spin (a 20 Hz tick of the tiny
    # TCN took 64 ms with 2 threads on a loaded 2-core machine, 0.5 ms with 1)
    torch.set_num_threads(1)
    monitor = Monitor.load(models, setup, backend=backend)
    check_compatible(monitor.config, source.recording(kinematics=False), model=str(models))
    return monitor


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
        self._stream = self.monitor.stream()  # all of the replay's monitor state
        if self.writer is not None and hasattr(self.writer, "watch"):
            self.writer.watch(self._stream)  # the envelope margin for Foxglove's plot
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
        out = self._stream.step(s)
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
        events = self._stream.events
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
            for a in (self._stream.events if hasattr(self, "_stream") else [])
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
