"""Live robot topics over ROS 1 (`twin monitor --source ros1`): the subscriber that turns
CRTK JointStates / PoseStamped and Raven II `ravenstate` into the live loop's messages, the
JSON publisher of alarms and status, and the log publisher that stands in for a robot.

- `Ros1Subscriber` subscribes per arm namespace to `measured_js`, `jaw/measured_js`,
  `setpoint_js` and `measured_cp` under their CRTK and dVRK 1.x names (`/<NS>/` and
  `/dvrk/<NS>/`, the bag importer's aliases), or to `/ravenstate` for Raven arms (`gold`,
  `green`). `wait` reads every connection's bytes (one selector, the loop's thread);
  `take()` splits and decodes them in bulk (`twin.ros.ros1_decode`) and converts at the edge
  exactly as `twin import-rosbag` does: joint names by `joint_columns`, Raven fields by
  `raven_arm` (degrees, micrometres, the gold/green arm mapping, the jaw from the grasp
  joints). A raven_state publisher's md5sum picks one of the shipped variants; an unknown one
  is read with the definition its connection header carries.
- `Ros1JsonPublisher`: std_msgs/String JSON (`/twin/alarm`, `/twin/status`).
- `Ros1LogPublisher`: a project log as CRTK measured_js + jaw/measured_js, or as ravenstate,
  at the recorded rate; every message is encoded up front, in bulk.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

import robots
from robots.errors import InputError
from twin import jsonio
from twin.fk import batch_poses
from twin.ros import messages as M
from twin.ros.bag import RAVEN_ARMS, RAVEN_FIELDS, RAVEN_GRASP, RAVEN_JOINTS, raven_arm
from twin.ros.bag_io import joint_columns, pose_matrix
from twin.ros.ros1_decode import (
    FixedLayout,
    JointStateLayout,
    header_frame_len,
    quat_matrices,
    split_frames,
    stamps,
)
from twin.ros.ros1_wire import Node, Publication, Subscription
from twin.ros.ros2_client import Msg, Paired, log_to_publish

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
KINDS = {
    "js": "measured_js",
    "jaw": "jaw/measured_js",
    "setpoint": "setpoint_js",
    "cp": "measured_cp",
}
RAVEN_DEFAULT_ARMS = {"gold": "left", "green": "right"}
# kinds in the order a sample's messages are handed to the pairer: the timeline last
ORDER = {"setpoint": 0, "cp": 1, "jaw": 2, "js": 3}


def ros1_type(msgtype: str) -> str:
    """`pkg/msg/Type` -> `pkg/Type` (ROS 1's name)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}"


def definition(store, msgtype: str) -> tuple[str, str]:
    """(message_definition, md5sum) of a type, as a ROS 1 connection header carries them."""
    return store.generate_msgdef(msgtype, ros_version=1)


def candidates(ns: str, crtk: str) -> list[str]:
    """Every topic name a dVRK publishes one CRTK quantity under (2.x and 1.x names)."""
    return [
        p + n for n in (crtk, *M.DVRK_ALIASES.get(crtk, ())) for p in (f"/{ns}/", f"/dvrk/{ns}/")
    ]


def is_raven(namespaces: dict[str, str]) -> bool:
    return set(namespaces) <= set(RAVEN_ARMS)


# ---------------------------------------------------------------- the subscriber


class _Input:
    """One subscription: per connection a byte buffer, its frames decoded block by block."""

    def __init__(self, sub: Subscription, decode: Callable) -> None:
        self.sub, self.decode = sub, decode
        self.buffers: dict[int, bytearray] = {}

    def drain(self, out: list[Msg]) -> int:
        """Convert everything received so far into `out`; returns the frames decoded."""
        n, inbox = 0, self.sub.inbox
        while inbox:
            cid, data, recv = inbox.popleft()
            buf = self.buffers.setdefault(cid, bytearray())
            if not data:  # the connection ended: a partial frame is lost with it
                self.buffers.pop(cid, None)
                continue
            buf += data
            blocks, used = split_frames(buf)
            del buf[:used]
            for block in blocks:
                n += len(block)
                self.decode(cid, block, recv, out)
        return n


class Ros1Subscriber:
    """The robot's topics over ROS 1 as the live loop's messages (see the module doc)."""

    def __init__(self, node: Node, namespaces: dict[str, str], robots_by_arm: dict[str, str]):
        self.node = node
        self.received = 0
        self.dropped = 0  # TCP loses nothing on the way; kept for the loop's status
        self.bad: dict[str, str] = {}
        self.live: set[tuple[str, str]] = set()
        self.topics: dict[tuple[str, str], str] = {}
        self._robots = {a: robots.load(r) for a, r in robots_by_arm.items()}
        self._store = M.typestore(1)
        self._inputs: dict[tuple[str, str], list[_Input]] = {}
        self._layouts: dict = {}
        self._jaw_in_js: set[str] = set()
        self._first = next(iter(namespaces.values()))  # the timeline: last among equal stamps
        if is_raven(namespaces):
            self._raven_arms = {RAVEN_ARMS[src]: arm for src, arm in namespaces.items()}
            topic = "/" + M.RAVEN_TOPIC
            for arm in namespaces.values():
                for kind in KINDS:
                    self.topics[(arm, kind)] = topic
            self._add(("*", "raven"), topic, ros1_type(M.RAVEN_TYPE), self._raven)
        else:
            for ns, arm in namespaces.items():
                for kind, crtk in KINDS.items():
                    names = candidates(ns, crtk)
                    self.topics[(arm, kind)] = names[0]
                    msgtype = (
                        "geometry_msgs/PoseStamped" if kind == "cp" else "sensor_msgs/JointState"
                    )
                    for topic in names:
                        self._add((arm, kind), topic, msgtype, self._crtk(arm, kind, topic))

    def _add(self, key, topic: str, msgtype: str, decode: Callable) -> None:
        sub = self.node.subscribe(topic, msgtype, start=False)  # `start` registers it
        self._inputs.setdefault(key, []).append(_Input(sub, decode))

    # ---- what the loop calls ----------------------------------------------------------------
    def start(self) -> None:
        """Register with the master and connect to the publishers (after the warm-up, so a
        publisher that waits for subscribers waits for a monitor that is ready)."""
        for inputs in self._inputs.values():
            for inp in inputs:
                self.node.register(inp.sub)

    def take(self) -> list[Msg | Paired]:
        """Every message received since the last call, converted, in the pairer's order
        (a ravenstate message is a whole sample: a `Paired`)."""
        out: list = []
        for inputs in self._inputs.values():
            for inp in inputs:
                self.received += inp.drain(out)
        self._update_live()
        out.sort(key=self._order)
        return out

    def _order(self, m: Msg | Paired) -> tuple:
        """`twin.ros.ros2_client.batch_order`'s order: partners first, the timeline last."""
        if isinstance(m, Paired):  # a whole sample (ravenstate): timeline
            return (True, m.stamp, 0)
        return (m.arm == self._first and m.kind == "js", m.stamp, ORDER[m.kind])

    def wait(self, timeout_s: float) -> None:
        """Until bytes arrive on a connection (read then), or timeout_s."""
        self.node.poll(timeout_s)

    def pending(self) -> bool:
        """Bytes received and not taken yet (what the sockets hold is read first)."""
        self.node.poll(0.0)
        return any(inp.sub.inbox for inputs in self._inputs.values() for inp in inputs)

    def arrival(self, arm: str, kind: str) -> float | None:
        """When the newest message of (arm, kind) arrived (perf s), None before the first."""
        key = ("*", "raven") if ("*", "raven") in self._inputs else (arm, kind)
        t = max((inp.sub.last_arrival for inp in self._inputs.get(key, [])), default=0.0)
        return t or None

    def warm(self) -> None:
        """Run each decoding step once (rosbags builds its decoders on first use)."""
        store = self._store
        T = store.types
        head = T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](1, 0), "")
        js = T[JOINT_STATE](head, ["a"], np.zeros(1), np.zeros(0), np.zeros(0))
        raw = bytes(store.serialize_ros1(js, JOINT_STATE))
        frame = np.frombuffer(len(raw).to_bytes(4, "little") + raw, np.uint8)
        blocks, _ = split_frames(bytearray(frame.tobytes()))
        JointStateLayout(store, raw).rows(blocks[0])
        pose = FixedLayout(store, "geometry_msgs/msg/PoseStamped", 0)
        quat_matrices(np.array([[0.0, 0.0, 0.0, 1.0]]))
        store.deserialize_ros1(np.zeros(pose.dtype.itemsize - 4, np.uint8).tobytes(), pose.typename)
        for v in M.RAVEN_VARIANTS:
            lay = FixedLayout(M.typestore(1, v), M.RAVEN_TYPE, 0)
            zeros = np.zeros(1, lay.dtype)
            lay.store.deserialize_ros1(zeros.tobytes()[4:], M.RAVEN_TYPE)
            if all(n in zeros.dtype.names for n in RAVEN_FIELDS):
                raven_arm({n: zeros[n].astype(float) for n in RAVEN_FIELDS}, 0)

    def errors(self) -> dict[str, str]:
        return {
            f"{inp.sub.topic} from {uri}": why
            for inputs in self._inputs.values()
            for inp in inputs
            for uri, why in inp.sub.errors.items()
        }

    def _update_live(self) -> None:
        for key, inputs in self._inputs.items():
            on = any(inp.sub.connected for inp in inputs)
            keys = (
                [(a, k) for a in self._raven_arms.values() for k in KINDS]
                if key[0] == "*"
                else [key]
            )
            for k in keys:
                (self.live.add if on else self.live.discard)(k)
        for arm in self._jaw_in_js:
            self.live.add((arm, "jaw"))

    # ---- CRTK ---------------------------------------------------------------------------------
    def _crtk(self, arm: str, kind: str, topic: str) -> Callable:
        def decode(cid: int, block: np.ndarray, recv: float, out: list[Msg]) -> None:
            sub = next(i.sub for i in self._inputs[(arm, kind)] if i.sub.topic == topic)
            if kind == "cp":
                self._poses(arm, topic, sub.headers.get(cid, {}), cid, block, recv, out)
                return
            start = 0
            while start < len(block):  # runs of frames with one layout (usually all of them)
                layout = self._joint_layout(cid, block[start])
                rows, same = layout.rows(block[start:])
                stop = start + (int(np.argmin(same)) if not same.all() else len(same))
                self._joints(arm, kind, topic, layout, rows[: stop - start], recv, out)
                start = stop

        return decode

    def _joint_layout(self, cid: int, frame: np.ndarray) -> JointStateLayout:
        key = (cid, frame[4:].tobytes()[: 16 + 64])  # one layout per names prefix
        lay = self._layouts.get(key)
        if lay is None or not lay.rows(frame[None])[1][0]:
            lay = JointStateLayout(self._store, frame[4:].tobytes())
            self._layouts[key] = lay
        return lay

    def _joints(self, arm, kind, topic, layout, rows, recv, out: list[Msg]) -> None:
        if not layout.counts[0]:  # effort-mode setpoints carry no positions (as the importer)
            return
        pos = rows["position"]
        t = _stamps_or_now(layout.stamps(rows))
        robot = self._robots[arm]
        if kind == "jaw":
            ok = np.isfinite(pos[:, 0])
            self._note_bad(topic, ok, "no finite jaw position")
            out += [
                Msg(arm, kind, int(s), float(v), recv)
                for s, v in zip(t[ok], pos[ok, 0], strict=True)
            ]
            return
        cols = self._columns(arm, layout, topic)
        if cols is None:
            return
        q = pos[:, cols]
        ok = np.isfinite(q).all(axis=1)
        self._note_bad(topic, ok, "non-finite value")
        out += [Msg(arm, kind, int(s), v, recv) for s, v in zip(t[ok], q[ok], strict=True)]
        names = layout.names
        if kind == "js" and "jaw" in names and "jaw" not in robot.joint_names:  # dVRK 1.x
            self._jaw_in_js.add(arm)
            jaw = pos[:, names.index("jaw")]
            out += [
                Msg(arm, "jaw", int(s), float(v), recv) for s, v in zip(t[ok], jaw[ok], strict=True)
            ]

    def _columns(self, arm: str, layout: JointStateLayout, topic: str) -> list[int] | None:
        if not hasattr(layout, "cols"):
            robot = self._robots[arm]
            try:
                layout.cols = (
                    joint_columns(layout.names, robot, topic)
                    if layout.names
                    else list(range(robot.nq))
                )
                if layout.counts[0] <= max(layout.cols):
                    raise InputError(f"{topic}: {layout.counts[0]} positions for {robot.nq} joints")
            except InputError as exc:
                self.bad.setdefault(topic, str(exc))
                layout.cols = None
        return layout.cols

    def _poses(self, arm, topic, header, cid, block, recv, out: list[Msg]) -> None:
        msgtype = M.ros2_name(header.get("type", "geometry_msgs/PoseStamped"))
        lay = self._fixed(("pose", cid, block.shape[1]), self._store, msgtype, block[0])
        rows = lay.rows(block)
        if rows is not None and msgtype == "geometry_msgs/msg/PoseStamped":
            p, o = rows["pose"]["position"], rows["pose"]["orientation"]
            T = np.broadcast_to(np.eye(4), (len(rows), 4, 4)).copy()
            T[:, :3, :3] = quat_matrices(np.stack([o["x"], o["y"], o["z"], o["w"]], 1))
            T[:, :3, 3] = np.stack([p["x"], p["y"], p["z"]], 1)
            t = _stamps_or_now(stamps(rows["header"]))
        else:  # TransformStamped (dVRK < 2.2): a child_frame_id string, decoded one by one
            msgs = [self._store.deserialize_ros1(f[4:].tobytes(), msgtype) for f in block]
            T = np.stack([pose_matrix(m) for m in msgs])
            t = _stamps_or_now(np.array([_ns(m.header.stamp) for m in msgs], dtype=np.int64))
        ok = np.isfinite(T).all(axis=(1, 2))
        self._note_bad(topic, ok, "non-finite pose")
        out += [Msg(arm, "cp", int(s), v, recv) for s, v in zip(t[ok], T[ok], strict=True)]

    # ---- Raven II -----------------------------------------------------------------------------
    def _raven(self, cid: int, block: np.ndarray, recv: float, out: list[Msg]) -> None:
        sub = self._inputs[("*", "raven")][0].sub
        store = self._raven_store(sub.headers.get(cid, {}))
        lay = self._fixed(("raven", cid, block.shape[1]), store, M.RAVEN_TYPE, block[0])
        rows = lay.rows(block)
        if rows is not None and all(n in rows.dtype.names for n in RAVEN_FIELDS):
            field = {n: rows[n].astype(float) for n in RAVEN_FIELDS}
            t = _stamps_or_now(stamps(rows["hdr"]))
        else:
            try:
                msgs = [store.deserialize_ros1(f[4:].tobytes(), M.RAVEN_TYPE) for f in block]
                field = {
                    n: np.array([np.asarray(getattr(m, n), float) for m in msgs])
                    for n in RAVEN_FIELDS
                }
            except Exception as exc:  # a layout without the joint fields
                self.bad.setdefault(sub.topic, f"cannot read raven_state ({exc})")
                return
            t = _stamps_or_now(np.array([_ns(m.hdr.stamp) for m in msgs], dtype=np.int64))
        ok = np.ones(len(t), bool)
        for values in field.values():
            ok &= np.isfinite(values.reshape(len(t), -1)).all(axis=1)
        self._note_bad(sub.topic, ok, "non-finite value")
        per_arm = {arm: raven_arm(field, index) for index, arm in self._raven_arms.items()}
        known = dict.fromkeys(per_arm, True)
        for i in np.flatnonzero(ok):  # one message is one whole sample: no pairing to wait for
            q = {arm: v[0][i] for arm, v in per_arm.items()}
            jaw = {arm: float(v[1][i]) for arm, v in per_arm.items()}
            sp = {arm: v[2][i] for arm, v in per_arm.items()}
            pose = {arm: v[3][i] for arm, v in per_arm.items()}
            out.append(Paired(int(t[i]), q, jaw, known, sp, pose, recv))

    def _raven_store(self, header: dict[str, str]):
        """The type store of a publisher's raven_state: a shipped variant with its md5sum,
        else one built from the definition in its connection header."""
        md5 = header.get("md5sum", "")
        key = ("raven-store", md5)
        if key not in self._layouts:
            store = next(
                (
                    M.typestore(1, v)
                    for v in M.RAVEN_VARIANTS
                    if definition(M.typestore(1, v), M.RAVEN_TYPE)[1] == md5
                ),
                None,
            )
            if store is None:
                store = get_typestore(Stores.ROS1_NOETIC)
                store.register(
                    get_types_from_msg(header.get("message_definition", ""), M.RAVEN_TYPE)
                )
            self._layouts[key] = store
        return self._layouts[key]

    def _fixed(self, key, store, msgtype: str, frame: np.ndarray) -> FixedLayout:
        lay = self._layouts.get(key)
        if lay is None:
            lay = self._layouts[key] = FixedLayout(store, msgtype, header_frame_len(frame))
        return lay

    def _note_bad(self, topic: str, ok: np.ndarray, why: str) -> None:
        if not ok.all():
            self.bad.setdefault(topic, f"{why} (message skipped)")

    def close(self) -> None:
        self.node.close()


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _stamps_or_now(t: np.ndarray) -> np.ndarray:
    """Header stamps; unstamped messages (0) get the receive time."""
    if (t == 0).any():
        t = np.where(t == 0, time.time_ns(), t)
    return t


