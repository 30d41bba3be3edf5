"""Low-level ROS-bag access for the importer (twin/ros/bag.py): open, decode, pair, name joints.

Bags are opened with rosbags' AnyReader (ROS 1 .bag, ROS 2 .db3 / .mcap); every failure of
the reader or the decoder becomes one `BagError` naming the bag, the topic and the message.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

import robots
from robots.errors import InputError
from twin.ros import messages as M
from twin.ros.bag_check import check_ros1_lengths, check_ros2


class BagError(InputError):
    """A bag the importer cannot use; the message names the bag and the topic."""


# ---------------------------------------------------------------- opening and decoding


def bag_format(path: Path) -> str:
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap" or (path.is_dir() and any(path.glob("*.mcap"))):
        return "ros2-mcap"
    return "ros2-sqlite3"


class Bag:
    """An open bag: its topics and checked, decoded messages per topic."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.format = bag_format(path)
        ros = 1 if self.format == "ros1" else 2
        self._store = M.typestore(ros)
        try:
            if self.format == "ros1" and path.is_file():
                check_ros1_lengths(path)  # rosbags trusts them (a GB allocation on damage)
            elif self.format != "ros1" and path.exists():
                check_ros2(path)  # the same for MCAP and sqlite3 storage files
            self.reader = AnyReader([path], default_typestore=self._store)
            self.reader.open()
        except FileNotFoundError as exc:
            raise BagError(f"{path}: no such bag") from exc
        except Exception as exc:  # rosbags raises several types for damaged files
            hint = "; a ROS 1 bag cut short can be repaired with `rosbag reindex`"
            raise BagError(
                f"{path}: not a readable ROS bag, truncated or damaged ({_why(exc)})"
                + (hint if ros == 1 else "")
            ) from exc
        conns = self.reader.connections
        if not all(isinstance(c.topic, str) and isinstance(c.msgtype, str) for c in conns):
            # e.g. a ROS 2 metadata.yaml whose topic name is a number or a list (fuzzing)
            self.reader.close()
            raise BagError(f"{path}: damaged bag (a topic name or type that is not text)")
        self.types = {c.topic: c.msgtype for c in conns}
        self._raven = ""  # the raven_state variant found in a bag without definitions

    def close(self) -> None:
        self.reader.close()

    def messages(self, topic: str, expected: tuple[str, ...]) -> list[tuple[int, Any]]:
        """(stamp ns, message) of one topic in bag order; stamp = header stamp, else log time."""
        msgtype = self.types[topic]
        if expected and msgtype not in expected:
            raise BagError(
                f"{self.path}: topic {topic} has type {msgtype}, expected {' or '.join(expected)}"
            )
        conns = [c for c in self.reader.connections if c.topic == topic]
        out = []
        try:
            for i, (conn, log_ns, raw) in enumerate(self.reader.messages(connections=conns)):
                msg = self._decode(topic, msgtype, raw, i, bool(conn.msgdef.data))
                out.append((_stamp(msg) or log_ns, msg))
        except BagError:
            raise
        except Exception as exc:  # truncated chunk, bad compression, ...
            raise BagError(
                f"{self.path}: topic {topic}: cannot read message {len(out)} ({_why(exc)})"
            ) from exc
        return out

    def _decode(self, topic: str, msgtype: str, raw: bytes, i: int, defined: bool) -> Any:
        if msgtype == M.RAVEN_TYPE and not defined:  # variants share one name: check the size
            return self._raven_variant(topic, raw, i)
        try:
            return self.reader.deserialize(raw, msgtype)
        except Exception as exc:
            known = msgtype in self.reader.typestore.fielddefs
            why = "cannot decode" if known else f"unknown message type {msgtype}"
            raise BagError(f"{self.path}: topic {topic} message {i}: {why} ({_why(exc)})") from exc

    def _raven_variant(self, topic: str, raw: bytes, i: int) -> Any:
        """Bags without definitions: the raven_state variant whose layout fits the bytes.

        The shipped layouts all differ in size (tests/test_raven_state.py), so one that only
        appends fields to another is not taken for it; the size is compared exactly (rosbags'
        decoder alone tolerates 3 bytes of trailing padding)."""
        order = [v for v in (self._raven, *M.RAVEN_VARIANTS) if v]
        for variant in order:
            store = M.typestore(2, variant)
            try:
                msg = store.deserialize_cdr(raw, M.RAVEN_TYPE)
                if len(store.serialize_cdr(msg, M.RAVEN_TYPE)) == len(raw):
                    self._raven = variant
                    return msg
            except Exception:  # not this variant
                continue
        raise BagError(
            f"{self.path}: topic {topic} message {i}: matches none of the raven_state "
            f"variants ({', '.join(M.RAVEN_VARIANTS)})"
        )


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0][:200]


