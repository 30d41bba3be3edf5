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
from twin.types import ArmJoints, Trajectory

fox = pytest.importorskip("foxglove.schemas", reason="foxglove-sdk is a dev dependency")
from google.protobuf import descriptor_pb2  # noqa: E402 (foxglove-sdk brings protobuf)

_NUMBER = {1, 2}  # double, float
_INTEGER = {3, 4, 5, 6, 7, 13, 15, 16, 17, 18}
_TIME = ".google.protobuf.Timestamp"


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
    if type_name == _TIME:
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


def foxglove_messages(path: Path) -> list[tuple[str, str, bytes, int]]:
    out = []
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            if schema.name.startswith("foxglove."):
                out.append((schema.name, channel.topic, msg.data, msg.log_time))
    return out


def test_written_foxglove_messages_match_the_sdk_schemas(tmp_path: Path) -> None:
    path = write_trajectory(tmp_path / "a.mcap", sample(), pose_hz=200.0)
    with LogWriter(tmp_path / "b.mcap", {}) as w:
        w.log(0.5, "warning", "alarm start: envelope in G5 (left)")
        w.tool_pose(0.5, "left", np.eye(4))
    msgs = foxglove_messages(path) + foxglove_messages(tmp_path / "b.mcap")
    names = {name for name, *_ in msgs}
    assert names == {"foxglove.FrameTransforms", "foxglove.PoseInFrame", "foxglove.Log"}
    refs = {n: reference(n) for n in names}
    for name, topic, data, _ in msgs:
        full, types = refs[name]
        check(orjson.loads(data), full, types, f"{topic}")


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
    tfs = [(orjson.loads(d), t) for n, topic, d, t in foxglove_messages(path) if topic == TF]
    assert len(tfs) == 2 * 5  # one per arm per pose sample, at 0, 10, 20, 30, 40 ms
    first, log_time = tfs[0]
    assert log_time == SIM_EPOCH_NS  # t = 0 at the documented epoch
    edges = {(x["parent_frame_id"], x["child_frame_id"]) for m, _ in tfs for x in m["transforms"]}
    assert edges == {
        (p, c)
        for a in ("left", "right")
        for p, c in (("world", f"{a}_base"), (f"{a}_base", f"{a}_tool"))
    }
    log = read_log(path)
    t, T = log.tool_poses["left"]
    np.testing.assert_allclose(t, traj.t[::10])
    want = robots.load("raven2_left").tool_pose(traj.arms["left"].q[20], traj.arms["left"].jaw[20])
    np.testing.assert_allclose(T[2], want, atol=1e-9)
    assert log.info["epoch_ns"] == str(SIM_EPOCH_NS)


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
