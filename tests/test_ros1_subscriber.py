"""The ROS 1 source's edge without a network (`twin.ros.ros1_client.Ros1Subscriber`): the
bytes a publisher's TCPROS connection delivers, with the connection header it sends, go
through the subscriber's own split / decode / convert path and come out as the importer
(`read_bag`, what `twin import-rosbag` and `twin replay` of a bag call) reads the same
messages: every shipped `raven_state` version (picked by the md5sum the publisher sends), a
version the project does not ship (read with the definition the header carries), and a
dVRK 1.x console's alias topics. Plus the master URI and host defaults of `--source ros1`.
tests/test_ros1.py runs the whole chain against a real roscore and rospy nodes."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from twin.ros import messages as M
from twin.ros.bag import read_bag
from twin.ros.ros1_client import Ros1Subscriber, definition
from twin.ros.ros1_decode import FixedLayout
from twin.ros.ros1_wire import DEFAULT_MASTER, Ros1Error, Subscription, master_uri, own_host
from twin.ros.ros2_client import Msg, Paired

T0 = 1_700_000_000 * 10**9
N = 40  # messages (1 kHz)
RAVEN = {"gold": "left", "green": "right"}
RAVEN_ROBOTS = {"left": "raven2_left", "right": "raven2_right"}


class _Node:
    """The part of `ros1_wire.Node` a subscriber uses before `start()` (no master)."""

    def __init__(self) -> None:
        self.subscriptions: dict[str, Subscription] = {}

    def subscribe(self, topic: str, msgtype: str, md5sum: str = "*", start: bool = True):
        sub = Subscription(self, topic, msgtype, md5sum)
        self.subscriptions[topic] = sub
        return sub

    def poll(self, timeout_s: float) -> None:
        pass

    def close(self) -> None:
        pass


def _deliver(sub: Subscription, header: dict, frames: bytes, chunks: int = 3) -> None:
    """What `Node.poll` appends for one connection: its bytes in chunks cut mid-frame."""
    sub.headers[0] = header
    cuts = np.linspace(0, len(frames), chunks + 1).astype(int)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        sub.inbox.append((0, frames[a:b], 1.0))


def _raven_rows(store, rng) -> np.ndarray:
    """[N] raven_state rows of `store`'s variant (a fixed layout): plausible joints."""
    rows = np.zeros(N, FixedLayout(store, M.RAVEN_TYPE, 0).dtype)
    rows["_len"] = rows.dtype.itemsize - 4
    rows["jpos"] = rng.uniform(-60, 60, size=(N, 16))
    rows["jpos_d"] = rows["jpos"] + rng.normal(0, 0.5, size=(N, 16))
    rows["pos"] = rng.integers(-100_000, 100_000, size=(N, 6))
    rows["ori"] = rng.normal(size=(N, 18))
    rows["runlevel"] = 3
    stamps = T0 + np.arange(N, dtype=np.int64) * 1_000_000
    rows["hdr"]["seq"] = np.arange(N)
    rows["hdr"]["stamp"]["sec"], rows["hdr"]["stamp"]["nanosec"] = divmod(stamps, 10**9)
    return rows


def _bag(path, store, raws: list[bytes]):
    with Writer(path) as w:
        conn = w.add_connection("/ravenstate", M.RAVEN_TYPE, typestore=store)
        for i, raw in enumerate(raws):
            w.write(conn, T0 + i * 1_000_000, raw)
    return read_bag(path, "raven2")


def _live(store, frames: bytes) -> tuple[Ros1Subscriber, list[Paired]]:
    sub = Ros1Subscriber(_Node(), RAVEN, RAVEN_ROBOTS)
    text, md5 = definition(store, M.RAVEN_TYPE)
    header = {"type": "raven_2/raven_state", "md5sum": md5, "message_definition": text}
    _deliver(sub._inputs[("*", "raven")][0].sub, header, frames)
    return sub, sub.take()


def _same_as_importer(got: list[Paired], rec) -> None:
    traj = rec.trajectory
    assert len(got) == len(traj.t) == N
    assert [p.stamp for p in got] == [rec.start_ns + round(t * 1e9) for t in traj.t]
    for arm in ("left", "right"):
        a, r = traj.arms[arm], rec.arms[arm]
        np.testing.assert_array_equal(np.stack([p.q[arm] for p in got]), a.q)
        np.testing.assert_array_equal([p.jaw[arm] for p in got], a.jaw)
        np.testing.assert_array_equal(np.stack([p.setpoint[arm] for p in got]), r.setpoint_q)
        np.testing.assert_array_equal(np.stack([p.pose[arm] for p in got]), r.measured_pose)


@pytest.mark.parametrize("variant", M.RAVEN_VARIANTS)
def test_every_raven_state_version_live_is_the_importers(variant, tmp_path):
    store = M.typestore(1, variant)
    rows = _raven_rows(store, np.random.default_rng(len(variant)))
    sub, got = _live(store, rows.tobytes())  # TCPROS frames: length + message, back to back
    assert sub.received == N and sub.bad == {}
    raws = [rows[i : i + 1].tobytes()[4:] for i in range(N)]
    _same_as_importer(got, _bag(tmp_path / "r.bag", store, raws))
    # the md5sum picked this variant: its store, not the first that decodes
    assert sub._layouts[("raven-store", definition(store, M.RAVEN_TYPE)[1])] is store