def _stamp(msg: Any) -> int:
    header = getattr(msg, "header", None) or getattr(msg, "hdr", None)
    if header is None:
        return 0
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def pose_matrix(msg: Any) -> np.ndarray:
    """4x4 of a PoseStamped (dVRK >= 2.2) or TransformStamped (before)."""
    if hasattr(msg, "pose"):
        p, q = msg.pose.position, msg.pose.orientation
    else:
        p, q = msg.transform.translation, msg.transform.rotation
    T = np.eye(4)
    T[:3, :3] = quat_matrix(q.x, q.y, q.z, q.w)
    T[:3, 3] = (p.x, p.y, p.z)
    return T


def quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised first)."""
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# ---------------------------------------------------------------- pairing


def pair_nearest(ref: np.ndarray, t: np.ndarray, max_gap: float) -> np.ndarray:
    """For each reference time the index of the nearest `t` (sorted) within max_gap, else -1."""
    if len(t) == 0:
        return np.full(len(ref), -1)
    hi = np.clip(np.searchsorted(t, ref), 1, len(t) - 1) if len(t) > 1 else np.zeros(len(ref))
    hi = hi.astype(int)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(t[lo] - ref) <= np.abs(t[hi] - ref), lo, hi)
    return np.where(np.abs(t[pick] - ref) <= max_gap, pick, -1)


def take(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """values[idx] with NaN rows where idx == -1."""
    out = values[np.maximum(idx, 0)].astype(float)
    out[idx < 0] = np.nan
    return out


def increasing(stamps: np.ndarray) -> np.ndarray:
    """Indices of a strictly increasing subsequence (sorted, repeated stamps dropped)."""
    order = np.argsort(stamps, kind="stable")
    keep = np.concatenate(([True], np.diff(stamps[order]) > 0))
    return order[keep]


# ---------------------------------------------------------------- joint names


def joint_columns(names: list[str], robot: robots.Robot, where: str) -> list[int]:
    """Column of each robot joint in a JointState's names (exact, prefixed or `_joint`)."""
    cols = []
    for joint in robot.joint_names:
        hits = [
            i
            for i, n in enumerate(names)
            if n in (joint, f"{joint}_joint") or n.endswith((f"_{joint}", f"/{joint}"))
        ]
        if not hits:
            raise BagError(
                f"{where}: joint names {names} do not match robot {robot.name} "
                f"({', '.join(robot.joint_names)})"
            )
        cols.append(hits[0])
    return cols


def joint_rows(msgs: list[tuple[int, Any]], robot: robots.Robot, where: str) -> np.ndarray:
    """[N, nq] positions of JointState messages in the robot's joint order."""
    names = list(msgs[0][1].name)
    cols = joint_columns(names, robot, where) if names else list(range(robot.nq))
    rows = np.full((len(msgs), robot.nq), np.nan)
    for i, (_s, m) in enumerate(msgs):
        pos = np.asarray(m.position, dtype=float)
        if list(m.name) != names or len(pos) <= max(cols):
            raise BagError(
                f"{where} message {i}: {len(pos)} positions named {list(m.name)}, "
                f"expected the {len(names) or robot.nq} of message 0"
            )
        rows[i] = pos[cols]
    return rows


def check_finite(values: np.ndarray, where: str) -> None:
    bad = np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))
    if bad.size:
        raise BagError(f"{where} message {bad[0]}: non-finite value")
