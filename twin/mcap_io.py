"""MCAP logs of the twin: a streaming writer, a checking reader and `twin info` text.

One MCAP file per demonstration, JSON messages (orjson) with a versioned JSON Schema per topic
(see twin/mcap_schemas.py and docs/logs.md). Payloads keep times as float seconds (`t`), so
`Trajectory -> MCAP -> Trajectory` reproduces t, q and jaw bit for bit; the MCAP log time
(ns, `round(t * 1e9)`) only orders messages. Output is deterministic: no wall-clock time, fixed
header strings, no randomness.

Crash policy ("lose nothing already written"): `LogWriter` writes to `<path>.partial` and
renames it to `<path>` only on a clean `close()`, so a file under the final name is always
complete. Chunks (`chunk_size`, 256 KiB uncompressed: about 1,000 two-arm joint-state messages)
go to the OS as soon as they are full, and `flush()` forces one out, so a hard crash loses only
the chunk in progress. An exception inside `with LogWriter(...)` finishes the file properly but
leaves it under `<path>.partial`.

Truncation policy: a truncated file (no closing MCAP magic, e.g. the `.partial` of a crashed
writer) is read up to its last complete chunk/record with a `LogWarning` naming the file and the
last complete message (`Log.truncated` is True). A complete file that fails to parse (bad
record, CRC mismatch) is refused with `LogError`.

Bad logs raise `LogError` naming the file, the topic and the message index (0-based, per
topic): not an MCAP file, no frames (neither `/robot/joint_states` nor kinematics), a joint
count that does not match the robot named in the message, non-finite values, time going
backwards, an unknown schema version, malformed messages.
"""

from __future__ import annotations

import gc
import io
import math
import os
import struct
import warnings
import zlib
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.writer import CompressionType, Writer

from robots.errors import InputError
from twin import mcap_schemas as S
from twin.types import N_KIN, ArmJoints, Kinematics, Trajectory

JOINT_STATES = "/robot/joint_states"
GESTURE = "/labels/gesture"
ERROR = "/labels/error"
FAULTS = "/faults"
CONTEXT = "/monitor/context"
ALARM = "/monitor/alarm"
LOG = "/monitor/log"
META_NAME = "twin.meta"
FORMAT_VERSION = 1
LIBRARY = "surgical-twin mcap_io/1"  # fixed: the same input gives the same bytes
CHUNK_SIZE = 256 * 1024
COMPRESSION = "zstd"  # see benchmarks/bench_mcap.py for none/lz4/zstd numbers
LABELS = ("gesture", "erroneous", "error_onset", "fault")
_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSIONS = {
    "none": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}
_LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}


class LogError(InputError):
    """A log that cannot be written or read; the message names file, topic and message index."""


class LogWarning(UserWarning):
    """Something a reader should know about a log it still reads (e.g. a truncated file)."""


def kinematics_topic(arm: str) -> str:
    return f"/robot/{arm}/kinematics"


def tool_pose_topic(arm: str) -> str:
    return f"/robot/{arm}/tool_pose"


def schema_for_topic(topic: str) -> str | None:
    """The schema name a known topic must carry (None for topics this module does not read)."""
    fixed = {
        JOINT_STATES: "twin.JointStates",
        GESTURE: "twin.Gesture",
        ERROR: "twin.ErrorLabel",
        FAULTS: "twin.Fault",
        CONTEXT: "twin.Context",
        ALARM: "twin.Alarm",
        LOG: "foxglove.Log",
    }
    if topic in fixed:
        return fixed[topic]
    parts = topic.split("/")
    if len(parts) == 4 and parts[1] == "robot" and parts[2]:
        return {"kinematics": "twin.Kinematics", "tool_pose": "foxglove.PoseInFrame"}.get(parts[3])
    return None


def _where(path: Path | str, topic: str, index: int) -> str:
    return f"{path}: {topic} message {index}"


def _generator() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"surgical-twin {version('surgical-twin')}"
    except PackageNotFoundError:
        return "surgical-twin"


@contextmanager
def _gc_paused() -> Iterator[None]:
    """Pause the cyclic GC: building ~10^5 small dicts/lists otherwise triggers collections
    that traverse the growing heap again and again (5-10x slower reading). Nothing made here
    forms cycles, so reference counting frees it all."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _stamp(t: float) -> dict[str, int]:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


# ---------------------------------------------------------------- geometry helpers


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (x, y, z, w); the branch on the largest of
    (w, x, y, z) keeps the square root away from zero."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    big = int(np.argmax([m00 + m11 + m22, m00, m11, m22]))
    if big == 0:
        s = 2.0 * math.sqrt(max(1.0 + m00 + m11 + m22, 0.0))
        q = (R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1], 0.25 * s * s)
    elif big == 1:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = (0.25 * s * s, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[2, 1] - R[1, 2])
    elif big == 2:
        s = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 0.0))
        q = (R[0, 1] + R[1, 0], 0.25 * s * s, R[1, 2] + R[2, 1], R[0, 2] - R[2, 0])
    else:
        s = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 0.0))
        q = (R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 0.25 * s * s, R[1, 0] - R[0, 1])
    x, y, z, w = (float(v) / s for v in q)
    return x, y, z, w


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """[N, 4] quaternions (x, y, z, w) -> [N, 3, 3] rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )


# ---------------------------------------------------------------- writer


