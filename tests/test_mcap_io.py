"""MCAP logs: exact round trips, determinism, crash safety, and every bad-log case (real files)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import orjson
import pytest
from mcap.writer import CompressionType, Writer

import robots
from twin import cli
from twin.logs import (
    JOINT_STATES,
    LogError,
    LogWarning,
    LogWriter,
    read_log,
    write_trajectory,
)
from twin.logs import schemas as S
from twin.types import ArmJoints, Kinematics, Trajectory

ARMS = {"left": "raven2_left", "right": "raven2_right"}


def make_traj(n: int = 300, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    arms = {}
    for arm, name in ARMS.items():
        r = robots.load(name)
        arms[arm] = ArmJoints(
            name, r.lower + (r.upper - r.lower) * rng.random((n, 6)), rng.random(n)
        )
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, n))  # irregular: not reproducible from a rate
    gesture = np.array(["G1"] * (n // 3) + [""] * 10 + ["G11"] * (n - n // 3 - 10))
    erroneous = np.zeros(n, bool)
    erroneous[50:120] = True
    onset = np.full(n, np.nan)
    onset[50:120] = t[70]
    fault = np.array([""] * 100 + ["drift_3"] * 50 + ["stuck"] * 20 + [""] * (n - 170))
    meta = {
        "robot": "raven2",
        "task": "sim",
        "subject": "B",
        "trial": 3,
        "seed": 7,
        "nested": {"w": [1, 2.5, None], "s": "ü"},
    }
    return Trajectory(
        t, arms, gesture=gesture, erroneous=erroneous, fault=fault, error_onset=onset, meta=meta
    )


def raw_log(
    path: Path,
    topic: str,
    payloads: list,
    schema: str = "twin.JointStates",
    schema_data: bytes | None = None,
    meta: dict | None = None,
) -> Path:
    """An MCAP file written with the mcap library directly (for cases our writer refuses)."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        if meta is not None:
            w.add_metadata("twin.meta", meta)
        sid = w.register_schema(
            schema, "jsonschema", S.schema_bytes(schema) if schema_data is None else schema_data
        )
        cid = w.register_channel(topic, "json", sid)
        for i, p in enumerate(payloads):
            data = p if isinstance(p, bytes) else orjson.dumps(p)
            w.add_message(cid, i * 1000, data, i * 1000)
        w.finish()
    return path


def js(t: float, nq: int = 6, value: float | None = 0.1, robot: str = "raven2_left") -> dict:
    return {"t": t, "arms": {"left": {"robot": robot, "position": [value] * nq, "jaw": 0.2}}}


def check_error(path: Path, *needles: str) -> None:
    with pytest.raises(LogError) as exc:
        read_log(path)
    msg = str(exc.value)
    assert str(path) in msg
    for needle in needles:
        assert needle in msg, msg


# ---------------------------------------------------------------- round trips


def test_trajectory_round_trip_is_exact(tmp_path: Path) -> None:
    traj = make_traj()
    path = write_trajectory(tmp_path / "a.mcap", traj)
    log = read_log(path)
    back = log.require_trajectory()
    assert back.t.tobytes() == traj.t.tobytes()
    for arm, a in traj.arms.items():
        assert back.arms[arm].robot == a.robot
        assert back.arms[arm].q.tobytes() == a.q.tobytes()
        assert back.arms[arm].jaw.tobytes() == a.jaw.tobytes()
    assert back.gesture.tolist() == traj.gesture.tolist()
    assert back.fault.tolist() == traj.fault.tolist()
    assert np.array_equal(back.erroneous, traj.erroneous)
    assert np.array_equal(back.error_onset, traj.error_onset, equal_nan=True)
    assert back.meta == traj.meta
    assert log.topics[JOINT_STATES] == len(traj)
    assert log.topics["/labels/gesture"] == 3  # on change only
    assert [f["scenario_id"] for f in log.faults] == ["drift_3", "drift_3", "stuck", "stuck"]
    assert [f["active"] for f in log.faults] == [True, False, True, False]
    assert log.robots == ARMS


