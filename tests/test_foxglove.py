"""Logs open in Foxglove: foxglove.* messages and schemas match foxglove-sdk's definitions.

The reference is the official foxglove-sdk package's own schema of each well-known type (a
protobuf descriptor set); its JSON form has the same field names, google.protobuf.Timestamp
becoming {sec, nsec}. A small structural checker walks every written message against it.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

import robots
from twin.logs import SIM_EPOCH_NS, TF, LogWriter, read_log, schema_for_topic, write_trajectory
from twin.logs import schemas as S
from twin.logs.decode import quat_matrix
from twin.logs.topics import robot_description_topic
from twin.types import ArmJoints, Trajectory

fox = pytest.importorskip("foxglove.schemas", reason="foxglove-sdk is a dev dependency")
from google.protobuf import descriptor_pb2  # noqa: E402 (foxglove-sdk brings protobuf)

_NUMBER = {1, 2}  # double, float
_INTEGER = {3, 4, 5, 6, 7, 13, 15, 16, 17, 18}
_TIME = ".google.protobuf.Timestamp"
_DURATION = ".google.protobuf.Duration"


def reference(name: str) -> tuple[str, dict[str, Any]]:
    """(full name, {message full name: descriptor}) of foxglove-sdk's schema `name`."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        cls = getattr(fox, name.removeprefix("foxglove."))
    fds = descriptor_pb2.FileDescriptorSet.FromString(cls.get_schema().data)
    types = {}
    for f in fds.file:
        for m in f.message_type:
            types[f".{f.package}.{m.name}"] = m
    return f".{name}", types


def check(value: Any, type_name: str, types: dict[str, Any], at: str) -> None:
    """Assert `value` is the JSON form of message `type_name` (every field, nothing else)."""
    if type_name in (_TIME, _DURATION):
        assert isinstance(value, dict) and set(value) == {"sec", "nsec"}, at
        assert all(type(v) is int and v >= 0 for v in value.values()), at
        assert value["nsec"] < 1_000_000_000, at
        return
    m = types[type_name]
    assert isinstance(value, dict), f"{at}: not an object"
    assert set(value) == {f.name for f in m.field}, f"{at}: fields {sorted(value)}"
    enums = {f".{type_name[1:]}.{e.name}": {v.number for v in e.value} for e in m.enum_type}
    for f in m.field:
        items = value[f.name] if f.label == 3 else [value[f.name]]
        if f.label == 3:
            assert isinstance(items, list), f"{at}.{f.name}: not an array"
        for i, v in enumerate(items):
            where = f"{at}.{f.name}[{i}]"
            if f.type == 11:
                check(v, f.type_name, types, where)
            elif f.type == 14:
                assert type(v) is int and v in enums[f.type_name], where
            elif f.type in _NUMBER:
                assert type(v) in (int, float), where
            elif f.type in _INTEGER:
                assert type(v) is int, where
            elif f.type == 9:
                assert type(v) is str, where
            elif f.type == 8:
                assert type(v) is bool, where


def check_schema(doc: dict[str, Any], type_name: str, types: dict[str, Any], at: str) -> None:
    """Our JSON Schema of a foxglove type names exactly the reference's fields and types."""
    if type_name == _TIME:
        assert set(doc["properties"]) == {"sec", "nsec"}, at
        return
    m = types[type_name]
    assert set(doc["properties"]) == {f.name for f in m.field}, at
    for f in m.field:
        sub = doc["properties"][f.name]
        if f.label == 3:
            assert sub["type"] == "array", at
            sub = sub["items"]
        want = {11: "object", 14: "integer", 9: "string", 8: "boolean"}.get(f.type)
        want = want or ("number" if f.type in _NUMBER else "integer")
        assert sub["type"] == want, f"{at}.{f.name}: {sub['type']} != {want}"
        if f.type == 11:
            check_schema(sub, f.type_name, types, f"{at}.{f.name}")


def sample(n: int = 50) -> Trajectory:
    rng = np.random.default_rng(1)
    arms = {}
    for arm, name in (("left", "raven2_left"), ("right", "raven2_right")):
        r = robots.load(name)
        arms[arm] = ArmJoints(
            name, r.lower + (r.upper - r.lower) * rng.random((n, 6)), rng.random(n)
        )
    return Trajectory(np.arange(n) * 1e-3, arms, meta={"rate_hz": 1000})


def _plain(x: Any) -> Any:
    """A rosbags message as its Foxglove JSON form (ROS 2 Time's nanosec -> nsec)."""
    if hasattr(x, "__dataclass_fields__"):
        d = {k: _plain(getattr(x, k)) for k in x.__dataclass_fields__ if k != "__msgtype__"}
        return {"sec": d["sec"], "nsec": d["nanosec"]} if set(d) == {"sec", "nanosec"} else d
    if isinstance(x, list | np.ndarray):
        return [_plain(v) for v in x]
    return x.item() if isinstance(x, np.generic) else x