class _RawFile:
    """Unbuffered file for mcap's Writer: every chunk reaches the OS when it is written."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb", buffering=0)  # noqa: SIM115 (closed in close())

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            view = view[self._f.write(view) :]
        return len(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._f.close()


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
        self._file = _RawFile(self.partial_path)
        self._w = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSIONS[compression])
        self._w.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._count: dict[str, int] = {}
        self._last_t: dict[str, float] = {}
        self._nq: dict[str, int] = {}
        self._closed = False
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
        record["meta_json"] = meta_json
        self._w.add_metadata(META_NAME, record)

    # -- plumbing

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._w.register_schema(schema, S.ENCODING, S.schema_bytes(schema))
                self._schemas[schema] = sid
            cid = self._w.register_channel(topic, S.MESSAGE_ENCODING, sid)
            self._channels[topic] = cid
            self._count[topic] = 0
        return cid

    def _emit(self, topic: str, schema: str, t: float, data: bytes, strict: bool) -> None:
        if self._closed:
            raise LogError(f"{self.path}: {topic}: write after close")
        cid = self._channel(topic, schema)
        i = self._count[topic]
        if not (t >= 0.0 and math.isfinite(t)):
            raise LogError(f"{_where(self.path, topic, i)}: time {t} must be finite and >= 0")
        last = self._last_t.get(topic)
        if last is not None and (t < last or (strict and t == last)):
            raise LogError(
                f"{_where(self.path, topic, i)}: time goes backwards ({t!r} after {last!r})"
                if t < last
                else f"{_where(self.path, topic, i)}: time repeats ({t!r})"
            )
        if (strict or topic == CONTEXT) and b"null" in data:  # numeric payloads only
            self._check_null(topic, i, data)
        ns = round(t * 1e9)
        self._w.add_message(cid, ns, data, ns, sequence=i)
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
            import robots

            try:
                nq = self._nq[robot] = robots.load(robot).nq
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
        """One /robot/<arm>/tool_pose (foxglove.PoseInFrame, frame '<arm>_base')."""
        T = np.asarray(T, dtype=float)
        x, y, z, w = _quat(T[:3, :3])
        p = T[:3, 3].tolist()
        t = float(t)
        msg = {
            "timestamp": _stamp(t),
            "frame_id": f"{arm}_base",
            "pose": {
                "position": {"x": p[0], "y": p[1], "z": p[2]},
                "orientation": {"x": x, "y": y, "z": z, "w": w},
            },
        }
        self._emit(tool_pose_topic(arm), "foxglove.PoseInFrame", t, orjson.dumps(msg), True)

    def raw(self, topic: str, t: float, data: bytes) -> None:
        """A message of one of the twin's topics already encoded (e.g. copied verbatim from
        another log, see `iter_payloads`): written as it is at time t, with the topic's time
        checks. The payload is not decoded: it must come from a log that `read_log` checked."""
        schema = schema_for_topic(topic)
        if schema is None:
            raise LogError(f"{self.path}: {topic}: not a topic of the twin's logs")
        strict = topic.startswith("/robot/")  # frame topics: time strictly increases
        self._emit(topic, schema, float(t), data, strict)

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

    def context(self, t: float, gesture: str, posterior: Mapping[str, float]) -> None:
        """The estimated gesture and its posterior {gesture: probability}."""
        t = float(t)
        msg = {
            "t": t,
            "gesture": str(gesture),
            "posterior": {str(k): float(v) for k, v in posterior.items()},
        }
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
        lv = _LEVELS.get(level.lower()) if isinstance(level, str) else int(level)
        if lv not in range(6):
            raise LogError(
                f"{_where(self.path, LOG, self._count.get(LOG, 0))}: unknown log level {level!r}"
            )
        t = float(t)
        msg = {
            "timestamp": _stamp(t),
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
        try:
            self._w.finish()
        finally:
            self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        elif not self._closed:
            self._finish()  # a valid file, but left as .partial: it is not a complete log


def write_trajectory(
    path: str | os.PathLike[str],
    traj: Trajectory,
    kinematics: Kinematics | None = None,
    *,
    tool_poses: Mapping[str, np.ndarray] | None = None,
    compression: str = COMPRESSION,
) -> Path:
    """Write one demonstration: joint states (if traj.arms), kinematics, tool poses, labels.

    Labels go out on change (the first frame always), faults as on/off events. Frames are
    written in time order, labels before the frame they apply to.
    """
    if not traj.arms and kinematics is None:
        raise LogError(f"{path}: nothing to write: the trajectory has no arms and no kinematics")
    labels = [n for n in LABELS if getattr(traj, n) is not None]
    info = {"rate_hz": f"{traj.rate_hz:.9g}" if len(traj) > 1 else ""}
    if traj.arms and "robot" not in traj.meta:
        info["robot"] = ",".join(f"{a}={r}" for a, r in traj.robots().items())
    with (
        _gc_paused(),
        LogWriter(path, traj.meta, labels=labels, info=info, compression=compression) as w,
    ):
        events = _label_events(traj)
        _write_frames(w, traj, kinematics, tool_poses, events)
    return Path(path)


def _label_events(traj: Trajectory) -> list[tuple[float, int, Any]]:
    """(time, order, write-call) for every label change, in time order."""
    ev: list[tuple[float, int, Any]] = []
    t = traj.t.tolist()
    if traj.gesture is not None:
        g = [str(x) for x in traj.gesture]
        for i in _changes(g):
            ev.append((t[i], len(ev), lambda w, i=i: w.gesture(t[i], g[i])))
    if traj.erroneous is not None or traj.error_onset is not None:
        on = (
            traj.error_onset.astype(float).tolist()
            if traj.error_onset is not None
            else [math.nan] * len(t)
        )
        er = (
            [bool(x) for x in traj.erroneous]
            if traj.erroneous is not None
            else [not math.isnan(x) for x in on]
        )
        keys = [(e, None if math.isnan(o) else o) for e, o in zip(er, on, strict=True)]
        for i in _changes(keys):
            ev.append((t[i], len(ev), lambda w, i=i: w.error(t[i], keys[i][0], keys[i][1])))
    if traj.fault is not None:
        f = [str(x) for x in traj.fault]
        for i in _changes(f):
            prev = f[i - 1] if i else ""
            if prev:
                ev.append((t[i], len(ev), lambda w, i=i, p=prev: w.fault(t[i], p, "", None, False)))
            if f[i]:
                ev.append((t[i], len(ev), lambda w, i=i: w.fault(t[i], f[i], "", None, True)))
    ev.sort(key=lambda e: (e[0], e[1]))
    return ev


def _changes(values: list[Any]) -> list[int]:
    return [i for i in range(len(values)) if i == 0 or values[i] != values[i - 1]]


def _write_frames(
    w: LogWriter,
    traj: Trajectory,
    kin: Kinematics | None,
    poses: Mapping[str, np.ndarray] | None,
    events: list,
) -> None:
    """Merge joint frames, kinematics frames and label events in time order."""
    streams: list[tuple[float, int, Any]] = []
    if traj.arms:
        robots = traj.robots()
        ql = {a: j.q.tolist() for a, j in traj.arms.items()}
        jl = {a: j.jaw.tolist() for a, j in traj.arms.items()}
        for i, ti in enumerate(traj.t.tolist()):
            streams.append((ti, 1, (i, ql, jl, robots)))
    if kin is not None:
        kl = {a: k.tolist() for a, k in kin.arms.items()}
        for i, ti in enumerate(kin.t.tolist()):
            streams.append((ti, 2, (i, kl)))
    for arm, T in (poses or {}).items():
        for i, ti in enumerate(traj.t.tolist()):
            streams.append((ti, 3, (arm, T[i])))
    streams.sort(key=lambda s: (s[0], s[1]))  # stable: frames keep their order within a kind
    k = 0
    for ti, kind, payload in streams:
        while k < len(events) and events[k][0] <= ti:
            events[k][2](w)
            k += 1
        if kind == 1:
            i, ql, jl, robots = payload
            w.joint_states(
                ti, {a: q[i] for a, q in ql.items()}, {a: j[i] for a, j in jl.items()}, robots
            )
        elif kind == 2:
            i, kl = payload
            for arm, rows in kl.items():
                w.kinematics(ti, arm, rows[i])
        else:
            w.tool_pose(ti, *payload)
    for _, _, call in events[k:]:
        call(w)


# ---------------------------------------------------------------- low-level reading

_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")


class _Truncated(Exception):
    pass


class _Corrupt(Exception):
    pass


class _Scanner:
    """Reads an MCAP file's data section record by record; messages come out as
    (channel id, payload bytes). Schemas, channels and metadata are collected on the way."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.truncated = False
        self.problem = ""

    def messages(self) -> Iterator[tuple[int, bytes]]:
        try:
            f = open(self.path, "rb")  # noqa: SIM115 (closed below)
        except IsADirectoryError as exc:
            raise LogError(f"{self.path}: not an MCAP file (a directory)") from exc
        with f:
            size = os.fstat(f.fileno()).st_size
            if f.read(8) != _MAGIC:
                raise LogError(f"{self.path}: not an MCAP file (no MCAP magic at the start)")
            f.seek(max(size - 8, 8))
            complete = size >= 16 and f.read(8) == _MAGIC
            f.seek(8)
            try:
                yield from self._records(f)
            except (_Truncated, _Corrupt, struct.error, ValueError, KeyError, EOFError) as exc:
                if complete:
                    raise LogError(
                        f"{self.path}: corrupt MCAP file ({exc or type(exc).__name__})"
                    ) from exc
                self.truncated = True
                self.problem = str(exc) or type(exc).__name__
                return
            if not complete:
                self.truncated = True
                self.problem = "no MCAP footer"

    def _records(self, f: io.BufferedReader) -> Iterator[tuple[int, bytes]]:
        while True:
            head = f.read(9)
            if len(head) < 9:
                raise _Truncated("file ends inside a record header" if head else "file ends")
            op, length = _REC.unpack(head)
            body = f.read(length)
            if len(body) < length:
                raise _Truncated(f"file ends inside a record ({len(body)} of {length} bytes)")
            if op == Opcode.CHUNK:
                yield from self._chunk(Chunk.read(ReadDataStream(io.BytesIO(body))))
            elif op == Opcode.MESSAGE:
                yield _MSG.unpack_from(body)[0], body[22:]
            elif op == Opcode.DATA_END:
                return  # the summary only repeats what the data section held
            else:
                self._other(op, body)

    def _other(self, op: int, body: bytes) -> None:
        if op == Opcode.SCHEMA:
            s = Schema.read(ReadDataStream(io.BytesIO(body)))
            self.schemas[s.id] = s
        elif op == Opcode.CHANNEL:
            c = Channel.read(ReadDataStream(io.BytesIO(body)))
            self.channels[c.id] = c
        elif op == Opcode.METADATA:
            m = Metadata.read(ReadDataStream(io.BytesIO(body)))
            self.metadata[m.name] = dict(m.metadata)

    def _chunk(self, chunk: Chunk) -> Iterator[tuple[int, bytes]]:
        buf = _decompress(chunk)
        if chunk.uncompressed_crc and zlib.crc32(buf) != chunk.uncompressed_crc:
            raise _Corrupt("chunk CRC mismatch")
        off, n, unpack_rec, unpack_msg = 0, len(buf), _REC.unpack_from, _MSG.unpack_from
        while off < n:
            op, length = unpack_rec(buf, off)
            start, off = off + 9, off + 9 + length
            if off > n:
                raise _Corrupt("record runs past the end of its chunk")
            if op == Opcode.MESSAGE:
                yield unpack_msg(buf, start)[0], buf[start + 22 : off]
            else:
                self._other(op, buf[start:off])


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        try:
            out = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        except zstandard.ZstdError as exc:
            raise _Truncated(f"zstd chunk does not decompress ({exc})") from exc
    elif chunk.compression == "lz4":
        import lz4.frame

        try:
            out = lz4.frame.decompress(chunk.data)
        except RuntimeError as exc:
            raise _Truncated(f"lz4 chunk does not decompress ({exc})") from exc
    elif chunk.compression == "":
        out = chunk.data
    else:
        raise _Corrupt(f"unknown chunk compression {chunk.compression!r}")
    if len(out) != chunk.uncompressed_size:
        raise _Truncated("chunk shorter than declared")
    return out