def test_absent_labels_stay_absent(tmp_path: Path) -> None:
    traj = make_traj().with_labels(gesture=None, fault=None, error_onset=None)
    back = read_log(write_trajectory(tmp_path / "a.mcap", traj)).trajectory
    assert back.gesture is None and back.fault is None and back.error_onset is None
    assert np.array_equal(back.erroneous, traj.erroneous)


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_same_trajectory_gives_same_bytes(tmp_path: Path, compression: str) -> None:
    traj = make_traj()
    a = write_trajectory(tmp_path / "a.mcap", traj, compression=compression).read_bytes()
    b = write_trajectory(tmp_path / "b.mcap", traj, compression=compression).read_bytes()
    assert a == b
    other = make_traj(seed=1)
    assert write_trajectory(tmp_path / "c.mcap", other, compression=compression).read_bytes() != a


def test_kinematics_log_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    n = 90
    t = np.arange(n) / 30.0
    kin = Kinematics(t, {"left": rng.normal(size=(n, 19)), "right": rng.normal(size=(n, 19))})
    labels = Trajectory(
        t,
        {},
        gesture=np.array(["G1"] * 40 + ["G2"] * 50),
        erroneous=np.arange(n) > 60,
        meta={"task": "Needle_Passing"},
    )
    log = read_log(write_trajectory(tmp_path / "k.mcap", labels, kin))
    assert log.trajectory is None
    assert log.t.tobytes() == t.tobytes()
    for arm in ("left", "right"):
        assert log.kinematics.arms[arm].tobytes() == kin.arms[arm].tobytes()
    assert log.gesture.tolist() == labels.gesture.tolist()
    assert np.array_equal(log.erroneous, labels.erroneous)
    assert log.meta == {"task": "Needle_Passing"}
    with pytest.raises(LogError, match="missing /robot/joint_states"):
        log.require_trajectory()


def test_streaming_writer_all_topics(tmp_path: Path) -> None:
    r = robots.load("dvrk_psm")
    q = (r.lower + r.upper) / 2
    T = r.tool_pose(q)
    path = tmp_path / "s.mcap"
    with LogWriter(path, {"robot": "dvrk_psm"}) as w:
        for i in range(5):
            ti = i * 0.01
            w.joint_states(ti, {"right": q + i * 1e-3}, {"right": 0.1}, {"right": "dvrk_psm"})
            w.tool_pose(ti, "right", T)
            w.context(ti, "G2", {"G2": 0.75, "G3": 0.25})
        w.gesture(0.0, "G2")
        w.fault(0.02, "s1", "outer_pitch", 0.05, True, "right")
        w.alarm(
            0.03,
            {
                "start": 0.03,
                "gesture": "G2",
                "source": "envelope",
                "reason": "speed",
                "score": np.float64(0.9),
            },
        )
        w.log(0.04, "warning", "hello")
        assert not path.exists()  # only the .partial exists until close
    log = read_log(path)
    assert log.trajectory.arms["right"].q[3].tolist() == (q + 3e-3).tolist()
    assert np.allclose(log.tool_poses["right"][1], T, atol=1e-12)
    assert log.contexts[1]["posterior"] == {"G2": 0.75, "G3": 0.25}
    assert log.alarms == [
        {
            "t": 0.03,
            "start": 0.03,
            "gesture": "G2",
            "source": "envelope",
            "reason": "speed",
            "score": 0.9,
        }
    ]
    assert log.fault.tolist() == ["", "", "s1", "s1", "s1"]
    assert log.gesture.tolist() == ["G2"] * 5
    assert log.messages[0]["level"] == 3 and log.messages[0]["message"] == "hello"
    assert not (tmp_path / "s.mcap.partial").exists()


# ---------------------------------------------------------------- crash safety