# ---------------------------------------------------------------- publishing


class Ros1JsonPublisher:
    """A std_msgs/String topic carrying one JSON object per message."""

    def __init__(self, node: Node, topic: str) -> None:
        text, md5 = definition(M.typestore(1), STRING)
        self.topic = topic
        self.pub = node.advertise(topic, ros1_type(STRING), md5, text)

    def publish(self, obj: dict) -> None:
        raw = jsonio.dumps(obj).encode()
        self.pub.publish(len(raw).to_bytes(4, "little") + raw)


class Ros1LogPublisher:
    """A project log's joints as CRTK JointStates or as Raven II ravenstate (robot stand-in)."""

    def __init__(self, node: Node, path: str | Path, namespaces: dict[str, str], rate_scale=1.0):
        self.traj = log_to_publish(path, namespaces)
        self.rate_scale = float(rate_scale)
        self.published = 0
        self.node = node
        self._streams: list[tuple[Publication, Callable[[int, int], bytes]]] = []
        if is_raven(namespaces):
            self._raven(namespaces)
        else:
            for ns, arm in namespaces.items():
                a = self.traj.arms[arm]
                names = list(robots.load(a.robot).joint_names)
                self._joints(f"/{ns}/measured_js", names, a.q)
                self._joints(f"/{ns}/jaw/measured_js", ["jaw"], a.jaw[:, None])

    @property
    def publications(self) -> list[Publication]:
        return [p for p, _ in self._streams]

    def _joints(self, topic: str, names: list[str], values: np.ndarray) -> None:
        store = M.typestore(1)
        text, md5 = definition(store, JOINT_STATE)
        pub = self.node.advertise(topic, ros1_type(JOINT_STATE), md5, text)
        T = store.types
        first = T[JOINT_STATE](
            T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](0, 0), ""),
            names, np.asarray(values[0], float), np.zeros(0), np.zeros(0),
        )  # fmt: skip
        layout = JointStateLayout(store, bytes(store.serialize_ros1(first, JOINT_STATE)))
        rows = np.zeros(len(values), layout.dtype)
        raw = bytes(store.serialize_ros1(first, JOINT_STATE))
        rows.view(np.uint8).reshape(len(values), -1)[:, 4:] = np.frombuffer(raw, np.uint8)
        rows["_len"] = len(raw)
        rows["position"] = values
        self._streams.append((pub, self._encoder(rows, ("sec", "nsec"), None)))

    def _raven(self, namespaces: dict[str, str]) -> None:
        store = M.typestore(1, M.RAVEN_VARIANTS[0])
        text, md5 = definition(store, M.RAVEN_TYPE)
        pub = self.node.advertise("/" + M.RAVEN_TOPIC, ros1_type(M.RAVEN_TYPE), md5, text)
        rows = raven_rows(self.traj, namespaces, store)
        self._streams.append((pub, self._encoder(rows, None, "hdr")))

    @staticmethod
    def _encoder(rows: np.ndarray, flat: tuple | None, header: str | None) -> Callable:
        def encode(i: int, ns: int) -> bytes:
            row = rows[i : i + 1].copy()
            sec, nsec = divmod(ns, 1_000_000_000)
            if flat:
                row[flat[0]], row[flat[1]] = sec, nsec
            else:
                row[header]["stamp"]["sec"], row[header]["stamp"]["nanosec"] = sec, nsec
                row[header]["seq"] = i
            return row.tobytes()[4:]

        return encode

    def wait_subscribers(self, timeout_s: float, stop: threading.Event) -> bool:
        end = time.perf_counter() + timeout_s
        while time.perf_counter() < end and not stop.is_set():
            if all(p.subscribers for p in self.publications):
                return True
            time.sleep(0.02)
        return False

    def run(self, stop: threading.Event, start_ns: int | None = None) -> int:
        """Publish every sample, paced; stamps: `start_ns` (default now) + the log's time."""
        t = self.traj.t
        base = time.time_ns() if start_ns is None else int(start_ns)
        wall0 = time.perf_counter()
        for i in range(len(t)):
            if stop.is_set():
                break
            dt = float(t[i] - t[0])
            ahead = wall0 + dt / self.rate_scale - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
            ns = base + int(round(dt * 1e9))
            for pub, encode in self._streams:
                pub.publish(encode(i, ns))
            self.published += 1
        return self.published


