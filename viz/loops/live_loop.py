"""The live monitor loop (`twin monitor --source ros1|ros2`), one for both: the robot's
messages taken from the subscriber in batches (`take()`: everything that arrived since the
last wake-up, decoded in bulk) -> online pairing -> `MonitorStream.step` per sample with the
robot's own pose and setpoints (the `pose_consistency` / `tracking_error` rows, as `twin
replay` of an imported bag has them) -> alarms on `/twin/alarm`, a heartbeat on
`/twin/status` (10 Hz), the replay's MCAP writer and the browser view.

Before it announces itself (`/twin/status` state `ready`) the loop warms every stage: a
throwaway stream of the same monitor runs a few seconds of synthetic samples (compiled
kernels, model ticks, the robot checks past their fit window) and the subscriber decodes one
message of each type, so the first real sample costs what the thousandth does.

The loop watches its input: a timeline silent for longer than the larger of
`stall_periods` periods and `stall_floor_s` raises `stream_stalled` (source "stream"), ended
by the next sample. Its stream skips model ticks while it is behind its input (a tick's sample
waited more than `overload_s`, default `monitors.ticks.OVERLOAD_S`, since it arrived; the
envelope still decides every sample): counted in the status and the summary. Per sample it
measures the latency from the arrival of the last message the sample needs to the alarm
decision (`MonitorStream.step` done), and, where the header stamps are wall-clock times, the
age of the sample at its decision. Docs: docs/live.md.
"""

from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

import robots as robot_models
from monitors.alarms.fusion import Alarm
from monitors.monitor import Monitor, Sample
from monitors.ticks import OVERLOAD_S
from twin.ros.ros2_client import Paired, Pairer
from viz.loops.outputs import STATUS_HZ, ReplayWriter, describe_alarm

STALL_PERIODS = 3.0
STALL_FLOOR_S = 0.020  # publisher jitter of a few ms at 1 kHz is not a stall
FLUSH_S, FLUSH_PERIODS = 0.25, 10  # silence after which waiting samples go unpaired
WARMUP = 10  # samples before the period is trusted for stall detection
WARM_S = 0.5  # synthetic stream time beyond the robot checks' fit window
VIEW_HZ = 30.0
POLL_S = 0.005  # wait while idle: bounds how late a stall or a heartbeat is noticed


class _Never:
    """label_changes() of a live source: no labels ever change."""

    def __getitem__(self, i: int) -> bool:
        return False


@dataclass
class LiveSource:
    """What the replay's writer and `envelope_monitor` read from a source, for a live stream
    (no labels, no faults; times from the first sample's stamp)."""

    path: Path
    robots: dict[str, str]
    arms: tuple[str, ...]
    rate_hz: float
    meta: dict = field(default_factory=dict)
    log: SimpleNamespace = field(
        default_factory=lambda: SimpleNamespace(
            gesture=None, erroneous=None, error_onset=None, fault=None
        )
    )
    labelled: bool = False
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def labels(self, i: int) -> tuple[str, bool, float, str]:
        return ("", False, math.nan, "")

    def label_changes(self) -> _Never:
        return _Never()

    def fault_parts(self, label: str) -> list[dict]:
        return []


class LiveWriter(ReplayWriter):
    """The replay's writer on a live stream: tool poses decimated online by time."""

    def __init__(self, path, source: LiveSource, monitor: Monitor, pose_rate_hz=100.0) -> None:
        super().__init__(path, source, monitor, pose_rate_hz=None)
        self._rate = pose_rate_hz or None
        self._k = -1.0

    def _pose_due(self, i: int, t: float) -> bool:
        if self._rate is None:
            return True
        k = math.floor(t * self._rate + 1e-9)
        due, self._k = k > self._k, max(k, self._k)
        return due


