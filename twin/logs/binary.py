"""Decoding a log's CDR topics in bulk (the reader's binary side; decode.py is the JSON one).

Each topic's first message gives the layout (twin/logs/cdr.py); every message must have it
(same arms, robots, joint counts, frames), which one compare of the constant bytes checks.
The checks and messages are the JSON reader's: file, topic, 0-based message index.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

import robots as robot_models
from twin.logs import cdr
from twin.logs.container import Payloads
from twin.logs.decode import quat_matrix
from twin.logs.topics import LogError
from twin.logs.topics import where as _where
from twin.types import ArmJoints


def _rows(path: Path, topic: str, pay: Payloads, lay: cdr.Layout, what: str) -> np.ndarray:
    """The messages as the layout's structured array, every constant byte checked."""
    rows = pay.rows(lay.size)
    if rows is None:
        sizes = np.concatenate([n for _, _, n in pay.pieces])
        i = int(np.argmax(sizes != lay.size))
        raise LogError(
            f"{_where(path, topic, i)}: {sizes[i]} bytes, the first message's {what} has {lay.size}"
        )
    try:
        return lay.decode(rows)
    except cdr.CdrError as exc:
        i = int(str(exc).split()[1].rstrip(":"))
        raise LogError(
            f"{_where(path, topic, i)}: {what} differ from the first message's"
        ) from None


def _first(path: Path, topic: str, pay: Payloads, parse, what: str):
    try:
        return parse(pay.first())
    except cdr.CdrError as exc:
        raise LogError(f"{_where(path, topic, 0)}: not a {what} message ({exc})") from None


def _finite(path: Path, topic: str, what: str, a: np.ndarray) -> np.ndarray:
    bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    if bad.any():
        raise LogError(f"{_where(path, topic, int(np.argmax(bad)))}: non-finite value in {what}")
    return a


def _times(path: Path, topic: str, t: np.ndarray) -> np.ndarray:
    """Frame times: finite, strictly increasing."""
    t = _finite(path, topic, "t", np.asarray(t, float))
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        what = "time goes backwards" if d[i - 1] < 0 else "time repeats"
        raise LogError(f"{_where(path, topic, i)}: {what} (t={t[i]!r} after {t[i - 1]!r})")
    return t


def joint_states(path: Path, topic: str, pay: Payloads) -> tuple[np.ndarray, dict[str, ArmJoints]]:
    """twin_msgs/msg/JointStates -> (t, {arm: ArmJoints})."""
    spec = _first(path, topic, pay, cdr.parse_joint_states, "twin_msgs/msg/JointStates")
    if not spec:
        raise LogError(f"{_where(path, topic, 0)}: field 'arms' must be a non-empty object")
    for arm, robot, nq in spec:
        try:
            want = robot_models.load(robot).nq
        except Exception as exc:  # RobotError, or a model that fails to load
            raise LogError(
                f"{_where(path, topic, 0)}: arm {arm!r}: unknown robot {robot!r} ({exc})"
            ) from exc
        if nq != want:
            raise LogError(
                f"{_where(path, topic, 0)}: arm {arm!r}: {nq} joint values, "
                f"robot {robot} has {want}"
            )
    rec = _rows(path, topic, pay, cdr.joint_states(spec), "arms, robots and joint counts")
    t = _times(path, topic, rec["t"])
    arms = {}
    for i, (arm, robot, _) in enumerate(spec):
        q = _finite(path, topic, f"{arm} position", rec[f"{i}.q"].reshape(len(rec), -1))
        jaw = _finite(path, topic, f"{arm} jaw", rec[f"{i}.jaw"])
        arms[arm] = ArmJoints(robot, np.array(q), np.array(jaw))
    return t, arms


def kinematics(path: Path, topic: str, pay: Payloads) -> tuple[np.ndarray, np.ndarray]:
    """twin_msgs/msg/Kinematics -> (t, [N, 19])."""
    lay = cdr.KINEMATICS
    rec = _rows(path, topic, pay, lay, "layout")
    t = _times(path, topic, rec["t"])
    cols = [rec[k].reshape(len(rec), -1) for k in lay.dtype.names[1:]]
    return t, _finite(path, topic, "kinematics", np.concatenate(cols, axis=1))


def stamp_times(sec: np.ndarray, nsec: np.ndarray, epoch_ns: int) -> np.ndarray:
    """Seconds after the epoch of {sec, nanosec} stamps (as the JSON reader computes them)."""
    ns = sec.astype(np.int64) * 1_000_000_000 + nsec.astype(np.int64) - epoch_ns
    return ns.astype(float) * 1e-9


def tool_poses(
    path: Path, topic: str, pay: Payloads, epoch_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """foxglove_msgs/msg/PoseInFrame -> (t, [N, 4, 4])."""
    frame = _first(path, topic, pay, cdr.parse_pose_in_frame, "foxglove_msgs/msg/PoseInFrame")
    rec = _rows(path, topic, pay, cdr.pose_in_frame(frame), "frame_id")
    t = _times(path, topic, stamp_times(rec["sec"], rec["nsec"], epoch_ns))
    T = np.zeros((len(rec), 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, 3] = _finite(path, topic, "position", rec["p"])
    if len(rec):
        T[:, :3, :3] = quat_matrix(_finite(path, topic, "orientation", rec["q"]))
    return t, T


def message_dict(schema: str, data: bytes) -> dict[str, Any]:
    """One CDR message of the twin's binary schemas in its JSON form (the same fields and
    values as the topic's JSON message): for tools and tests that look at raw messages."""
    c = cdr.Cursor(data)
    if schema == "twin_msgs/msg/JointStates":
        t, arms = c.f8()[0], {}
        for _ in range(c.count()):
            arm, robot = c.string(), c.string()
            q = list(c.f8(c.count(4096)))
            arms[arm] = {"robot": robot, "position": q, "jaw": c.f8()[0]}
        return {"t": t, "arms": arms}
    if schema == "twin_msgs/msg/Kinematics":
        v = c.f8(20)
        keys = ("position", "rotation", "velocity", "angular_velocity")
        cuts = (1, 4, 13, 16, 19)
        out: dict[str, Any] = {"t": v[0]}
        out |= {k: list(v[a:b]) for k, a, b in zip(keys, cuts, cuts[1:], strict=False)}
        return out | {"grasper": v[19]}
    if schema == "foxglove_msgs/msg/PoseInFrame":
        ts = {"sec": c._take("i", 4)[0], "nsec": c.u32()}
        frame, v = c.string(), c.f8(7)
        pose = {"position": dict(zip("xyz", v[:3], strict=True))}
        pose["orientation"] = dict(zip("xyzw", v[3:], strict=True))
        return {"timestamp": ts, "frame_id": frame, "pose": pose}
    if schema == "foxglove_msgs/msg/FrameTransforms":
        out_tf = []
        for _ in range(c.count(4096)):
            ts = {"sec": c._take("i", 4)[0], "nsec": c.u32()}
            parent, child, v = c.string(), c.string(), c.f8(7)
            out_tf.append(
                {
                    "timestamp": ts,
                    "parent_frame_id": parent,
                    "child_frame_id": child,
                    "translation": dict(zip("xyz", v[:3], strict=True)),
                    "rotation": dict(zip("xyzw", v[3:], strict=True)),
                }
            )
        return {"transforms": out_tf}
    if schema == "std_msgs/msg/String":
        return {"data": c.string()}
    raise cdr.CdrError(f"no JSON form for {schema!r}")