def _check_schema(path: Path, topic: str, channel: Channel, schemas: dict[int, Schema]) -> str:
    """Refuse a known topic with the wrong schema/encoding or an unknown schema version."""
    schema = schemas.get(channel.schema_id)
    name = schema.name if schema else ""
    expected = schema_for_topic(topic)
    if name in S.VERSIONS:
        v = S.schema_version(name, schema.data)
        if v != S.VERSIONS[name]:
            what = f"version {v} is not supported" if v else "declares no version ($id)"
            raise LogError(
                f"{_where(path, topic, 0)}: schema {name} {what} "
                f"(this reader knows version {S.VERSIONS[name]})"
            )
    if expected is None:
        return name
    if name != expected:
        raise LogError(
            f"{_where(path, topic, 0)}: schema {name or '(none)'!r}, expected {expected}"
        )
    if channel.message_encoding != S.MESSAGE_ENCODING:
        raise LogError(
            f"{_where(path, topic, 0)}: message encoding "
            f"{channel.message_encoding!r}, expected 'json'"
        )
    return name


def _decode(path: Path, topic: str, datas: list[bytes]) -> list[dict[str, Any]]:
    """Parse every JSON payload; the first that fails (or is no object) is named."""
    msgs = []
    i = 0
    try:
        for d in datas:
            msgs.append(orjson.loads(d))
            i += 1
    except orjson.JSONDecodeError as exc:
        raise LogError(f"{_where(path, topic, i)}: not valid JSON ({exc})") from exc
    for i, m in enumerate(msgs):
        if type(m) is not dict:
            raise LogError(f"{_where(path, topic, i)}: not a JSON object")
    return msgs