def raven_rows(traj, namespaces: dict[str, str], store) -> np.ndarray:
    """[N] raven_state rows (`FixedLayout` of `store`'s variant, stamps 0) of a trajectory:
    `jpos` = `jpos_d` from the joints (degrees), `pos`/`ori` the twin's FK of them (um)."""
    lay = FixedLayout(store, M.RAVEN_TYPE, 0)
    n = len(traj.t)
    rows = np.zeros(n, lay.dtype)
    rows["_len"] = lay.dtype.itemsize - 4
    for src, arm in namespaces.items():
        a, index = traj.arms[arm], RAVEN_ARMS[src]
        jpos = raven_fields(a.q, a.jaw, index)
        rows["jpos"][:, 8 * index : 8 * index + 8] = jpos
        rows["jpos_d"][:, 8 * index : 8 * index + 8] = jpos  # setpoint = measured
        T = batch_poses(robots.load(a.robot), a.q)
        rows["pos"][:, 3 * index : 3 * index + 3] = np.round(T[:, :3, 3] * 1e6)
        rows["ori"][:, 9 * index : 9 * index + 9] = T[:, :3, :3].reshape(n, 9)
    rows["runlevel"] = 3
    return rows


def raven_fields(q: np.ndarray, jaw: np.ndarray, arm: int) -> np.ndarray:
    """[N, 8] one Raven arm's `jpos` block (degrees) for the twin's q [N, 6] and jaw [N]:
    the inverse of `twin.ros.bag.raven_joints` (grasp1/2 from the wrist yaw and the opening)."""
    out = np.zeros((len(q), 8))
    for col, j in enumerate(RAVEN_JOINTS):
        out[:, j] = q[:, col]
    g = np.asarray(q)[:, 5]
    out[:, RAVEN_GRASP[0]] = 0.5 * np.asarray(jaw) - g
    out[:, RAVEN_GRASP[1]] = 0.5 * np.asarray(jaw) + g
    return np.degrees(out)


def node_name(role: str) -> str:
    """A node name unique on the master: /twin_<role>_<pid>."""
    return f"/twin_{role}_{os.getpid()}"


__all__ = ["Ros1JsonPublisher", "Ros1LogPublisher", "Ros1Subscriber", "node_name"]