@dataclass
class LiveStats:
    """What the loop counted and measured."""

    samples: int = 0
    latency_us: list = field(default_factory=list)  # last message received -> decision
    age_us: list = field(default_factory=list)  # header stamp (wall clock) -> decision
    gaps: int = 0  # timeline steps > 1.5 periods (messages lost before us)
    stalls: int = 0
    alarms: list = field(default_factory=list)  # start/end events as published


class LiveMonitor:
    """The loop: subscriber batches -> Pairer -> MonitorStream -> alarm/status topics,
    writer, view. `subscriber` is a `twin.ros.ros2_client.CrtkSubscriber` or a
    `twin.ros.ros1_client.Ros1Subscriber` (the same methods: warm, start, wait,
    take, pending, arrival);
    the publishers have `publish(dict)`."""

    def __init__(
        self,
        monitor: Monitor,
        subscriber,
        alarm_pub,
        status_pub,
        source: LiveSource,
        *,
        out: str | Path | None = None,
        pose_rate_hz: float | None = 100.0,
        view=None,
        stall_periods: float = STALL_PERIODS,
        stall_floor_s: float = STALL_FLOOR_S,
        overload_s: float | None = OVERLOAD_S,
        foxglove=None,
    ) -> None:
        """`foxglove`: a `viz.loops.foxglove_server.live_sink` server the outputs also go to
        (its owner closes it)."""
        self.monitor, self.sub, self.source = monitor, subscriber, source
        self.foxglove = foxglove
        self.alarm_pub, self.status_pub = alarm_pub, status_pub
        self.out, self.pose_rate_hz, self.view = out, pose_rate_hz, view
        self.stall_periods, self.stall_floor_s = stall_periods, stall_floor_s
        self.pairer = Pairer(source.arms, subscriber.live)
        self.stream = monitor.stream(overload_s=overload_s)
        self.ready = False
        self.stats = LiveStats()
        self.writer: LiveWriter | None = None  # or a foxglove_server.Writers of several
        self._open: list[Alarm] = []
        self._stall: Alarm | None = None
        self._stall_since = 0.0  # perf s when the open stall was raised
        self._t0: int | None = None
        self._last: tuple[float, int] | None = None  # (receive perf s, stamp) of the newest
        self._t = 0.0
        self._out = None
        self._next_status = 0.0
        self._next_view = 0.0

    # ---- the loop -------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> LiveStats:
        """Warm up, announce `ready`, then run until `stop` is set; the output file is closed
        and complete whatever ends it."""
        try:
            self.warm()
            while not stop.is_set():
                self.sub.wait(POLL_S)
                for msg in self.sub.take():
                    if isinstance(msg, Paired):  # a whole sample (ravenstate)
                        for p in self.pairer.push_sample(msg):
                            self._step(p)
                        continue
                    for p in self.pairer.push(msg):
                        self._step(p)
                now = time.perf_counter()
                self._watch(now)
                if now >= self._next_status:
                    self._heartbeat(now)
        finally:
            self._finish()
        return self.stats

    def warm(self) -> None:
        """Every stage run once before the first sample (see the module doc), then `ready`."""
        self.sub.warm()
        stream = self.monitor.stream()
        for s in warm_samples(self.source, self.monitor):
            stream.step(s)
        gc.collect()
        gc.freeze()  # what the warm-up built is never collected: no long pause at sample 1
        self.sub.start()
        self.ready = True
        self._heartbeat(time.perf_counter())

    def _step(self, p: Paired) -> None:
        first = self._t0 is None
        if first:
            self._t0 = p.stamp
        t = (p.stamp - self._t0) * 1e-9
        period = self.pairer.period_ns
        if self._last is not None and period and p.stamp - self._last[1] > 1.5 * period:
            self.stats.gaps += 1
        s = live_sample(t, p)
        out = self.stream.step(s, p.recv)
        done = time.perf_counter()
        st = self.stats
        st.samples += 1
        st.latency_us.append((done - p.recv) * 1e6)
        st.age_us.append((time.time_ns() - p.stamp) * 1e-3)
        self._last, self._t, self._out = (p.recv, p.stamp), t, out
        if first:  # after the decision: opening the file is not the first sample's latency
            self._open_writer(p)
        if self._stall is not None and p.recv > self._stall_since:  # the stream is back
            self._end_stall(t)
        if self.writer is not None:
            self.writer.sample(0, s, out)
        for a in out.new_alarms:
            self._open.append(a)
            self._alarm(t, a, "start", p.stamp)
        for a in [a for a in self._open if a.end is not None]:
            self._open.remove(a)
            self._alarm(t, a, "end", p.stamp)
        if self.view is not None and (done >= self._next_view or out.new_alarms):
            self._publish_view(s, out)
            self._next_view = done + 1.0 / VIEW_HZ

    def _watch(self, now: float) -> None:
        """A timeline silent for longer than the stall limit: alarm; longer than `FLUSH_S`:
        the samples still waiting for partners go without them (a publisher that stalls
        mid-sample sends the partners when it resumes: they are waited for until then)."""
        period = self.pairer.period_ns * 1e-9
        if self.stats.samples < WARMUP or not period:
            return
        arrival = self.sub.arrival(self.source.arms[0], "js")  # arrivals, not our progress
        silent = now - (arrival or now)
        if silent <= self.stall_floor_s or self.sub.pending():  # input not taken yet: no stall
            return
        if silent > max(FLUSH_PERIODS * period, FLUSH_S) and self.pairer.waiting:
            for p in self.pairer.flush():
                self._step(p)
        limit = max(self.stall_periods * period, self.stall_floor_s)
        if silent <= limit or self._stall is not None:
            return
        self._stall_since = now
        topic = self.sub.topics[(self.source.arms[0], "js")]
        t = self._t  # on the stream's clock: silent since its last sample
        reason = (
            f"stream_stalled: no {topic} for {silent * 1e3:.0f} ms (> {limit * 1e3:.1f} ms: "
            f"{self.stall_periods:g} periods of {period * 1e3:.2f} ms, at least "
            f"{self.stall_floor_s * 1e3:g} ms)"
        )
        gesture = self._out.gesture if self._out is not None else ""
        self._stall = Alarm(t, gesture, "stream", reason, float(silent), self.source.arms[0])
        self.stats.stalls += 1
        self._alarm(t, self._stall, "start", self._last[1])

    def _end_stall(self, t: float) -> None:
        a, self._stall = self._stall, None
        a.end = t
        self._alarm(t, a, "end", self._t0 + int(t * 1e9))

    # ---- outputs --------------------------------------------------------------------------
    def _alarm(self, t: float, a: Alarm, event: str, stamp: int) -> None:
        """One alarm event to /twin/alarm, the MCAP file, the event list and the terminal."""
        d = a.to_dict() | {"event": event, "t": t, "stamp_ns": int(stamp)}
        d["rule"] = "stream_stalled" if a.source == "stream" else a.reason.split(" ", 1)[0]
        lat = self.stats.latency_us
        d["latency_us"] = float(lat[-1]) if lat and a.source != "stream" else None
        self.alarm_pub.publish(d)
        self.stats.alarms.append(d)
        if self.writer is not None:
            self.writer.alarm(max(t, self.writer.last_t), a, "", event)
        what = "ALARM" if event == "start" else "end  "
        print(f"{t:8.3f} s  {what} {describe_alarm(a)}", flush=True)

    def status(self) -> dict:
        """The heartbeat's content (also the end of the summary)."""
        lat = self.stats.latency_us[-1000:]
        state = ("ready" if self.ready else "starting") if self._t0 is None else "ok"
        if self._open:
            state = "alarm"
        if self._stall is not None:
            state = "stalled"
        return {
            "state": state,
            "t": self._t,
            "samples": self.stats.samples,
            "rate_hz": 1e9 / self.pairer.period_ns if self.pairer.period_ns else None,
            "active_alarms": [a.source for a in self._open] + ["stream"] * bool(self._stall),
            "alarms": sum(1 for a in self.stats.alarms if a["event"] == "start"),
            "latency_us_p50": float(np.median(lat)) if lat else None,
            "latency_us_max": float(np.max(lat)) if lat else None,
            "queue": int(self.sub.pending()),
            "dropped": self.sub.dropped,
            "unpaired": self.pairer.unpaired,
            "backward": self.pairer.backward,
            "gaps": self.stats.gaps,
            "ticks_run": self.stream.ticks.run,
            "ticks_skipped": self.stream.ticks.skipped,
            "wall_ns": time.time_ns(),
        }

    def _heartbeat(self, now: float) -> None:
        self.status_pub.publish(self.status())
        self._next_status = now + 1.0 / STATUS_HZ

    def _open_writer(self, p: Paired) -> None:
        self.source.meta.update(
            start_ns=int(p.stamp),
            epoch_ns=int(p.stamp),
            jaw_known={a: bool(k) for a, k in p.jaw_known.items()},
        )
        writers = []
        if self.out:
            writers.append(LiveWriter(self.out, self.source, self.monitor, self.pose_rate_hz))
        if self.foxglove is not None:
            from viz.loops.foxglove_server import FoxgloveLiveWriter

            fox = FoxgloveLiveWriter(self.foxglove, self.source, self.monitor, self.pose_rate_hz)
            writers.append(fox)
        if writers:
            from viz.loops.foxglove_server import Writers

            self.writer = writers[0] if len(writers) == 1 else Writers(*writers)
            self.writer.watch(self.stream)

    def _publish_view(self, s: Sample, out) -> None:
        from viz.view import ViewFrame

        arms = {v.arm for v in out.violations if v.arm} or set(self.source.arms)
        self.view.publish(
            ViewFrame(
                t=s.t,
                q=s.q,
                jaw=s.jaw or {},
                gesture=out.gesture,
                gesture_truth="",
                p_unsafe=out.p_unsafe,
                alarm=out.alarm or self._stall is not None,
                alarm_arms=frozenset(arms if out.alarm else ()),
                rules=[
                    {"arm": v.arm, "rule": v.rule, "explanation": v.explanation}
                    for v in out.violations
                ],
                alarms=[a for a in self.stats.alarms if a["event"] == "start"],
                kin=out.kin,
            )
        )

    def _finish(self) -> None:
        gc.unfreeze()
        for p in self.pairer.flush():
            self._step(p)
        if self.writer is not None:
            self.writer.note(self.writer.last_t, f"live monitor stopped at t = {self._t:.3f} s")
            self.writer.close()
        final = self.status() | {"state": "stopped"}
        self.status_pub.publish(final)