def test_exception_leaves_only_partial_file_which_reads(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    q = np.zeros(6)
    with pytest.raises(RuntimeError), LogWriter(path, {}) as w:
        for i in range(10):
            w.joint_states(i * 1e-3, {"left": q}, {"left": 0.0}, {"left": "raven2_left"})
        raise RuntimeError("boom")
    assert not path.exists()
    assert len(read_log(tmp_path / "x.mcap.partial").t) == 10


def test_flushed_messages_survive_a_hard_crash(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    w = LogWriter(path, {"task": "crash"})
    q = np.zeros(6)
    for i in range(40):
        w.joint_states(i * 1e-3, {"left": q}, {"left": 0.0}, {"left": "raven2_left"})
    w.flush()
    crashed = shutil.copy(w.partial_path, tmp_path / "crashed.mcap")  # as a kill would leave it
    w.close()
    with pytest.warns(LogWarning, match="truncated"):
        log = read_log(crashed)
    assert log.truncated and len(log.t) == 40 and log.meta == {"task": "crash"}


def test_truncated_file_reads_complete_messages_with_warning(tmp_path: Path) -> None:
    traj = make_traj(3000)
    full = write_trajectory(tmp_path / "a.mcap", traj, compression="none")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(LogWarning, match=r"cut\.mcap: truncated"):
        log = read_log(cut)
    n = len(log.t)
    assert log.truncated and 0 < n < len(traj)
    assert log.trajectory.arms["left"].q.tobytes() == traj.arms["left"].q[:n].tobytes()
    assert log.gesture.tolist() == traj.gesture[:n].tolist()


def test_corrupt_complete_file_is_refused(tmp_path: Path) -> None:
    full = write_trajectory(tmp_path / "a.mcap", make_traj(3000))
    data = bytearray(full.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(64)  # damage inside a chunk, footer and magic intact
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    check_error(bad, "corrupt")


# ---------------------------------------------------------------- bad logs


def test_not_an_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "notes.mcap"
    p.write_text("just some text, not MCAP\n")
    check_error(p, "not an MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    check_error(empty, "not an MCAP file")


def test_missing_joint_states(tmp_path: Path) -> None:
    p = raw_log(
        tmp_path / "g.mcap",
        "/labels/gesture",
        [{"t": 0.0, "gesture": "G1", "source": "truth"}],
        schema="twin.Gesture",
    )
    check_error(p, "missing /robot/joint_states")


def test_joint_count_not_matching_robot(tmp_path: Path) -> None:
    p = raw_log(tmp_path / "j.mcap", JOINT_STATES, [js(0.0), js(0.001), js(0.002), js(0.003, nq=5)])
    check_error(p, JOINT_STATES, "message 3", "5 joint values", "raven2_left has 6")


def test_unknown_robot(tmp_path: Path) -> None:
    p = raw_log(tmp_path / "r.mcap", JOINT_STATES, [js(0.0, robot="no_such_arm")])
    check_error(p, JOINT_STATES, "message 0", "unknown robot 'no_such_arm'")


def test_non_finite_values(tmp_path: Path) -> None:
    p = raw_log(tmp_path / "n.mcap", JOINT_STATES, [js(0.0), js(0.001), js(0.002, value=None)])
    check_error(p, JOINT_STATES, "message 2", "non-finite")
    k = {
        "t": 0.0,
        "position": [0.0, 1.0, 2.0],
        "rotation": [0.0] * 9,
        "velocity": [0.0] * 3,
        "angular_velocity": [0.0] * 3,
        "grasper": 0.0,
    }
    bad = {**k, "t": 1.0, "grasper": None}
    p = raw_log(tmp_path / "k.mcap", "/robot/left/kinematics", [k, bad], "twin.Kinematics")
    check_error(p, "/robot/left/kinematics", "message 1", "non-finite")


def test_time_going_backwards(tmp_path: Path) -> None:
    p = raw_log(
        tmp_path / "b.mcap", JOINT_STATES, [js(0.0), js(0.001), js(0.002), js(0.003), js(0.0025)]
    )
    check_error(p, JOINT_STATES, "message 4", "time goes backwards")


def test_unknown_schema_version(tmp_path: Path) -> None:
    future = S.schema_bytes("twin.JointStates", version=99)
    p = raw_log(tmp_path / "v.mcap", JOINT_STATES, [js(0.0)], schema_data=future)
    check_error(p, JOINT_STATES, "version 99", "knows version 1")
    unversioned = raw_log(tmp_path / "u.mcap", JOINT_STATES, [js(0.0)], schema_data=b"{}")
    check_error(unversioned, "declares no version")
    meta = {"format_version": "7", "meta_json": "{}"}
    p = raw_log(tmp_path / "m.mcap", JOINT_STATES, [js(0.0)], meta=meta)
    check_error(p, "twin.meta format_version '7'")


def test_wrong_schema_and_malformed_messages(tmp_path: Path) -> None:
    p = raw_log(
        tmp_path / "w.mcap",
        JOINT_STATES,
        [{"t": 0.0, "gesture": "G1", "source": "truth"}],
        schema="twin.Gesture",
    )
    check_error(p, JOINT_STATES, "expected twin.JointStates")
    p = raw_log(tmp_path / "j.mcap", JOINT_STATES, [js(0.0), b"{not json"])
    check_error(p, JOINT_STATES, "message 1", "not valid JSON")
    p = raw_log(tmp_path / "f.mcap", JOINT_STATES, [js(0.0), {"t": 0.001}])
    check_error(p, JOINT_STATES, "message 1", "malformed")


def test_writer_refuses_bad_samples(tmp_path: Path) -> None:
    q, jaw, rob = {"left": np.zeros(6)}, {"left": 0.0}, {"left": "raven2_left"}
    with LogWriter(tmp_path / "w.mcap", {}) as w:
        w.joint_states(0.01, q, jaw, rob)
        with pytest.raises(LogError, match="message 1: arm 'left': 5 joint values"):
            w.joint_states(0.02, {"left": np.zeros(5)}, jaw, rob)
        with pytest.raises(LogError, match="message 1: non-finite"):
            w.joint_states(0.02, {"left": np.full(6, np.nan)}, jaw, rob)
        with pytest.raises(LogError, match="message 1: time goes backwards"):
            w.joint_states(0.005, q, jaw, rob)
        with pytest.raises(LogError, match="time repeats"):
            w.joint_states(0.01, q, jaw, rob)
        with pytest.raises(LogError, match=">= 0"):
            w.gesture(-1.0, "G1")
        w.joint_states(0.011, q, jaw, rob)
    assert len(read_log(tmp_path / "w.mcap").t) == 2


# ---------------------------------------------------------------- twin info


def test_cli_info_prints_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_trajectory(tmp_path / "a.mcap", make_traj())
    assert cli.main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/robot/joint_states" in out and "300" in out
    assert "G11" in out and "drift_3" in out and "left=raven2_left" in out
    assert "alarms: 0" in out


def test_cli_info_bad_log_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = raw_log(tmp_path / "b.mcap", JOINT_STATES, [js(0.0), js(0.001, nq=4)])
    assert cli.main(["info", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "b.mcap" in err and "message 1" in err
    text = tmp_path / "t.mcap"
    text.write_text("hello")
    assert cli.main(["info", str(text)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_cli_info_truncated_warns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_trajectory(tmp_path / "a.mcap", make_traj(2000), compression="none").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the CLI must catch the warning itself
        assert cli.main(["info", str(cut)]) == 0
    captured = capsys.readouterr()
    assert "TRUNCATED" in captured.out and "warning" in captured.err


def test_tool_poses_and_foreign_topics(tmp_path: Path) -> None:
    traj = make_traj(2500)  # more than one writing block, both arms on the one /tf topic
    poses = {}
    for arm, j in traj.arms.items():
        r = robots.load(j.robot)
        poses[arm] = np.stack([r.tool_pose(q) for q in j.q])
    path = write_trajectory(tmp_path / "p.mcap", traj, tool_poses=poses)
    log = read_log(path)
    for arm, P in poses.items():
        t, T = log.tool_poses[arm]
        assert np.allclose(t, traj.t, atol=1e-9, rtol=0) and np.allclose(T, P, atol=1e-12)
    other = raw_log(
        tmp_path / "o.mcap", "/camera/whatever", [b'"anything"'], "vendor.Thing", schema_data=b"{}"
    )
    with pytest.raises(LogError, match="missing /robot/joint_states"):
        read_log(other)  # counted but not decoded; still no frames


def test_kinematics_arms_out_of_step(tmp_path: Path) -> None:
    path = tmp_path / "k.mcap"
    with LogWriter(path, {}) as w:
        for i in range(4):
            w.kinematics(i * 0.1, "left", np.zeros(19))
            w.kinematics(i * 0.1 + (0.05 if i == 2 else 0.0), "right", np.zeros(19))
    check_error(path, "/robot/right/kinematics", "message 2", "times differ")


def test_keep_payloads_gives_the_frames_bytes_of_one_read(tmp_path: Path) -> None:
    from twin.logs import iter_payloads

    path = write_trajectory(tmp_path / "a.mcap", make_traj())
    log = read_log(path, keep_payloads=True)
    frames = log.payloads[JOINT_STATES]
    assert len(frames) == len(log.t) == 300
    assert frames == [d for _, d in iter_payloads(path, (JOINT_STATES,))]
    assert read_log(path).payloads == {}