# ---------------------------------------------------------------- per-topic decoding


def _floats(path: Path, topic: str, what: str, values: list[Any]) -> np.ndarray:
    """Values (scalars or equal-length rows) -> float64 array; refuse non-numbers, NaN, inf."""
    try:
        a = np.array(values, dtype=float)
        ok = not any(isinstance(v, bool | str) for v in values[:1])
    except (TypeError, ValueError):
        a, ok = None, False
    if a is None or not ok:
        for i, v in enumerate(values):
            row = v if isinstance(v, list) else [v]
            if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in row):
                raise LogError(f"{_where(path, topic, i)}: {what} must be numbers, got {v!r}")
        raise LogError(f"{path}: {topic}: {what} rows differ in length")
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise LogError(
            f"{_where(path, topic, i)}: non-finite value in {what} "
            f"({values[i]!r}; NaN/inf are written as null)"
        )
    return a


def _rows(path: Path, topic: str, what: str, rows: list[Any], width: int) -> np.ndarray:
    for i, r in enumerate(rows):
        if type(r) is not list or len(r) != width:
            n = len(r) if isinstance(r, list) else type(r).__name__
            raise LogError(f"{_where(path, topic, i)}: {what} has {n} values, expected {width}")
    return _floats(path, topic, what, rows) if rows else np.zeros((0, width))


def _times(path: Path, topic: str, msgs: list[dict], strict: bool) -> np.ndarray:
    """The `t` of every message (foxglove: timestamp), checked finite and not going back."""
    vals: list[Any] = []
    i = 0
    try:
        if msgs and "t" not in msgs[0] and "timestamp" in msgs[0]:
            for i in range(len(msgs)):
                ts = msgs[i]["timestamp"]
                vals.append(ts["sec"] + ts["nsec"] * 1e-9)
        else:
            for i in range(len(msgs)):
                vals.append(msgs[i]["t"])
    except (KeyError, TypeError) as exc:
        raise LogError(
            f"{_where(path, topic, i)}: message has no time (missing or bad {exc})"
        ) from exc
    t = _floats(path, topic, "t", vals) if vals else np.zeros(0)
    d = np.diff(t)
    bad = d < 0 if not strict else d <= 0
    if bad.any():
        i = int(np.argmax(bad)) + 1
        what = "time goes backwards" if d[i - 1] < 0 else "time repeats"
        raise LogError(f"{_where(path, topic, i)}: {what} (t={t[i]!r} after {t[i - 1]!r})")
    return t


def _field(
    path: Path,
    topic: str,
    msgs: list[dict],
    key: str,
    types: tuple[type, ...],
    optional: bool = False,
) -> list[Any]:
    out = []
    for i, m in enumerate(msgs):
        if key not in m:
            raise LogError(f"{_where(path, topic, i)}: missing field {key!r}")
        v = m[key]
        if v is None and float in types and not optional:
            raise LogError(
                f"{_where(path, topic, i)}: non-finite value in {key!r} "
                "(null; NaN/inf are written as null)"
            )
        if not (isinstance(v, types) or (optional and v is None)) or (
            bool not in types and isinstance(v, bool)
        ):
            raise LogError(f"{_where(path, topic, i)}: field {key!r} has wrong type ({v!r})")
        out.append(v)
    return out