def decoder(schema: Any) -> Any:
    """payload -> JSON-form dict, for a JSON channel or (with rosbags' own CDR deserializer,
    from the schema's ROS 2 definition) a ros2msg/cdr one."""
    if schema.encoding != "ros2msg":
        return orjson.loads
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(schema.data.decode(), schema.name))
    return lambda data: _plain(store.deserialize_cdr(data, schema.name))


def foxglove_messages(path: Path) -> list[tuple[str, str, dict, int]]:
    """(foxglove.* schema name, topic, message as JSON-form dict, log time) of every message
    on a Foxglove schema, JSON or its ROS 2 form (foxglove_msgs/msg/X = foxglove.X)."""
    out, decoders = [], {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            name = schema.name.replace("foxglove_msgs/msg/", "foxglove.")
            if name.startswith("foxglove."):
                dec = decoders.get(schema.id) or decoders.setdefault(schema.id, decoder(schema))
                out.append((name, channel.topic, dec(msg.data), msg.log_time))
    return out


@pytest.mark.parametrize("encoding", ["cdr", "json"])
def test_written_foxglove_messages_match_the_sdk_schemas(tmp_path: Path, encoding: str) -> None:
    path = write_trajectory(tmp_path / "a.mcap", sample(), pose_hz=200.0, encoding=encoding)
    with LogWriter(tmp_path / "b.mcap", {}, encoding=encoding) as w:
        w.log(0.5, "warning", "alarm start: envelope in G5 (left)")
        w.tool_pose(0.5, "left", np.eye(4))
        w.scene(0.5, "left", "alarm", "envelope: jaw_angle (G5)")
        w.scene(0.6, "right", "ok", "ok  G5")
    msgs = foxglove_messages(path) + foxglove_messages(tmp_path / "b.mcap")
    names = {name for name, *_ in msgs}
    assert names == {
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.Log",
        "foxglove.SceneUpdate",
    }
    refs = {n: reference(n) for n in names}
    for name, topic, msg, _ in msgs:
        full, types = refs[name]
        check(msg, full, types, f"{topic}")


def test_schema_texts_match_the_sdk_fields() -> None:
    for name in ("foxglove.FrameTransforms", "foxglove.PoseInFrame", "foxglove.Log"):
        full, types = reference(name)
        check_schema(orjson.loads(S.schema_bytes(name)), full, types, name)


def test_checker_refuses_a_wrong_message() -> None:
    full, types = reference("foxglove.Log")
    good = {"timestamp": {"sec": 1, "nsec": 2}, "level": 3, "message": "m", "name": "n"}
    good |= {"file": "", "line": 0}
    check(good, full, types, "log")
    for bad in ({**good, "level": 9}, {**good, "extra": 1}, {**good, "timestamp": 1.5}):
        with pytest.raises(AssertionError):
            check(bad, full, types, "log")


def test_tf_frames_timestamps_and_rate(tmp_path: Path) -> None:
    traj = sample(50)
    path = write_trajectory(tmp_path / "a.mcap", traj, pose_hz=100.0)  # every 10th frame
    tfs = [(m, t) for n, topic, m, t in foxglove_messages(path) if topic == TF]
    assert len(tfs) == 5  # one per pose sample (both arms), at 0, 10, 20, 30, 40 ms
    first, log_time = tfs[0]
    assert log_time == SIM_EPOCH_NS  # t = 0 at the documented epoch
    edges = {(x["parent_frame_id"], x["child_frame_id"]) for m, _ in tfs for x in m["transforms"]}
    for a in ("left", "right"):
        assert {
            ("world", f"{a}_base"),
            (f"{a}_base", f"{a}_tool"),
            (f"{a}_base", f"{a}/base"),
        } <= edges
        assert (f"{a}/grasper_yaw_link", f"{a}/jaw_1_link") in edges  # the jaw fingers too
    log = read_log(path)
    t, T = log.tool_poses["left"]
    np.testing.assert_allclose(t, traj.t[::10])
    want = robots.load("raven2_left").tool_pose(traj.arms["left"].q[20], traj.arms["left"].jaw[20])
    np.testing.assert_allclose(T[2], want, atol=1e-9)
    assert log.info["epoch_ns"] == str(SIM_EPOCH_NS)


def _chain(tf: dict, frame: str) -> np.ndarray:
    """The world pose of `frame` from one /tf message (parent links followed to world)."""
    by_child = {x["child_frame_id"]: x for x in tf["transforms"]}
    T = np.eye(4)
    while frame != "world":
        x = by_child[frame]
        A = np.eye(4)
        r = x["rotation"]
        A[:3, :3] = quat_matrix(np.array([[r["x"], r["y"], r["z"], r["w"]]]))[0]
        A[:3, 3] = [x["translation"][k] for k in "xyz"]
        T, frame = A @ T, x["parent_frame_id"]
    return T


def test_every_urdf_link_is_on_tf_where_the_twin_puts_it(tmp_path: Path) -> None:
    import xml.etree.ElementTree as ET

    traj = sample(30)
    path = write_trajectory(tmp_path / "a.mcap", traj, pose_hz=100.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        urdfs = {a.name: a.data.decode() for a in reader.iter_attachments()}
        described = {c.topic: m.data for _, c, m in reader.iter_messages(topics=None)
                     if c.topic.endswith("/robot_description")}  # fmt: skip
    assert set(urdfs) == {"left.urdf", "right.urdf"}
    tf = next(m for _, topic, m, _ in foxglove_messages(path) if topic == TF)  # t = 0
    children = {x["child_frame_id"] for x in tf["transforms"]}
    for arm, robot in (("left", "raven2_left"), ("right", "raven2_right")):
        links = [x.get("name") for x in ET.fromstring(urdfs[f"{arm}.urdf"]).iter("link")]
        assert links and all(name.startswith(f"{arm}/") for name in links)
        assert set(links) <= children, set(links) - children
        assert urdfs[f"{arm}.urdf"].encode() in described[f"/robot/{arm}/robot_description"]
        r = robots.load(robot)
        q0, jaw0 = traj.arms[arm].q[0], traj.arms[arm].jaw[0]
        for link in ("tool_tip", "jaw_1_link", "wrist_link"):
            want = r.frame_pose(link, q0, jaw0)
            np.testing.assert_allclose(_chain(tf, f"{arm}/{link}"), want, atol=1e-9)


def _panels(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def test_layout_panels_and_topics_exist() -> None:
    layout = orjson.loads((Path(__file__).parents[1] / "viz" / "foxglove_layout.json").read_bytes())
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == {"3D", "Plot", "RosOut", "StateTransitions"}
    topics = set()
    for cfg in layout["configById"].values():
        topics |= set(cfg.get("topics", {}))
        topics |= {p["value"].split(".")[0] for p in cfg.get("paths", [])}
        topics |= {cfg["topicToRender"]} if "topicToRender" in cfg else set()
    assert all(schema_for_topic(t) for t in topics), topics
    assert layout["configById"]["3D!twin-arms"]["followTf"] == "world"  # the /tf root
    urdfs = [x for x in layout["configById"]["3D!twin-arms"]["layers"].values()
             if x["layerId"] == "foxglove.Urdf"]  # fmt: skip
    assert sorted(x["topic"] for x in urdfs) == [
        robot_description_topic(a) for a in ("left", "right")
    ]


def test_alarm_markers_follow_the_alarms_per_arm() -> None:
    from monitors.alarms.fusion import Alarm
    from viz.loops.markers import AlarmMarkers

    m = AlarmMarkers(["left", "right"])
    assert m.states("G5") == {"left": ("ok", "ok  G5"), "right": ("ok", "ok  G5")}
    jaw = Alarm(1.0, "G5", "envelope", "jaw_angle", 1.0, arm="left")
    stall = Alarm(1.2, "", "envelope", "stream_stalled", 1.0)
    m.start(jaw)
    assert m.states("G5")["left"] == ("alarm", "envelope: jaw_angle (G5)")
    assert m.states("G5")["right"][0] == "ok"
    m.start(stall)  # no arm: on every arm
    assert {s for s, _ in m.states("").values()} == {"stalled"}
    m.end(stall)
    m.end(jaw)
    assert m.states("G6")["left"] == ("ok", "ok  G6")
    assert m.due(0.0) and not m.due(0.1) and m.due(0.1, changed=True) and m.due(0.31)


def _counts(path: Path) -> dict[str, int]:
    """Messages per topic, from the file's summary."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    return {
        summary.channels[cid].topic: n
        for cid, n in summary.statistics.channel_message_counts.items()
    }


def test_pose_rate_flags_set_how_often_the_arms_are_drawn(tmp_path: Path) -> None:
    """`--pose-rate` of simulate and import-rosbag: the tool poses and /tf at that rate
    (100 Hz by default), 'all': one per joint sample."""
    from test_rosbag import dvrk_bag

    from twin.cli import main

    for flag, expect in (([], 1001), (["--pose-rate", "50"], 501), (["--pose-rate", "all"], 2001)):
        out = tmp_path / f"sim{len(flag)}{expect}"
        argv = ["simulate", "--subjects", "1", "--demos", "1", "--duration", "10", "--rate", "200"]
        assert main([*argv, "--out", str(out), "--quiet", *flag]) == 0
        (log,) = out.glob("*.mcap")
        n = _counts(log)
        assert n[TF] == n["/robot/left/tool_pose"] == expect and n["/robot/joint_states"] == 2001
    bag = dvrk_bag(tmp_path / "psm2", "ros1", seconds=1.0)[0]
    for flag in ([], ["--pose-rate", "all"]):
        out = tmp_path / f"imported{len(flag)}.mcap"
        assert main(["import-rosbag", str(bag), "--out", str(out), *flag]) == 0
        n = _counts(out)  # the bag's ~100 Hz: about one pose per sample by default too
        assert n[TF] == n["/robot/right/tool_pose"] and n["/robot/joint_states"] >= 90
        assert n[TF] == n["/robot/joint_states"] if flag else n[TF] <= n["/robot/joint_states"]
