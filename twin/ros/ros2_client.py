"""Live CRTK joint streams over ROS 2 (DDS): the subscriber, the online pairing of topics into
twin samples, the JSON publisher of alarms and status, and the log publisher that stands in
for a robot (docs/live.md).

- `CrtkSubscriber` reads `/<ARM>/measured_js`, `/<ARM>/jaw/measured_js`, `setpoint_js` and
  `measured_cp` of each arm. The loop's thread waits on a DDS WaitSet and takes every
  reader's samples as raw bytes at each wake-up; `take()` decodes them in bulk and converts
  at the edge (the bag importer's joint-name matching and pose conversion, `twin.ros.bag_io`).
- `Pairer` is the bag importer's pairing made online: the first arm's measured_js is the
  timeline; the other arms' joints and the setpoints and poses pair by the nearest header stamp
  within one period, the jaw is interpolated at the stamp; a sample waits for its partners
  until every arm's joints (and every jaw with a publisher) have arrived up to its stamp, or
  at most `wait_s` (100 ms) of arrival time, then goes without them (an arm missing: dropped
  and counted, as the importer does): topics on separate connections arrive with some skew.
  Repeated or backward stamps are dropped and counted.
- `JsonPublisher` writes std_msgs/String JSON (`/twin/alarm`, `/twin/status`).
- `LogPublisher` publishes a project log's joints as CRTK measured_js + jaw/measured_js at
  the recorded rate (times `rate_scale`), header stamps on the log's timeline.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from cyclonedds._clayer import ddspy_take
from cyclonedds.core import (
    InstanceState,
    Listener,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

import robots
from robots.errors import InputError
from twin import jsonio
from twin.ros.bag_io import joint_columns, pose_matrix
from twin.ros.dds import (
    CdrJointStates,
    JointState,
    PoseStamped,
    String,
    dds_topic,
    joint_state,
    pose_stamped,
    ros_qos,
    stamp_ns,
)
from twin.types import Trajectory

KINDS = {  # kind -> (CRTK topic under /<ARM>/, message type)
    "js": ("measured_js", JointState),
    "jaw": ("jaw/measured_js", JointState),
    "setpoint": ("setpoint_js", JointState),
    "cp": ("measured_cp", PoseStamped),
}
QUEUE_SIZE = 2000  # messages between the subscriber and the monitor (2 s of 1 kHz x 1 arm)
BUFFER = 1024  # messages kept per topic for pairing (> wait_s of a 1 kHz topic, 10x over)
ORDER = {"setpoint": 0, "cp": 1, "jaw": 2, "js": 3}  # a sample's messages: the timeline last
DVRK_DEFAULT_ARMS = {"PSM1": "left", "PSM2": "right"}


def arm_robots(robot: str, arms: tuple[str, ...]) -> dict[str, str]:
    """{arm: robots.load name}: dvrk_psm for every arm; raven2: left/right models."""
    if robot == "dvrk_psm":
        return {a: "dvrk_psm" for a in arms}
    if robot == "raven2":
        bad = [a for a in arms if a not in ("left", "right")]
        if bad:
            raise InputError(f"--arms: Raven II arms are left and right, not {bad}")
        return {a: f"raven2_{a}" for a in arms}
    raise InputError(f"--robot {robot}: live input knows dvrk_psm and raven2")


@dataclass(frozen=True)
class Msg:
    """One converted message: arm, kind (js, jaw, setpoint, cp), header stamp (ns), values
    (joints in the robot's order, the jaw opening, or a 4x4 pose), receive time (perf s)."""

    arm: str
    kind: str
    stamp: int
    values: np.ndarray | float
    recv: float


def batch_order(msgs: list[Msg], first: str) -> list[Msg]:
    """One wake-up's messages in the order the `Pairer` takes them: every partner (the other
    arms' joints, jaws, setpoints, poses) by stamp, then the timeline (the first arm's
    measured_js) by stamp. A timeline sample then pairs with the nearest partner among all
    that have arrived, as the importer pairs a whole bag: a setpoint or pose stamped a little
    after its joints (dVRK's measured_cp: a cycle later) is not passed over for the one
    before it when both are in the batch."""
    return sorted(msgs, key=lambda m: (m.arm == first and m.kind == "js", m.stamp, ORDER[m.kind]))


# ---------------------------------------------------------------- the subscriber


ANY_SAMPLE = SampleState.Any | ViewState.Any | InstanceState.Any


class CrtkSubscriber:
    """DDS readers of each arm's CRTK topics, read in batches by the loop's own thread.

    No listener touches the data: the loop waits on a DDS WaitSet (`wait`, the GIL released),
    then `take()` takes everything each reader holds as CDR bytes (`ddspy_take`, the binding's
    call beneath `DataReader.take`, without its per-sample decoding), decodes each topic's
    batch in bulk (`twin.ros.dds.CdrJointStates`: one numpy view of equal-length
    JointStates) and converts at the edge as the bag importer does. Each reader keeps up to
    `queue_size` samples while the loop is busy (a local history depth: QoS matching with ROS
    2 nodes is unchanged); older ones are overwritten there, seen as `gaps`/`unpaired`.
    A message's receive time is the writer's source timestamp where it is on this machine's
    clock (it then also counts the transport), else the wake-up that took it.
    """

    def __init__(
        self,
        dp: DomainParticipant,
        namespaces: dict[str, str],
        robots_by_arm: dict[str, str],
        queue_size: int = QUEUE_SIZE,
    ) -> None:
        self.queue_size = queue_size
        self.dropped = 0  # DDS overwrites the oldest itself: kept for the loop's status
        self.received = 0
        self.bad: dict[str, str] = {}  # topic -> first conversion problem (message skipped)
        self._arrival: dict[tuple[str, str], float] = {}  # (arm, kind) -> perf s
        self._robots = {a: robots.load(r) for a, r in robots_by_arm.items()}
        self._layouts: dict[tuple, CdrJointStates] = {}
        self._cols: dict[tuple, list[int] | None] = {}
        self._readers: list = []  # (arm, kind, reader)
        self._specs: list = []  # (arm, kind, topic): the readers `start` creates
        self._dp = dp
        self._ws = WaitSet(dp)
        self._conditions: list = []
        self._first = next(iter(namespaces.values()))
        self.topics: dict[tuple[str, str], str] = {}
        self.live: set[tuple[str, str]] = set()  # (arm, kind) with a matched publisher
        for ns, arm in namespaces.items():
            for kind, (crtk, msgtype) in KINDS.items():
                name = f"/{ns}/{crtk}"
                self.topics[(arm, kind)] = name
                topic = Topic(dp, dds_topic(name), msgtype, qos=ros_qos())
                self._specs.append((arm, kind, topic))

    def start(self) -> None:
        """Create the readers (after the warm-up: a publisher waiting for subscribers then
        waits for a monitor that is ready)."""
        qos = Qos(
            Policy.Reliability.Reliable(duration(seconds=1)),
            Policy.History.KeepLast(self.queue_size),
            Policy.Durability.Volatile,
        )
        for arm, kind, topic in self._specs:
            listener = Listener(on_subscription_matched=self._matched(arm, kind))
            reader = DataReader(self._dp, topic, qos=qos, listener=listener)
            cond = ReadCondition(reader, ANY_SAMPLE)
            self._ws.attach(cond)
            self._conditions.append(cond)
            self._readers.append((arm, kind, reader))

    def wait(self, timeout_s: float) -> None:
        """Until a reader has data, or timeout_s."""
        self._ws.wait(int(timeout_s * 1e9))

    def _matched(self, arm: str, kind: str) -> Callable:
        def on_matched(_reader: DataReader, status) -> None:
            if status.current_count > 0:
                self.live.add((arm, kind))
            else:
                self.live.discard((arm, kind))

        return on_matched

    # ---- what the loop calls ----------------------------------------------------------------
    def take(self) -> list[Msg]:
        """Every message the readers hold, converted, in the pairer's order."""
        out: list[Msg] = []
        now_perf, now_ns = time.perf_counter(), time.time_ns()
        for arm, kind, reader in self._readers:
            got = ddspy_take(reader._ref, ANY_SAMPLE, self.queue_size)
            if isinstance(got, int) or not got:
                continue
            raws = [d for d, info in got if info.valid_data]  # not a writer going away
            if not raws:
                continue
            self._arrival[(arm, kind)] = now_perf
            src = got[-1][1].source_timestamp  # the newest: the batch's receive time
            age = (now_ns - src) * 1e-9
            recv = now_perf - age if 0 <= age < 1.0 else now_perf
            self.received += len(raws)
            self._decode(arm, kind, raws, recv, out)
        return batch_order(out, self._first)

    def pending(self) -> bool:
        """A reader holds samples not taken yet."""
        return self._ws.wait(0) > 0

    def arrival(self, arm: str, kind: str) -> float | None:
        return self._arrival.get((arm, kind))

    def warm(self) -> None:
        """Decode one message of each kind (first-call costs before the first sample)."""
        js = joint_state(1, ["a"], np.zeros(1)).serialize()
        self._decode(self._first, "jaw", [js], 0.0, [])
        self._decode(self._first, "cp", [pose_stamped(1, np.eye(4)).serialize()], 0.0, [])
        self._layouts.clear()

    def close(self) -> None:
        pass

    def _decode(self, arm: str, kind: str, raws: list[bytes], recv: float, out: list) -> None:
        name = self.topics[(arm, kind)]
        if kind == "cp":
            for raw in raws:
                m = PoseStamped.deserialize(raw)
                T = pose_matrix(m)
                if np.isfinite(T).all():
                    out.append(Msg(arm, kind, stamp_ns(m), T, recv))
                else:
                    self.bad.setdefault(name, f"{name}: non-finite pose")
            return
        by_len: dict[int, list[bytes]] = {}
        for raw in raws:  # one group in practice: a publisher keeps its names
            by_len.setdefault(len(raw), []).append(raw)
        for group in by_len.values():
            block = np.frombuffer(b"".join(group), np.uint8).reshape(len(group), -1)
            self._rows(arm, kind, name, block, recv, out)

    def _rows(self, arm, kind, name, block: np.ndarray, recv: float, out: list) -> None:
        key = (arm, kind, block.shape[1])
        lay = self._layouts.get(key)
        if lay is None or not lay.fits(block[:1])[0]:
            lay = CdrJointStates(block[0].tobytes())
            self._layouts[key] = lay
        same = lay.fits(block)
        if not same.all():  # other names in some messages: those one by one
            for row in block[~same]:
                self._rows(arm, kind, name, row[None], recv, out)
            block = block[same]
        stamps, pos = lay.read(block)
        if kind == "jaw":
            if not lay.count:
                self.bad.setdefault(name, f"{name}: no jaw position")
                return
            ok = np.isfinite(pos[:, 0])
            self._note(name, ok, "no finite jaw position")
            out += [
                Msg(arm, kind, int(t), float(v), recv)
                for t, v in zip(stamps[ok], pos[ok, 0], strict=True)
            ]
            return
        if kind == "setpoint" and not lay.count:  # effort-mode setpoints: no positions
            return
        cols = self._columns(arm, lay, name)
        if cols is None:
            return
        q = pos[:, cols]
        ok = np.isfinite(q).all(axis=1)
        self._note(name, ok, "non-finite value")
        out += [Msg(arm, kind, int(t), v, recv) for t, v in zip(stamps[ok], q[ok], strict=True)]

    def _columns(self, arm: str, lay: CdrJointStates, name: str) -> list[int] | None:
        key = (arm, tuple(lay.names), lay.count)
        if key not in self._cols:
            robot = self._robots[arm]
            try:
                cols = joint_columns(lay.names, robot, name) if lay.names else list(range(robot.nq))
                if lay.count <= max(cols):
                    raise InputError(f"{name}: {lay.count} positions for {len(cols)} joints")
            except InputError as exc:
                self.bad.setdefault(name, str(exc))
                cols = None
            self._cols[key] = cols
        return self._cols[key]

    def _note(self, name: str, ok: np.ndarray, why: str) -> None:
        if not ok.all():
            self.bad.setdefault(name, f"{name}: {why}")


# ---------------------------------------------------------------- pairing


@dataclass
class Paired:
    """One twin sample from the paired messages of every arm."""

    stamp: int
    q: dict[str, np.ndarray]
    jaw: dict[str, float]
    jaw_known: dict[str, bool]
    setpoint: dict[str, np.ndarray | None]
    pose: dict[str, np.ndarray | None]
    recv: float  # when the last message this sample uses arrived (perf s)


@dataclass
class Pairer:
    """The bag importer's nearest-stamp pairing, online (see the module doc)."""

    arms: tuple[str, ...]
    expected: set = field(default_factory=set)  # (arm, kind) with a publisher: wait for it
    wait_s: float = 0.100  # how long (arrival time) a sample waits for missing partners
    period_ns: float = 0.0  # median step of the timeline (0 until known)
    unpaired: int = 0  # timeline samples dropped: an arm had no partner
    backward: int = 0  # repeated or backward stamps dropped
    _buf: dict = field(default_factory=dict)
    _pending: deque = field(default_factory=deque)
    _steps: deque = field(default_factory=lambda: deque(maxlen=64))
    _last: int = -1
    _n_steps: int = 0

    def push(self, m: Msg) -> list[Paired]:
        """Take one message; return the samples it completes (in time order)."""
        ref = m.arm == self.arms[0] and m.kind == "js"
        buf = self._buf.get((m.arm, m.kind))
        if buf is None:  # deep enough for the messages that arrive while a sample waits
            buf = self._buf[(m.arm, m.kind)] = deque(maxlen=BUFFER)
        if buf and m.stamp <= buf[-1][0]:
            self.backward += ref
            return []
        buf.append((m.stamp, m.values, m.recv))
        if ref:
            self._step_period(m.stamp)
            self._pending.append((m.stamp, m.recv))
        out = []
        while self._pending and (self._complete() or m.recv - self._pending[0][1] > self.wait_s):
            out += self._resolve(*self._pending.popleft())
        return out

    def push_sample(self, p: Paired) -> list[Paired]:
        """A message that is a whole sample (Raven II's ravenstate: both arms, pose and
        setpoints at one stamp): the timeline's checks, nothing to pair."""
        if p.stamp <= self._last:
            self.backward += 1
            return []
        self._step_period(p.stamp)
        return [p]

    def _step_period(self, stamp: int) -> None:
        if self._last >= 0:
            self._steps.append(stamp - self._last)
            self._n_steps += 1
            if self._n_steps < 16 or self._n_steps % 16 == 0:  # a median is ~10 us
                self.period_ns = float(np.median(self._steps))
        self._last = stamp

    @property
    def waiting(self) -> int:
        """Timeline samples waiting for their partners."""
        return len(self._pending)

    def flush(self) -> list[Paired]:
        """Resolve every waiting sample with what has arrived (e.g. when the stream stalls)."""
        out = []
        while self._pending:
            out += self._resolve(*self._pending.popleft())
        return out

    def _complete(self) -> bool:
        t = self._pending[0][0]
        for arm in self.arms:
            for kind in ("js", "jaw"):
                buf = self._buf.get((arm, kind))
                if (kind == "js" or (arm, kind) in self.expected) and (not buf or buf[-1][0] < t):
                    return False
        return True

    def _nearest(self, arm: str, kind: str, t: int) -> tuple | None:
        """The buffered message nearest to stamp t within one period (`pair_nearest`'s rule:
        the earlier one on a tie), scanning back from the newest (usually the match)."""
        buf = self._buf.get((arm, kind))
        if not buf:
            return None
        gap = self.period_ns or 5e8
        best, best_d = None, math.inf
        for b in reversed(buf):
            d = abs(b[0] - t)
            if d <= best_d:
                best, best_d = b, d
            if b[0] < t - gap:
                break
        return best if best_d <= gap else None

    def _resolve(self, t: int, recv: float) -> list[Paired]:
        q, jaw, known, sp, pose = {}, {}, {}, {}, {}
        for arm in self.arms:
            hit = self._nearest(arm, "js", t)
            if hit is None:
                self.unpaired += 1
                return []
            q[arm], recv = hit[1], max(recv, hit[2])
            jbuf = self._buf.get((arm, "jaw"))
            known[arm] = bool(jbuf)
            jaw[arm] = self._interp(jbuf, t) if jbuf else 0.0  # unknown jaw: a placeholder
            s = self._nearest(arm, "setpoint", t)
            sp[arm] = None if s is None else s[1]
            p = self._nearest(arm, "cp", t)
            pose[arm] = None if p is None else p[1]
        return [Paired(t, q, jaw, known, sp, pose, recv)]

    @staticmethod
    def _interp(buf: deque, t: int) -> float:
        """np.interp of the jaw at t (held at the ends), as the importer does: jaw topics may
        run at their own rate. Scans back from the newest message."""
        after = None
        for b in reversed(buf):
            if b[0] <= t:
                if after is None or b[0] == t:
                    return float(b[1])
                w = (t - b[0]) / (after[0] - b[0])
                return float(b[1] + w * (after[1] - b[1]))
            after = b
        return float(buf[0][1])


# ---------------------------------------------------------------- publishing


class JsonPublisher:
    """A std_msgs/String topic carrying one JSON object per message."""

    def __init__(self, dp: DomainParticipant, ros_topic: str) -> None:
        self.topic = ros_topic
        self._w = DataWriter(dp, Topic(dp, dds_topic(ros_topic), String, qos=ros_qos()))

    def publish(self, obj: dict) -> None:
        self._w.write(String(jsonio.dumps(obj)))


def wait_matched(writers: list[DataWriter], timeout_s: float, stop: threading.Event) -> bool:
    """Wait until every writer has a matched reader (False on timeout or stop)."""
    end = time.perf_counter() + timeout_s
    while time.perf_counter() < end and not stop.is_set():
        if all(w.get_publication_matched_status().current_count > 0 for w in writers):
            return True
        time.sleep(0.02)
    return False


def log_to_publish(path: str | Path, namespaces: dict[str, str]) -> Trajectory:
    """The joints of a project log that a replay publisher sends, checked against the
    `--arms` namespaces (InputError: no joint states, or an arm the log lacks)."""
    from twin.logs import read_log

    traj = read_log(path).trajectory
    if traj is None:
        raise InputError(f"{path}: has no /robot/joint_states to publish")
    missing = sorted(set(namespaces.values()) - set(traj.arms))
    if missing:
        raise InputError(f"--arms names arms {missing}; {path} has {sorted(traj.arms)}")
    return traj


class LogPublisher:
    """A project log's joints published as CRTK topics at the recorded rate (a robot stand-in)."""

    def __init__(
        self,
        dp: DomainParticipant,
        path: str | Path,
        namespaces: dict[str, str],
        rate_scale: float = 1.0,
    ) -> None:
        self.traj = log_to_publish(path, namespaces)
        self.rate_scale = float(rate_scale)
        self.published = 0
        self._arms = []
        for ns, arm in namespaces.items():
            names = list(robots.load(self.traj.arms[arm].robot).joint_names)
            js = self._writer(dp, f"/{ns}/measured_js")
            jaw = self._writer(dp, f"/{ns}/jaw/measured_js")
            self._arms.append((arm, names, js, jaw))

    @staticmethod
    def _writer(dp: DomainParticipant, name: str) -> DataWriter:
        return DataWriter(dp, Topic(dp, dds_topic(name), JointState, qos=ros_qos()), qos=ros_qos())

    @property
    def writers(self) -> list[DataWriter]:
        return [w for _, _, js, jaw in self._arms for w in (js, jaw)]

    def run(self, stop: threading.Event, start_ns: int | None = None) -> int:
        """Publish every sample, paced; returns how many were published (stops early on stop).
        Stamps: `start_ns` (default: now) + the log's time since its first sample."""
        t = self.traj.t
        base = time.time_ns() if start_ns is None else int(start_ns)
        wall0 = time.perf_counter()
        cols = [(arm, names, js, jaw, self.traj.arms[arm]) for arm, names, js, jaw in self._arms]
        for i in range(len(t)):
            if stop.is_set():
                break
            dt = float(t[i] - t[0])
            ahead = wall0 + dt / self.rate_scale - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
            ns = base + int(round(dt * 1e9))
            for _arm, names, js, jaw, a in cols:
                js.write(joint_state(ns, names, a.q[i]))
                jaw.write(joint_state(ns, ["jaw"], np.array([a.jaw[i]])))
            self.published += 1
        return self.published