def test_an_unshipped_raven_state_is_read_with_the_publishers_definition(tmp_path):
    """A lab's own raven_state (a string appended: no fixed layout) is decoded message by
    message with the definition its connection header carries, to the importer's values."""
    text = M.msg_text("raven_2", "raven_state_uw_kinetic.msg") + "\nstring lab_note\n"
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(text, M.RAVEN_TYPE))
    assert definition(store, M.RAVEN_TYPE)[1] not in {
        definition(M.typestore(1, v), M.RAVEN_TYPE)[1] for v in M.RAVEN_VARIANTS
    }
    base = _raven_rows(M.typestore(1, "uw_kinetic"), np.random.default_rng(5))
    raws = []
    for i in range(N):
        m = M.typestore(1, "uw_kinetic").deserialize_ros1(
            base[i : i + 1].tobytes()[4:], M.RAVEN_TYPE
        )
        fields = {k: getattr(m, k) for k in m.__dataclass_fields__ if k != "__msgtype__"}
        own = store.types[M.RAVEN_TYPE](**fields, lab_note="x" * (i % 3))  # lengths vary
        raws.append(bytes(store.serialize_ros1(own, M.RAVEN_TYPE)))
    frames = b"".join(len(r).to_bytes(4, "little") + r for r in raws)
    sub, got = _live(store, frames)
    assert sub.received == N and sub.bad == {}
    _same_as_importer(got, _bag(tmp_path / "own.bag", store, raws))


def test_dvrk_1x_alias_topics_feed_the_crtk_kinds():
    """A dVRK 1.x console: /dvrk/PSM1/state_joint_current (7 joints, `jaw` among them),
    state_joint_desired and position_cartesian_current, read as measured_js, jaw,
    setpoint_js and measured_cp."""
    from tests.test_live_loop import _frames

    store = M.typestore(1)
    T = store.types
    names = [
        "outer_yaw", "outer_pitch", "outer_insertion", "outer_roll",
        "outer_wrist_pitch", "outer_wrist_yaw", "jaw",
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.5, 0.5, size=(N, 7))
    q[:, 2] = 0.1

    def head(i: int):
        return T["std_msgs/msg/Header"](
            i, T["builtin_interfaces/msg/Time"](*divmod(T0 + i * 10**6, 10**9)), ""
        )

    def js(i: int, pos) -> bytes:
        m = T["sensor_msgs/msg/JointState"](head(i), names, pos, np.zeros(0), np.zeros(0))
        return bytes(store.serialize_ros1(m, "sensor_msgs/msg/JointState"))

    def cp(i: int) -> bytes:
        P = "geometry_msgs/msg/"
        pose = T[P + "Pose"](T[P + "Point"](0.0, 0.0, -0.1 * i), T[P + "Quaternion"](0, 0, 0, 1))
        return bytes(store.serialize_ros1(T[P + "PoseStamped"](head(i), pose), P + "PoseStamped"))

    sub = Ros1Subscriber(_Node(), {"PSM1": "left"}, {"left": "dvrk_psm"})
    topics = {inp.sub.topic: inp.sub for inputs in sub._inputs.values() for inp in inputs}
    for crtk in ("measured_js", "state_joint_current", "jaw/measured_js", "state_jaw_current"):
        assert {f"/PSM1/{crtk}", f"/dvrk/PSM1/{crtk}"} <= set(topics)
    feeds = {
        "state_joint_current": ("sensor_msgs/JointState", [js(i, q[i]) for i in range(N)]),
        "state_joint_desired": ("sensor_msgs/JointState", [js(i, q[i] + 0.01) for i in range(N)]),
        "position_cartesian_current": ("geometry_msgs/PoseStamped", [cp(i) for i in range(N)]),
    }
    for name, (msgtype, raws) in feeds.items():
        _deliver(topics[f"/dvrk/PSM1/{name}"], {"type": msgtype}, bytes(_frames(raws)))
    got: list[Msg] = sub.take()
    by = {k: [m for m in got if m.kind == k] for k in ("js", "jaw", "setpoint", "cp")}
    assert {k: len(v) for k, v in by.items()} == dict.fromkeys(by, N)
    assert [m.stamp for m in by["js"]] == [T0 + i * 10**6 for i in range(N)]
    np.testing.assert_array_equal(np.stack([m.values for m in by["js"]]), q[:, :6])
    np.testing.assert_array_equal([m.values for m in by["jaw"]], q[:, 6])
    np.testing.assert_array_equal(np.stack([m.values for m in by["setpoint"]]), q[:, :6] + 0.01)
    np.testing.assert_allclose([m.values[2, 3] for m in by["cp"]], -0.1 * np.arange(N))
    sub._update_live()
    assert ("left", "jaw") in sub.live  # the jaw comes with the joints: waited for
    assert sub.bad == {}


def test_master_uri_and_own_host_defaults(monkeypatch):
    for var in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME"):
        monkeypatch.delenv(var, raising=False)
    assert master_uri("ros1") == DEFAULT_MASTER == "http://127.0.0.1:11311"
    assert own_host() == "127.0.0.1"  # the loopback unless the user says otherwise
    monkeypatch.setenv("ROS_MASTER_URI", "http://robot-pc:11311")
    assert master_uri("ros1") == "http://robot-pc:11311"
    assert master_uri("ros1:http://10.0.0.2:11312") == "http://10.0.0.2:11312"
    with pytest.raises(Ros1Error, match="must be http://HOST:PORT"):
        master_uri("ros1:robot-pc:11311")
    monkeypatch.setenv("ROS_HOSTNAME", "monitor-pc")
    assert own_host() == "monitor-pc"
    monkeypatch.setenv("ROS_IP", "10.0.0.5")
    assert own_host() == "10.0.0.5"  # ROS_IP wins over ROS_HOSTNAME, as in ROS 1