def live_sample(t: float, p: Paired) -> Sample:
    """The monitor's sample of a paired message set: joints, jaw, and where the robot sends
    them its own tool pose and joint setpoints; arms without a jaw topic marked unknown."""
    pose = {a: v for a, v in p.pose.items() if v is not None} or None
    setpoint = {a: v for a, v in p.setpoint.items() if v is not None} or None
    unknown = tuple(a for a, k in p.jaw_known.items() if not k)
    return Sample(t, q=p.q, jaw=p.jaw, pose=pose, setpoint=setpoint, jaw_unknown=unknown)


def warm_samples(source: LiveSource, monitor: Monitor) -> list[Sample]:
    """Synthetic samples that run every stage of a stream once: a slow motion inside the
    joint limits at the input rate, with a pose and a setpoint, for the robot checks' fit
    window and `WARM_S` beyond it (model ticks included)."""
    rate = float(source.rate_hz or 1000.0)
    env = getattr(monitor.envelope, "config", None)
    fit = float(getattr(env, "pose_fit_seconds", 2.0))
    n = int((fit + WARM_S) * rate) + 2
    arms = {a: robot_models.load(r) for a, r in source.robots.items()}
    out = []
    for i in range(n):
        t = i / rate
        q, jaw = {}, {}
        for a, r in arms.items():
            lo, hi = np.nan_to_num(r.lower, neginf=-1.0), np.nan_to_num(r.upper, posinf=1.0)
            q[a] = 0.5 * (lo + hi) + 0.05 * (hi - lo) * math.sin(t)
            jaw[a] = 0.5 * (r.jaw_lower + r.jaw_upper)
        pose = {a: np.eye(4) for a in arms}
        out.append(Sample(t, q=q, jaw=jaw, pose=pose, setpoint=dict(q)))
    return out


