"""The high-rate topics in ROS 2 CDR (the default) and in JSON (logs written before): both
read to the same trajectories; rosbags' own CDR serializer makes the same bytes from the
schemas' ROS 2 definitions; the mcap library reads our files (CRCs, attachments) as we do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

import robots
from twin.logs import JOINT_STATES, LogError, LogWriter, read_log, write_trajectory
from twin.logs import schemas as S
from twin.logs.binary import message_dict
from twin.types import ArmJoints, Kinematics, Trajectory


def demo(n: int = 700) -> Trajectory:
    rng = np.random.default_rng(3)
    arms = {}
    for arm, name in (("left", "raven2_left"), ("right", "raven2_right")):
        r = robots.load(name)
        arms[arm] = ArmJoints(
            name, r.lower + (r.upper - r.lower) * rng.random((n, 6)), rng.random(n)
        )
    g = np.array(["G1"] * (n // 2) + ["G5"] * (n - n // 2))
    return Trajectory(np.arange(n) * 1e-3, arms, meta={"rate_hz": 1000}, gesture=g)


def test_cdr_and_json_logs_read_to_the_same_trajectories(tmp_path: Path) -> None:
    traj = demo()
    kin = Kinematics(traj.t, {"left": np.random.default_rng(0).random((len(traj), 19))})
    logs = {}
    for enc in ("cdr", "json"):
        path = write_trajectory(tmp_path / f"{enc}.mcap", traj, kin, encoding=enc)
        logs[enc] = read_log(path)
    a, b = logs["cdr"], logs["json"]
    for arm in ("left", "right"):
        for x, y in (
            (a.trajectory.arms[arm], b.trajectory.arms[arm]),
            (traj.arms[arm], a.trajectory.arms[arm]),
        ):
            assert x.q.tobytes() == y.q.tobytes() and x.jaw.tobytes() == y.jaw.tobytes()
        assert np.array_equal(a.tool_poses[arm][0], b.tool_poses[arm][0])
        assert np.array_equal(a.tool_poses[arm][1], b.tool_poses[arm][1])
    assert a.t.tobytes() == b.t.tobytes() == traj.t.tobytes()
    assert a.kinematics.arms["left"].tobytes() == kin.arms["left"].tobytes()
    assert list(a.gesture) == list(b.gesture) == list(traj.gesture)
    assert a.topics == b.topics | {"/tf": a.topics["/tf"]}  # one /tf per pose tick in CDR


def test_rosbags_serializes_our_bytes_from_the_ros2_definitions(tmp_path: Path) -> None:
    path = write_trajectory(tmp_path / "a.mcap", demo(60))
    with LogWriter(tmp_path / "b.mcap", {}) as w:
        w.kinematics(0.5, "left", np.arange(19.0))
    store = get_typestore(Stores.EMPTY)
    seen = set()
    for p in (path, tmp_path / "b.mcap"):
        with open(p, "rb") as f:
            for schema, _, msg in make_reader(f).iter_messages():
                if schema.encoding != "ros2msg":
                    continue
                if schema.name not in seen:
                    store.register(get_types_from_msg(schema.data.decode(), schema.name))
                    seen.add(schema.name)
                obj = store.deserialize_cdr(msg.data, schema.name)
                assert store.serialize_cdr(obj, schema.name) == msg.data
                if schema.name == "twin_msgs/msg/JointStates":
                    assert message_dict(schema.name, msg.data)["arms"]["left"]["position"] == list(
                        obj.arms[0].position
                    )
    assert seen == set(S.BINARY.values()) | {"std_msgs/msg/String"}


def test_the_mcap_library_reads_our_files_crcs_and_attachments(tmp_path: Path) -> None:
    path = write_trajectory(tmp_path / "a.mcap", demo(300))
    ours = read_log(path)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        counts: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        summary = reader.get_summary()
        names = [a.name for a in reader.iter_attachments()]
    assert counts == ours.topics
    assert summary.statistics.attachment_count == 2 and sorted(names) == ["left.urdf", "right.urdf"]


def test_a_changed_layout_or_nan_is_refused_in_cdr(tmp_path: Path) -> None:
    rob = {"left": "raven2_left", "right": "raven2_right"}
    with LogWriter(tmp_path / "w.mcap", {}) as w:
        w.joint_states(0.0, {"left": np.zeros(6)}, {"left": 0.0}, rob)
        with pytest.raises(
            LogError, match=r"joint_states message 1: arms .* differ from the first"
        ):
            w.joint_states(
                0.001, {"left": np.zeros(6), "right": np.zeros(6)}, {"left": 0, "right": 0}, rob
            )
        with pytest.raises(LogError, match=r"joint_states message 1: non-finite value"):
            w.joint_states(0.001, {"left": np.full(6, np.nan)}, {"left": 0.0}, rob)
    # a log whose messages change layout (written by another tool) is refused on reading
    with LogWriter(tmp_path / "x.mcap", {}) as w:
        w.joint_states(0.0, {"left": np.zeros(6)}, {"left": 0.0}, rob)
        w._first_key.clear()
        w.joint_states(0.001, {"right": np.zeros(6)}, {"right": 0.0}, rob)
    with pytest.raises(
        LogError, match=rf"{JOINT_STATES} message 1: arms, robots and joint counts differ"
    ):
        read_log(tmp_path / "x.mcap")
