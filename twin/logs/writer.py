"""The MCAP log writer: `LogWriter` (streaming, one call per message; `write_trajectory` in
twin/logs/trajectory.py builds on it).

One MCAP file per demonstration, JSON messages (orjson) with a versioned JSON Schema per topic
(twin/logs/schemas.py, docs/logs.md). Payloads keep times as float seconds (`t`), so
`Trajectory -> MCAP -> Trajectory` reproduces t, q and jaw bit for bit; the MCAP log time
(`epoch_ns + round(t * 1e9)`, see twin/logs/topics.py) orders messages and places them in
absolute time for Foxglove. Output is deterministic: no wall-clock time, fixed header strings.

Crash policy ("lose nothing already written"): `LogWriter` writes to `<path>.partial` and
renames it to `<path>` only on a clean `close()`, so a file under the final name is always
complete. Chunks (`chunk_size`, 256 KiB uncompressed: about 1,000 two-arm joint-state messages)
go to the OS as soon as they are full, and `flush()` forces one out, so a hard crash loses only
the chunk in progress. An exception inside `with LogWriter(...)` finishes the file properly but
leaves it under `<path>.partial`.

Foxglove: every tool pose goes out twice, as `foxglove.PoseInFrame` on /robot/<arm>/tool_pose
and as `foxglove.FrameTransforms` on /tf (world -> <arm>_base -> <arm>_tool), so the 3D panel
shows the arms' frames; `write_trajectory` computes them at `pose_hz` from the joints.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import orjson

import robots as robot_models
from twin.logs import schemas as S
from twin.logs.mcap_file import McapFile
from twin.logs.topics import (
    ALARM,
    CHUNK_SIZE,
    COMPRESSION,
    CONTEXT,
    ERROR,
    FAULTS,
    FORMAT_VERSION,
    GESTURE,
    JOINT_STATES,
    LABELS,
    LEVELS,
    LIBRARY,
    LOG,
    META_NAME,
    SETPOINTS,
    SIM_EPOCH_NS,
    TF,
    LogError,
    kinematics_topic,
    measured_pose_topic,
    schema_for_topic,
    stamp,
    tool_pose_topic,
)
from twin.logs.topics import where as _where
from twin.types import N_KIN

POSE_HZ = 100.0  # rate of the tool poses and /tf that write_trajectory adds (a display rate)
_COMPRESSIONS = {"none": "", "lz4": "lz4", "zstd": "zstd"}  # flag -> MCAP chunk compression


@functools.cache
def _raw_topic(topic: str) -> tuple[str | None, bool]:
    """(schema, strictly increasing time?) of a topic `raw` copies (frame topics: strict)."""
    return schema_for_topic(topic), topic.startswith("/robot/")


def _generator() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"surgical-twin {version('surgical-twin')}"
    except PackageNotFoundError:
        return "surgical-twin"


def quat(R: Any) -> tuple[float, float, float, float]:
    """Rotation matrix (3x3, or its 9 values row-major) -> unit quaternion (x, y, z, w); the
    branch on the largest of (w, x, y, z) keeps the square root away from zero."""
    m = np.asarray(R, dtype=float).reshape(9).tolist() if not isinstance(R, list) else R
    return _quat(*m)


def _quat(m00, m01, m02, m10, m11, m12, m20, m21, m22) -> tuple[float, float, float, float]:
    tr = m00 + m11 + m22
    big = max(tr, m00, m11, m22)  # the first of equals, as argmax
    if big == tr:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = (m21 - m12, m02 - m20, m10 - m01, 0.25 * s * s)
    elif big == m00:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = (0.25 * s * s, m01 + m10, m02 + m20, m21 - m12)
    elif big == m11:
        s = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        q = (m01 + m10, 0.25 * s * s, m12 + m21, m02 - m20)
    else:
        s = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        q = (m02 + m20, m12 + m21, 0.25 * s * s, m10 - m01)
    return q[0] / s, q[1] / s, q[2] / s, q[3] / s


_IDENTITY = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def _bases(bases: Any) -> dict[str, dict[str, Any]]:
    """meta["bases"] ({arm: 4x4 world pose of its base}, as the simulator records) as poses;
    arms without a valid one sit at the world origin."""
    out = {}
    for arm, T in (bases or {}).items() if isinstance(bases, Mapping) else ():
        try:
            T = np.asarray(T, dtype=float)
        except (TypeError, ValueError):
            continue
        if T.shape == (4, 4) and np.isfinite(T).all():
            x, y, z, w = quat(T[:3, :3])
            p = T[:3, 3].tolist()
            out[str(arm)] = {
                "position": {"x": p[0], "y": p[1], "z": p[2]},
                "orientation": {"x": x, "y": y, "z": z, "w": w},
            }
    return out


def _transform(ts: dict, parent: str, child: str, pose: Mapping[str, Any]) -> dict[str, Any]:
    """One foxglove.FrameTransform (parent -> child) from a pose {position, orientation}."""
    return {
        "timestamp": ts,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": pose["position"],
        "rotation": pose["orientation"],
    }


class LogWriter:
    """Streaming MCAP writer for the twin's topics (see the module docstring for crash policy).

    `meta` (JSON-able) is stored losslessly in the `twin.meta` metadata record; `labels` names
    the per-frame label arrays the log carries (for exact round trips; inferred from the topics
    when None); `info` adds string keys to the metadata record for humans and Foxglove.
    Times `t` are seconds >= 0; per topic they may not go backwards (frame topics: strictly
    increasing).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        meta: Mapping[str, Any] | None = None,
        *,
        labels: Iterable[str] | None = None,
        info: Mapping[str, str] | None = None,
        compression: str = COMPRESSION,
        chunk_size: int = CHUNK_SIZE,
        epoch_ns: int | None = None,
    ) -> None:
        if compression not in _COMPRESSIONS:
            raise LogError(f"{path}: unknown compression {compression!r} (none, lz4, zstd)")
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        meta = dict(meta or {})
        try:
            meta_json = orjson.dumps(meta, option=orjson.OPT_SERIALIZE_NUMPY).decode()
        except TypeError as exc:
            raise LogError(f"{self.path}: meta is not JSON-able: {exc}") from exc
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._count: dict[str, int] = {}
        self._last_t: dict[str, float] = {}
        self._nq: dict[str, int] = {}
        self._closed = False
        self._bases = _bases(meta.get("bases"))
        self.epoch_ns = int(meta.get("epoch_ns", SIM_EPOCH_NS) if epoch_ns is None else epoch_ns)
        record = {
            "format": "surgical-twin log",
            "format_version": str(FORMAT_VERSION),
            "generator": _generator(),
        }
        for key in ("robot", "task", "subject", "trial", "rate_hz", "seed"):
            record[key] = "" if meta.get(key) is None else str(meta[key])
        record.update({k: str(v) for k, v in (info or {}).items() if str(v)})
        if labels is not None:
            bad = sorted(set(labels) - set(LABELS))
            if bad:
                raise LogError(f"{self.path}: unknown labels {bad} (known: {list(LABELS)})")
            record["labels"] = ",".join(x for x in LABELS if x in set(labels))
        record["epoch_ns"] = str(self.epoch_ns)
        record["meta_json"] = meta_json
        self._w = McapFile(  # after every check: a refused writer leaves no file or thread
            self.partial_path,
            library=LIBRARY,
            chunk_size=chunk_size,
            compression=_COMPRESSIONS[compression],
        )
        self._w.metadata(META_NAME, record)

    # -- plumbing

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._w.schema(schema, S.ENCODING, S.schema_bytes(schema))
                self._schemas[schema] = sid
            cid = self._w.channel(topic, S.MESSAGE_ENCODING, sid)
            self._channels[topic] = cid
            self._count[topic] = 0
        return cid

    def _emit(self, topic: str, schema: str, t: float, data: bytes, strict: bool) -> None:
        cid = self._channels.get(topic)
        if cid is None or self._closed:
            if self._closed:
                raise LogError(f"{self.path}: {topic}: write after close")
            cid = self._channel(topic, schema)
        i = self._count[topic]
        if not 0.0 <= t < math.inf:  # NaN fails too
            raise LogError(f"{_where(self.path, topic, i)}: time {t} must be finite and >= 0")
        last = self._last_t.get(topic, -1.0)
        if t <= last and (strict or t < last):
            raise LogError(
                f"{_where(self.path, topic, i)}: time goes backwards ({t!r} after {last!r})"
                if t < last
                else f"{_where(self.path, topic, i)}: time repeats ({t!r})"
            )
        if (strict or topic == CONTEXT) and b"null" in data:  # numeric payloads only
            self._check_null(topic, i, data)
        self._w.message(cid, self.epoch_ns + round(t * 1e9), data, i)
        self._last_t[topic] = t
        self._count[topic] = i + 1

    def _check_null(self, topic: str, i: int, data: bytes) -> None:
        """orjson writes NaN/inf as null: refuse them in numeric fields (cheap pre-check)."""
        msg = orjson.loads(data)

        def walk(x: Any, key: str) -> None:
            if x is None:
                raise LogError(f"{_where(self.path, topic, i)}: non-finite value in {key!r}")
            if isinstance(x, dict):
                for k, v in x.items():
                    walk(v, k)
            elif isinstance(x, list):
                for v in x:
                    walk(v, key)

        walk(msg, "")

    def _joint_count(self, topic: str, arm: str, robot: str, n: int) -> None:
        nq = self._nq.get(robot)
        if nq is None:
            try:
                nq = self._nq[robot] = robot_models.load(robot).nq
            except Exception as exc:  # RobotError or a model that does not load
                raise LogError(
                    f"{_where(self.path, topic, self._count.get(topic, 0))}: arm {arm!r}: "
                    f"unknown robot {robot!r} ({exc})"
                ) from exc
        if n != nq:
            raise LogError(
                f"{_where(self.path, topic, self._count.get(topic, 0))}: arm {arm!r}: "
                f"{n} joint values, robot {robot} has {nq}"
            )

    # -- topics

    def joint_states(
        self,
        t: float,
        q_by_arm: Mapping[str, Any],
        jaw_by_arm: Mapping[str, float],
        robots: Mapping[str, str],
    ) -> None:
        """One /robot/joint_states sample: per arm its robot name, joints and jaw."""
        arms = {}
        for arm, q in q_by_arm.items():
            q = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
            robot = robots[arm]
            self._joint_count(JOINT_STATES, arm, robot, len(q))
            arms[arm] = {"robot": robot, "position": q, "jaw": float(jaw_by_arm[arm])}
        t = float(t)
        self._emit(JOINT_STATES, "twin.JointStates", t, orjson.dumps({"t": t, "arms": arms}), True)

    def kinematics(self, t: float, arm: str, vec19: Any) -> None:
        """One /robot/<arm>/kinematics sample: the 19 JIGSAWS variables (twin.types layout)."""
        v = np.asarray(vec19, dtype=float).tolist()
        topic = kinematics_topic(arm)
        if len(v) != N_KIN:
            raise LogError(
                f"{_where(self.path, topic, self._count.get(topic, 0))}: "
                f"{len(v)} kinematic values, expected {N_KIN}"
            )
        t = float(t)
        msg = {
            "t": t,
            "position": v[0:3],
            "rotation": v[3:12],
            "velocity": v[12:15],
            "angular_velocity": v[15:18],
            "grasper": v[18],
        }
        self._emit(topic, "twin.Kinematics", t, orjson.dumps(msg), True)

    def tool_pose(self, t: float, arm: str, T: Any) -> None:
        """One /robot/<arm>/tool_pose (foxglove.PoseInFrame in frame '<arm>_base') and the
        matching /tf (foxglove.FrameTransforms: world -> <arm>_base -> <arm>_tool)."""
        T = np.asarray(T, dtype=float)
        self._tool_pose(float(t), arm, T[:3, 3].tolist(), T[:3, :3].reshape(9).tolist())

    def _tool_pose(self, t: float, arm: str, p: list[float], rot: list[float]) -> None:
        """tool_pose from the position (3) and the row-major rotation (9) as Python floats."""
        x, y, z, w = _quat(*rot)
        ts = stamp(t, self.epoch_ns) if math.isfinite(t) else {}  # _emit refuses such a t
        pose = {
            "position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": x, "y": y, "z": z, "w": w},
        }
        msg = {"timestamp": ts, "frame_id": f"{arm}_base", "pose": pose}
        self._emit(tool_pose_topic(arm), "foxglove.PoseInFrame", t, orjson.dumps(msg), True)
        tf = {
            "transforms": [
                _transform(ts, "world", f"{arm}_base", self._bases.get(arm, _IDENTITY)),
                _transform(ts, f"{arm}_base", f"{arm}_tool", pose),
            ]
        }
        self._emit(TF, "foxglove.FrameTransforms", t, orjson.dumps(tf), False)

    def measured_pose(self, t: float, arm: str, T: Any) -> None:
        """One /robot/<arm>/measured_pose: the robot's own tool pose (foxglove.PoseInFrame in
        frame '<arm>_robot_base', its base frame; the twin's base differs by a fitted
        transform, so no /tf is written for it). Real recordings only, at joint sample times."""
        T = np.asarray(T, dtype=float)
        x, y, z, w = quat(T[:3, :3])
        p = T[:3, 3].tolist()
        t = float(t)
        pose = {
            "position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": x, "y": y, "z": z, "w": w},
        }
        msg = {"timestamp": stamp(t, self.epoch_ns), "frame_id": f"{arm}_robot_base", "pose": pose}
        self._emit(measured_pose_topic(arm), "foxglove.PoseInFrame", t, orjson.dumps(msg), True)

    def setpoint_joint_states(
        self, t: float, q_by_arm: Mapping[str, Any], robots: Mapping[str, str]
    ) -> None:
        """One /robot/setpoint_joint_states sample (twin.JointStates, jaw 0.0: not a setpoint):
        the robot's own joint setpoints, at joint sample times, arms with a setpoint only."""
        arms = {}
        for arm, q in q_by_arm.items():
            q = np.asarray(q, dtype=float).tolist()
            self._joint_count(SETPOINTS, arm, robots[arm], len(q))
            arms[arm] = {"robot": robots[arm], "position": q, "jaw": 0.0}
        t = float(t)
        self._emit(SETPOINTS, "twin.JointStates", t, orjson.dumps({"t": t, "arms": arms}), True)

    def kinematics_pose(self, t: float, arm: str, vec19: Any) -> None:
        """The tool pose (and /tf) held by one kinematics sample: position and row-major
        rotation of the 19 variables (for sources with no joints, e.g. JIGSAWS)."""
        v = vec19.tolist() if isinstance(vec19, np.ndarray) else [float(x) for x in vec19]
        self._tool_pose(float(t), arm, v[0:3], v[3:12])

    def raw(self, topic: str, t: float, data: bytes) -> None:
        """A message of one of the twin's topics already encoded (e.g. copied verbatim from
        another log, see `iter_payloads`): written as it is at time t, with the topic's time
        checks. The payload is not decoded: it must come from a log that `read_log` checked."""
        schema, strict = _raw_topic(topic)
        if schema is None:
            raise LogError(f"{self.path}: {topic}: not a topic of the twin's logs")
        self._emit(topic, schema, float(t), data, strict)

    def raw_block(self, topic: str, ts: Sequence[float], datas: Sequence[bytes]) -> None:
        """`raw` for a run of messages of one topic in time order, checked and framed in
        a few numpy calls (`McapFile.messages`); the same bytes as `raw` message by message."""
        schema, strict = _raw_topic(topic)
        t = np.asarray(ts, dtype=float)
        if len(t):
            step = np.diff(t, prepend=self._last_t.get(topic, -1.0))
            ok = bool(((t >= 0.0) & (t < math.inf) & ((step > 0) if strict else (step >= 0))).all())
        if (
            type(self)._emit is not LogWriter._emit  # a writer that sends messages elsewhere
            or schema is None
            or not len(t)
            or not ok
            or (strict and any(b"null" in d for d in datas))  # a NaN, or a string with null
        ):  # one by one, with raw()'s checks and errors
            for ti, data in zip(t.tolist(), datas, strict=True):
                self.raw(topic, ti, data)
            return
        cid = self._channels.get(topic)
        if cid is None or self._closed:
            self._emit(topic, schema, float(t[0]), datas[0], strict)  # opens the channel
            t, datas = t[1:], datas[1:]
            cid = self._channels[topic]
        i = self._count[topic]
        ns = np.rint(t * 1e9).astype(np.int64) + self.epoch_ns  # = round(t * 1e9), as _emit
        self._w.messages(cid, ns, list(datas), i)
        if len(datas):
            self._last_t[topic] = float(t[-1])
            self._count[topic] = i + len(datas)

    def gesture(self, t: float, gesture: str, source: str = "truth") -> None:
        """The gesture from time t on ('' = unlabelled); written on change."""
        t = float(t)
        msg = {"t": t, "gesture": str(gesture), "source": str(source)}
        self._emit(GESTURE, "twin.Gesture", t, orjson.dumps(msg), False)

    def error(self, t: float, erroneous: bool, onset: float | None = None) -> None:
        """The error label from time t on, with the error's onset time (None/NaN: none)."""
        t = float(t)
        on = None if onset is None or math.isnan(onset) else float(onset)
        msg = {"t": t, "erroneous": bool(erroneous), "onset": on}
        self._emit(ERROR, "twin.ErrorLabel", t, orjson.dumps(msg), False)

    def fault(
        self, t: float, scenario_id: str, target: str, value: Any, active: bool, arm: str = ""
    ) -> None:
        """An injected fault turning on (active) or off at time t."""
        t = float(t)
        msg = {
            "t": t,
            "scenario_id": str(scenario_id),
            "target": str(target),
            "value": value,
            "active": bool(active),
            "arm": str(arm),
        }
        self._emit(FAULTS, "twin.Fault", t, self._dumps(FAULTS, msg), False)

    def context(
        self,
        t: float,
        gesture: str,
        posterior: Mapping[str, float],
        p_unsafe: float | None = None,
    ) -> None:
        """The estimated gesture, its posterior {gesture: probability} and, when given, the
        detector's p_unsafe (plotted by viz/foxglove_layout.json)."""
        t = float(t)
        msg: dict[str, Any] = {
            "t": t,
            "gesture": str(gesture),
            "posterior": {str(k): float(v) for k, v in posterior.items()},
        }
        if p_unsafe is not None:
            msg["p_unsafe"] = float(p_unsafe)
        self._emit(CONTEXT, "twin.Context", t, orjson.dumps(msg), False)

    def alarm(self, t: float, alarm: Mapping[str, Any] | Any) -> None:
        """A monitor alarm event: a dict or dataclass (start, gesture, source, reason, score...)."""
        t = float(t)
        body = orjson.loads(self._dumps(ALARM, alarm))
        if not isinstance(body, dict):
            raise LogError(
                f"{_where(self.path, ALARM, self._count.get(ALARM, 0))}: "
                f"alarm must be a dict, got {type(alarm).__name__}"
            )
        self._emit(ALARM, "twin.Alarm", t, self._dumps(ALARM, {"t": t, **body}), False)

    def log(self, t: float, level: int | str, text: str, name: str = "twin") -> None:
        """A foxglove.Log text message; level 0..5 or 'debug'/'info'/'warning'/'error'/'fatal'."""
        lv = LEVELS.get(level.lower()) if isinstance(level, str) else int(level)
        if lv not in range(6):
            raise LogError(
                f"{_where(self.path, LOG, self._count.get(LOG, 0))}: unknown log level {level!r}"
            )
        t = float(t)
        msg = {
            "timestamp": stamp(t, self.epoch_ns),
            "level": lv,
            "message": str(text),
            "name": name,
            "file": "",
            "line": 0,
        }
        self._emit(LOG, "foxglove.Log", t, orjson.dumps(msg), False)

    def _dumps(self, topic: str, obj: Any) -> bytes:
        try:
            return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
        except TypeError as exc:
            raise LogError(
                f"{_where(self.path, topic, self._count.get(topic, 0))}: not JSON-able: {exc}"
            ) from exc

    # -- lifetime

    def flush(self) -> None:
        """Write the chunk in progress now (a hard crash then loses nothing written so far)."""
        self._w.flush()

    def close(self) -> None:
        """Finish the file and move it to its final name."""
        if self._closed:
            return
        self._finish()
        os.replace(self.partial_path, self.path)

    def _finish(self) -> None:
        self._closed = True
        self._w.finish()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        elif not self._closed:
            self._finish()  # a valid file, but left as .partial: it is not a complete log