def live_summary(loop: LiveMonitor, wall_s: float) -> dict:
    """The machine-readable summary of a live run (what --json writes)."""
    st = loop.stats

    def stats(x: list) -> dict:
        a = np.asarray(x, dtype=float)
        if not len(a):
            return {"median": None, "p99": None, "max": None}
        return {
            "median": float(np.median(a)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
        }

    return {
        "monitor": loop.monitor.describe(),
        "setup": loop.monitor.config.setup,
        "samples": st.samples,
        "log_s": loop._t,
        "wall_s": wall_s,
        "rate_hz": loop.status()["rate_hz"],
        "latency_us": stats(st.latency_us),
        "first_latency_us": float(st.latency_us[0]) if st.latency_us else None,
        "age_us": stats(st.age_us),
        "stall_limit_ms": {"periods": loop.stall_periods, "floor_ms": loop.stall_floor_s * 1e3},
        "received": loop.sub.received,
        "dropped": loop.sub.dropped,
        "unpaired": loop.pairer.unpaired,
        "backward": loop.pairer.backward,
        "bad_messages": dict(loop.sub.bad),
        "gaps": st.gaps,
        "stalls": st.stalls,
        "ticks": loop.stream.tick_stats() | {"overload_s": loop.stream.ticks.overload_s},
        "alarms": st.alarms,
        "out": str(loop.out) if loop.out and loop.writer is not None else None,
    }


def summary_lines(s: dict) -> list[str]:
    """The one-screen summary printed when `twin monitor` stops."""
    lat, age = s["latency_us"], s["age_us"]
    n = sum(1 for a in s["alarms"] if a["event"] == "start")
    lines = [
        f"monitor: {s['samples']} samples, {s['log_s']:.2f} s of stream in {s['wall_s']:.2f} s",
        f"  monitor: {s['monitor']}",
        f"  input: {s['received']} messages, {s['dropped']} dropped (queue full), "
        f"{s['unpaired']} unpaired, {s['gaps']} gaps, {s['stalls']} stalls",
        f"  alarms: {n}",
    ]
    ticks = s["ticks"]
    if ticks["ticks_run"] or ticks["ticks_skipped"]:
        line = f"  model ticks: {ticks['ticks_run']} run, {ticks['ticks_skipped']} skipped"
        if ticks["overload_s"] is not None:
            line += f" (behind the input by > {ticks['overload_s'] * 1e3:g} ms"
            line += "; the envelope decided every sample)" if ticks["ticks_skipped"] else ")"
        lines.append(line)
    if lat["median"] is not None:
        lines.append(
            f"  latency receive->decision: median {lat['median']:.0f} us, "
            f"p99 {lat['p99']:.0f} us, max {lat['max']:.0f} us"
        )
        lines.append(
            f"  age stamp->decision: median {age['median']:.0f} us, p99 {age['p99']:.0f} us"
        )
        lines.append(f"  first sample decided {s['first_latency_us']:.0f} us after it arrived")
    for topic, why in s["bad_messages"].items():
        lines.append(f"  skipped messages on {topic}: {why}")
    if s["out"]:
        lines.append(f"  wrote {s['out']}")
    return lines