def _joint_states(path: Path, msgs: list[dict]) -> tuple[np.ndarray, dict[str, ArmJoints]]:
    import robots as robot_models

    topic = JOINT_STATES
    t = _times(path, topic, msgs, strict=True)
    first = msgs[0].get("arms") if msgs else None
    if not isinstance(first, dict) or not first:
        raise LogError(f"{_where(path, topic, 0)}: field 'arms' must be a non-empty object")
    names = list(first)
    spec: dict[str, tuple[str, int]] = {}
    for arm in names:
        robot = first[arm].get("robot") if isinstance(first[arm], dict) else None
        try:
            spec[arm] = (robot, robot_models.load(str(robot)).nq)
        except Exception as exc:  # RobotError, or a model that fails to load
            raise LogError(
                f"{_where(path, topic, 0)}: arm {arm!r}: unknown robot {robot!r} ({exc})"
            ) from exc
    i, arm = 0, names[0]
    try:
        for i, m in enumerate(msgs):
            arms = m["arms"]
            if list(arms) != names:
                raise LogError(
                    f"{_where(path, topic, i)}: arms {list(arms)} differ from the "
                    f"first message's {names}"
                )
            for arm, (robot, nq) in spec.items():
                a = arms[arm]
                if a["robot"] != robot:
                    raise LogError(
                        f"{_where(path, topic, i)}: arm {arm!r} robot "
                        f"{a['robot']!r} differs from the first message's {robot!r}"
                    )
                if type(a["position"]) is not list or len(a["position"]) != nq:
                    n = len(a["position"]) if isinstance(a["position"], list) else "no"
                    raise LogError(
                        f"{_where(path, topic, i)}: arm {arm!r}: {n} joint values, "
                        f"robot {robot} has {nq}"
                    )
                a["jaw"]  # noqa: B018 (presence check)
    except (KeyError, TypeError) as exc:
        raise LogError(
            f"{_where(path, topic, i)}: arm {arm!r}: malformed joint state (missing or bad {exc})"
        ) from exc
    arms_out = {}
    for arm, (robot, _nq) in spec.items():
        q = _floats(path, topic, f"{arm} position", [m["arms"][arm]["position"] for m in msgs])
        jaw = _floats(path, topic, f"{arm} jaw", [m["arms"][arm]["jaw"] for m in msgs])
        arms_out[arm] = ArmJoints(robot, q, jaw)
    return t, arms_out


_KIN_FIELDS = (("position", 3), ("rotation", 9), ("velocity", 3), ("angular_velocity", 3))


def _kinematics(path: Path, topic: str, msgs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    t = _times(path, topic, msgs, strict=True)
    out = np.empty((len(msgs), N_KIN))
    col = 0
    for key, width in _KIN_FIELDS:
        out[:, col : col + width] = _rows(
            path, topic, key, _field(path, topic, msgs, key, (list,)), width
        )
        col += width
    out[:, col] = _floats(
        path, topic, "grasper", _field(path, topic, msgs, "grasper", (int, float))
    )
    return t, out


def _tool_poses(path: Path, topic: str, msgs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    t = _times(path, topic, msgs, strict=True)
    p, q = [], []
    i = 0
    try:
        for i in range(len(msgs)):
            pose = msgs[i]["pose"]
            p.append([pose["position"][k] for k in "xyz"])
            q.append([pose["orientation"][k] for k in "xyzw"])
    except (KeyError, TypeError) as exc:
        raise LogError(f"{_where(path, topic, i)}: malformed pose (missing or bad {exc})") from exc
    T = np.zeros((len(msgs), 4, 4))
    T[:, 3, 3] = 1.0
    T[:, :3, 3] = _floats(path, topic, "position", p).reshape(-1, 3)
    if len(msgs):
        T[:, :3, :3] = _quat_matrix(_floats(path, topic, "orientation", q))
    return t, T


def _project(
    frames: np.ndarray, times: np.ndarray, values: list[Any], default: Any, dtype: Any
) -> np.ndarray:
    """Per frame the value of the last message at or before it (default before the first)."""
    table = np.array(list(values) + [default], dtype=dtype)
    idx = np.searchsorted(times, frames, side="right") - 1
    idx[idx < 0] = len(values)
    return table[idx]


def _fault_states(msgs: list[dict], path: Path) -> list[str]:
    """After each /faults message: the most recently activated fault still active, or ''."""
    ids = _field(path, FAULTS, msgs, "scenario_id", (str,))
    act = _field(path, FAULTS, msgs, "active", (bool,))
    active: list[str] = []
    out = []
    for sid, on in zip(ids, act, strict=True):
        if sid in active:
            active.remove(sid)
        if on:
            active.append(sid)
        out.append(active[-1] if active else "")
    return out


# ---------------------------------------------------------------- the reader


@dataclass(frozen=True)
class Log:
    """Everything in one log, as arrays on the frame timeline `t` where that makes sense."""

    path: Path
    meta: dict[str, Any]
    info: dict[str, str]
    topics: dict[str, int]
    t: np.ndarray
    robots: dict[str, str]
    trajectory: Trajectory | None
    kinematics: Kinematics | None
    tool_poses: dict[str, tuple[np.ndarray, np.ndarray]]
    gesture: np.ndarray | None
    erroneous: np.ndarray | None
    error_onset: np.ndarray | None
    fault: np.ndarray | None
    contexts: list[dict[str, Any]] = field(default_factory=list)
    alarms: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    messages: list[dict[str, Any]] = field(default_factory=list)
    truncated: bool = False

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def rate_hz(self) -> float:
        """meta['rate_hz'] when given, else from the median frame step."""
        if self.meta.get("rate_hz") is not None:
            return float(self.meta["rate_hz"])
        return float(1.0 / np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    def require_trajectory(self) -> Trajectory:
        """The joint trajectory; LogError when the log has no /robot/joint_states."""
        if self.trajectory is None:
            raise LogError(
                f"{self.path}: missing {JOINT_STATES} (this log has "
                f"{', '.join(self.topics) or 'no topics'})"
            )
        return self.trajectory


def _group(path: Path, scanner: _Scanner) -> dict[str, list[bytes]]:
    by_channel: dict[int, list[bytes]] = {}
    for cid, data in scanner.messages():
        lst = by_channel.get(cid)
        if lst is None:
            if cid not in scanner.channels:
                raise LogError(f"{path}: message on unknown channel id {cid}")
            lst = by_channel[cid] = []
        lst.append(data)
    out: dict[str, list[bytes]] = {}
    for cid, ch in scanner.channels.items():
        if ch.topic in out:
            raise LogError(f"{path}: {ch.topic}: more than one channel with this topic")
        _check_schema(path, ch.topic, ch, scanner.schemas)
        out[ch.topic] = by_channel.get(cid, [])
    return out


def _meta(path: Path, scanner: _Scanner) -> tuple[dict[str, Any], dict[str, str]]:
    info = scanner.metadata.get(META_NAME)
    if info is None:
        return {}, {}
    v = info.get("format_version", str(FORMAT_VERSION))
    if v != str(FORMAT_VERSION):
        raise LogError(
            f"{path}: {META_NAME} format_version {v!r} is not supported "
            f"(this reader knows {FORMAT_VERSION})"
        )
    try:
        meta = orjson.loads(info.get("meta_json", "{}"))
    except orjson.JSONDecodeError as exc:
        raise LogError(f"{path}: {META_NAME} meta_json is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise LogError(f"{path}: {META_NAME} meta_json is not a JSON object")
    return meta, {k: v for k, v in info.items() if k != "meta_json"}


def read_log(path: str | os.PathLike[str]) -> Log:
    """Read and check a whole log (see the module docstring for the errors it raises)."""
    with _gc_paused():
        return _read_log(Path(path))


def _read_log(path: Path) -> Log:
    if not path.exists():
        raise LogError(f"{path}: no such file")
    scanner = _Scanner(path)
    raw = _group(path, scanner)
    if scanner.truncated:
        last = ", ".join(f"{k} {len(v)}" for k, v in raw.items() if v) or "none"
        warnings.warn(
            LogWarning(
                f"{path}: truncated ({scanner.problem}); read the complete messages only: {last}"
            ),
            stacklevel=2,
        )
    meta, info = _meta(path, scanner)
    msgs = {
        topic: _decode(path, topic, d) for topic, d in raw.items() if d and schema_for_topic(topic)
    }
    topics = {topic: len(d) for topic, d in raw.items()}

    t_js, arms = _joint_states(path, msgs[JOINT_STATES]) if JOINT_STATES in msgs else (None, {})
    kin = _read_kinematics(path, msgs, scanner.truncated)
    if t_js is None and kin is None:
        raise LogError(
            f"{path}: missing {JOINT_STATES} (and no /robot/<arm>/kinematics); "
            f"topics: {', '.join(topics) or 'none'}"
        )
    frames = t_js if t_js is not None else kin.t
    labels = _labels(path, msgs, frames)
    present = info.get("labels")
    keep = (
        (set(present.split(",")) - {""})
        if present is not None
        else {n for n, v in labels.items() if v is not None}
    )
    labels = {n: (labels[n] if n in keep else None) for n in LABELS}
    for n in keep:
        if labels[n] is None:
            labels[n] = _project(frames, np.zeros(0), [], *_DEFAULTS[n])
            if n in ("gesture", "fault"):
                labels[n] = labels[n].astype(str)
    traj = Trajectory(frames, arms, meta=meta, **labels) if t_js is not None else None
    poses = {
        topic.split("/")[2]: _tool_poses(path, topic, m)
        for topic, m in msgs.items()
        if schema_for_topic(topic) == "foxglove.PoseInFrame"
    }
    return Log(
        path=path,
        meta=meta,
        info=info,
        topics=topics,
        t=frames,
        robots={a: j.robot for a, j in arms.items()},
        trajectory=traj,
        kinematics=kin,
        tool_poses=poses,
        contexts=_events(path, msgs, CONTEXT),
        alarms=_events(path, msgs, ALARM),
        faults=_events(path, msgs, FAULTS),
        messages=_events(path, msgs, LOG),
        truncated=scanner.truncated,
        **labels,
    )


_DEFAULTS: dict[str, tuple[Any, Any]] = {
    "gesture": ("", object),
    "erroneous": (False, bool),
    "error_onset": (np.nan, float),
    "fault": ("", object),
}


def _read_kinematics(path: Path, msgs: dict[str, list[dict]], truncated: bool) -> Kinematics | None:
    if truncated:  # arms are written interleaved: the cut may leave one arm a frame ahead
        topics = [k for k in msgs if schema_for_topic(k) == "twin.Kinematics"]
        n = min((len(msgs[k]) for k in topics), default=0)
        msgs = {k: msgs[k][:n] for k in topics}
    per_arm = {
        topic.split("/")[2]: _kinematics(path, topic, m)
        for topic, m in msgs.items()
        if schema_for_topic(topic) == "twin.Kinematics"
    }
    if not per_arm:
        return None
    arms = sorted(per_arm)
    t0 = per_arm[arms[0]][0]
    for arm in arms[1:]:
        t = per_arm[arm][0]
        if len(t) != len(t0) or not np.array_equal(t, t0):
            n = min(len(t), len(t0))
            i = int(np.argmax(t[:n] != t0[:n])) if np.any(t[:n] != t0[:n]) else n
            raise LogError(
                f"{_where(path, kinematics_topic(arm), i)}: kinematics times differ "
                f"from {kinematics_topic(arms[0])}"
            )
    return Kinematics(t0, {arm: per_arm[arm][1] for arm in arms})


def _labels(
    path: Path, msgs: dict[str, list[dict]], frames: np.ndarray
) -> dict[str, np.ndarray | None]:
    out: dict[str, np.ndarray | None] = dict.fromkeys(LABELS)
    if GESTURE in msgs:
        m = msgs[GESTURE]
        g = _field(path, GESTURE, m, "gesture", (str,))
        out["gesture"] = _project(frames, _times(path, GESTURE, m, False), g, "", object)
    if ERROR in msgs:
        m = msgs[ERROR]
        t = _times(path, ERROR, m, False)
        er = _field(path, ERROR, m, "erroneous", (bool,))
        on = _field(path, ERROR, m, "onset", (int, float), optional=True)
        on = [np.nan if v is None else float(v) for v in on]
        if not all(np.isfinite(on) | np.isnan(on)):
            i = int(np.argmax(np.isinf(on)))
            raise LogError(f"{_where(path, ERROR, i)}: non-finite onset")
        out["erroneous"] = _project(frames, t, er, False, bool)
        out["error_onset"] = _project(frames, t, on, np.nan, float)
    if FAULTS in msgs:
        m = msgs[FAULTS]
        out["fault"] = _project(
            frames, _times(path, FAULTS, m, False), _fault_states(m, path), "", object
        )
    for n in ("gesture", "fault"):
        if out[n] is not None:
            out[n] = out[n].astype(str)
    return out


def _events(path: Path, msgs: dict[str, list[dict]], topic: str) -> list[dict[str, Any]]:
    m = msgs.get(topic, [])
    t = _times(path, topic, m, False)
    if topic == LOG:
        return [
            {
                "t": float(ti),
                "level": x.get("level"),
                "message": x.get("message", ""),
                "name": x.get("name", ""),
            }
            for ti, x in zip(t, m, strict=True)
        ]
    if topic == FAULTS:
        _fault_states(m, path)  # type checks
    return m


# ---------------------------------------------------------------- streaming


@dataclass(frozen=True)
class Frame:
    """One /robot/joint_states sample with the labels in force at its time."""

    index: int
    t: float
    q: dict[str, np.ndarray]
    jaw: dict[str, float]
    robots: dict[str, str]
    gesture: str = ""
    erroneous: bool = False
    error_onset: float = math.nan
    fault: str = ""


def iter_frames(path: str | os.PathLike[str]) -> Iterator[Frame]:
    """Joint-state frames in file (= time) order, one chunk in memory at a time.

    Labels apply from the label message's time on; a label message is taken into account when
    it comes before the frame in the file (write_trajectory writes them so). The same checks
    as `read_log` run per message; a truncated file ends early with a LogWarning.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    sc = _Scanner(path)
    count: Counter[str] = Counter()
    last_t: float | None = None
    state: dict[str, Any] = {
        "gesture": "",
        "erroneous": False,
        "error_onset": math.nan,
        "fault": "",
    }
    active: list[str] = []
    checked: set[int] = set()
    spec: dict[str, tuple[str, int]] = {}  # arm -> (robot, nq), from the first frame
    for cid, data in sc.messages():
        ch = sc.channels.get(cid)
        if ch is None:
            raise LogError(f"{path}: message on unknown channel id {cid}")
        if cid not in checked:
            _check_schema(path, ch.topic, ch, sc.schemas)
            checked.add(cid)
        i = count[ch.topic]
        count[ch.topic] += 1
        if ch.topic not in (JOINT_STATES, GESTURE, ERROR, FAULTS):
            continue
        m = _decode_one(path, ch.topic, i, data)
        if ch.topic == JOINT_STATES:
            fast = _fast_frame(m, spec) if spec else None
            if fast is None:
                t, q, jaw, new_spec = _checked_frame(path, i, m)
                if spec and new_spec != spec:
                    raise LogError(
                        f"{_where(path, ch.topic, i)}: arms/robots {new_spec} differ from the "
                        f"first message's {spec}"
                    )
                spec = new_spec
            else:
                t, q, jaw = fast
            if last_t is not None and not t > last_t:
                what = "time goes backwards" if t < last_t else "time repeats"
                raise LogError(f"{_where(path, ch.topic, i)}: {what} (t={t!r} after {last_t!r})")
            last_t = t
            yield Frame(i, t, q, jaw, {a: r for a, (r, _) in spec.items()}, **state)
        else:
            _update_labels(path, ch.topic, i, m, state, active)
    if sc.truncated:
        warnings.warn(
            LogWarning(
                f"{path}: truncated ({sc.problem}); frames end at "
                f"{JOINT_STATES} message {count[JOINT_STATES] - 1}"
            ),
            stacklevel=2,
        )


def iter_payloads(
    path: str | os.PathLike[str], topics: Iterable[str], warn: bool = True
) -> Iterator[tuple[str, bytes]]:
    """(topic, payload bytes) of the messages on `topics`, in file order, undecoded: for
    copying a log's messages verbatim into another (`LogWriter.raw`, `twin replay --out`).

    The container checks of `read_log` run (MCAP magic, records, chunk CRCs, each channel's
    schema and version); a truncated file ends early, with a LogWarning unless `warn` is
    False. The payloads themselves are not checked: read the log with `read_log` first.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    wanted = set(topics)
    sc = _Scanner(path)
    names: dict[int, str | None] = {}  # channel id -> topic, None when not wanted
    for cid, data in sc.messages():
        if cid in names:
            topic = names[cid]
        else:
            ch = sc.channels.get(cid)
            if ch is None:
                raise LogError(f"{path}: message on unknown channel id {cid}")
            _check_schema(path, ch.topic, ch, sc.schemas)
            topic = names[cid] = ch.topic if ch.topic in wanted else None
        if topic is not None:
            yield topic, data
    if sc.truncated and warn:
        warnings.warn(
            LogWarning(f"{path}: truncated ({sc.problem}); its messages end early"), stacklevel=2
        )


def _fast_frame(
    m: dict, spec: dict[str, tuple[str, int]]
) -> tuple[float, dict[str, np.ndarray], dict[str, float]] | None:
    """The common, valid case cheaply; None sends the message through the full checks."""
    try:
        arms, t = m["arms"], m["t"]
        if len(arms) != len(spec) or type(t) is not float or not math.isfinite(t):
            return None
        q, jaw = {}, {}
        for arm, (robot, nq) in spec.items():
            a = arms[arm]
            pos, j = a["position"], a["jaw"]
            if a["robot"] != robot or type(pos) is not list or len(pos) != nq:
                return None
            v = np.array(pos, dtype=float)
            if type(j) is not float or not math.isfinite(j) or not np.isfinite(v).all():
                return None
            q[arm], jaw[arm] = v, j
        return t, q, jaw
    except (KeyError, TypeError, ValueError):
        return None


def _checked_frame(
    path: Path, i: int, m: dict
) -> tuple[float, dict[str, np.ndarray], dict[str, float], dict[str, tuple[str, int]]]:
    """One joint-state message through the same checks as read_log (precise messages)."""
    with _reindexed(JOINT_STATES, i):
        t, arms = _joint_states(path, [m])
    spec = {a: (j.robot, j.q.shape[1]) for a, j in arms.items()}
    return (
        float(t[0]),
        {a: j.q[0] for a, j in arms.items()},
        {a: float(j.jaw[0]) for a, j in arms.items()},
        spec,
    )


def _decode_one(path: Path, topic: str, i: int, data: bytes) -> dict[str, Any]:
    try:
        m = orjson.loads(data)
    except orjson.JSONDecodeError as exc:
        raise LogError(f"{_where(path, topic, i)}: not valid JSON ({exc})") from exc
    if type(m) is not dict:
        raise LogError(f"{_where(path, topic, i)}: not a JSON object")
    return m


@contextmanager
def _reindexed(topic: str, i: int) -> Iterator[None]:
    """The checks see a one-message list: report the message's real index instead of 0."""
    try:
        yield
    except LogError as exc:
        raise LogError(str(exc).replace(f"{topic} message 0", f"{topic} message {i}")) from None


def _update_labels(path: Path, topic: str, i: int, m: dict, state: dict, active: list) -> None:
    with _reindexed(topic, i):
        if topic == GESTURE:
            state["gesture"] = _field(path, topic, [m], "gesture", (str,))[0]
        elif topic == ERROR:
            state["erroneous"] = _field(path, topic, [m], "erroneous", (bool,))[0]
            on = _field(path, topic, [m], "onset", (int, float), optional=True)[0]
            state["error_onset"] = math.nan if on is None else float(on)
        else:
            (sid,) = _field(path, topic, [m], "scenario_id", (str,))
            (on,) = _field(path, topic, [m], "active", (bool,))
            if sid in active:
                active.remove(sid)
            if on:
                active.append(sid)
            state["fault"] = active[-1] if active else ""


# ---------------------------------------------------------------- twin info


def info_lines(log: Log) -> list[str]:
    """A one-screen summary of a log: topics, duration, rate, arms, labels, faults, alarms."""
    size = log.path.stat().st_size if log.path.exists() else 0
    lines = [f"log: {log.path} ({size / 1e6:.2f} MB{', TRUNCATED' if log.truncated else ''})"]
    shown = {k: v for k, v in log.info.items() if v and k not in ("format", "format_version")}
    if shown:
        lines.append("meta: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
    n = len(log.t)
    step = float(np.median(np.diff(log.t))) if n > 1 else 0.0
    lines.append(
        f"frames: {n} over {log.duration:.3f} s, rate {log.rate_hz:.6g} Hz"
        + (f" (median step {step * 1e3:.4g} ms)" if n > 1 else "")
    )
    if log.robots:
        lines.append("arms: " + ", ".join(f"{a}={r}" for a, r in log.robots.items()))
    if log.kinematics is not None:
        lines.append(
            f"kinematics: {', '.join(log.kinematics.arms)} ({len(log.kinematics)} "
            "frames, 19 variables)"
        )
    lines.append("topics:")
    lines += [f"  {topic:<28s} {count:>9d}" for topic, count in log.topics.items()]
    lines += _label_lines(log)
    return lines


def _share(mask: np.ndarray) -> str:
    return f"{int(mask.sum())} frames ({100.0 * mask.mean():.1f}%)" if len(mask) else "0 frames"


def _label_lines(log: Log) -> list[str]:
    out = []
    if log.gesture is not None:
        counts = Counter(log.gesture.tolist())
        order = sorted(counts, key=lambda g: (g == "", int(g[1:]) if g[1:].isdigit() else 99, g))
        out.append(
            "gestures: "
            + ", ".join(
                f"{g or 'unlabelled'} {counts[g]} ({100.0 * counts[g] / len(log.gesture):.1f}%)"
                for g in order
            )
        )
    if log.erroneous is not None:
        e = log.erroneous.astype(bool)
        segs = int(np.sum(e[1:] & ~e[:-1]) + (e[0] if len(e) else 0))
        onsets = (
            np.unique(log.error_onset[np.isfinite(log.error_onset)])
            if (log.error_onset is not None)
            else np.zeros(0)
        )
        out.append(
            f"errors: {segs} erroneous segments, {_share(e)} erroneous, "
            f"{len(onsets)} onsets" + (f" (first {onsets[0]:.3f} s)" if len(onsets) else "")
        )
    if log.faults:
        on = [f for f in log.faults if f.get("active")]
        out.append(
            f"faults: {len(log.faults)} events, {len(on)} activations: "
            + ", ".join(
                f"{f['scenario_id']}@{f['t']:.3f}s" + (f" {f['target']}" if f.get("target") else "")
                for f in on[:8]
            )
            + (" ..." if len(on) > 8 else "")
        )
        if log.fault is not None:
            out.append(f"  fault active: {_share(log.fault != '')}")
    if log.contexts:
        out.append(f"contexts: {len(log.contexts)} estimates")
    out.append(f"alarms: {len(log.alarms)}")
    for a in log.alarms[:10]:
        extra = ", ".join(f"{k}={a[k]}" for k in ("gesture", "source", "reason", "score") if k in a)
        out.append(f"  t={a['t']:.3f}s {extra}")
    if len(log.alarms) > 10:
        out.append(f"  ... {len(log.alarms) - 10} more")
    if log.messages:
        levels = Counter(m["level"] for m in log.messages)
        names = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
        out.append(
            f"log messages: {len(log.messages)} ("
            + ", ".join(f"{names.get(k, k)} {v}" for k, v in sorted(levels.items()))
            + ")"
        )
    return out
