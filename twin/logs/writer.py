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
from twin.logs import cdr
from twin.logs import schemas as S
from twin.logs.mcap_file import McapFile
from twin.logs.poses import PoseTopics, _bases
from twin.logs.topics import (
    ALARM,
    CHUNK_SIZE,
    COMPRESSION,
    CONTEXT,
    ENVELOPE,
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
    SIM_EPOCH_NS,
    TF,
    LogError,
    kinematics_topic,
    schema_for_topic,
    stamp,
)
from twin.logs.topics import where as _where
from twin.types import N_KIN

POSE_HZ = 100.0  # rate of the tool poses and /tf that write_trajectory adds (a display rate)
_COMPRESSIONS = {"none": "", "lz4": "lz4", "zstd": "zstd"}  # flag -> MCAP chunk compression
ENCODINGS = ("cdr", "json")  # the high-rate topics' message encoding (docs/logs.md)


@functools.cache
def _raw_topic(topic: str) -> tuple[str | None, bool]:
    """(schema, strictly increasing time?) of a topic `raw` copies (frame topics: strict)."""
    return schema_for_topic(topic), topic.startswith("/robot/")


def _is_cdr(data: bytes) -> bool:
    return data[:4] == cdr.HEADER


def _generator() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"surgical-twin {version('surgical-twin')}"
    except PackageNotFoundError:
        return "surgical-twin"


def _shape(key: tuple) -> str:
    """A message shape key as words: arms (name, robot, joints) or frame names."""
    return (
        "arms " + ", ".join(f"{k[0]} ({k[1]}, {k[2]} joints)" for k in key)
        if key and len(key[0]) == 3
        else f"frames {list(key)}"
    )


class LogWriter(PoseTopics):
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
        encoding: str = "cdr",
        pose_hz: float | None = None,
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
        self.epoch_ns = int(meta.get("epoch_ns", SIM_EPOCH_NS) if epoch_ns is None else epoch_ns)
        self._init_builders(meta, encoding, pose_hz)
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

    def _init_builders(self, meta: Mapping[str, Any], encoding: str, pose_hz: float | None) -> None:
        """The state the message builders use (also a FoxgloveSink's, which has no file)."""
        if encoding not in ENCODINGS:
            raise LogError(f"{self.path}: unknown encoding {encoding!r} ({', '.join(ENCODINGS)})")
        self.binary = encoding == "cdr"
        self._count: dict[str, int] = {}
        self._last_t: dict[str, float] = {}
        self._nq: dict[str, int] = {}
        self._closed = False
        self._bases = _bases(meta.get("bases"))
        self._layouts: dict[tuple, cdr.Layout] = {}
        self._first_key: dict[str, tuple] = {}
        self._encoded: dict[str, str] = {}  # topic -> schema of raw copies (one encoding)
        self._fk: dict[tuple[str, str], Any] = {}  # (arm, robot) -> LinkFK | None
        self._described: set[str] = set()
        self.pose_hz = float(pose_hz) if pose_hz else None
        self._pose_t0: float | None = None
        self._pose_tick = -1

    # -- plumbing

    def _channel(self, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(schema)
            lane = 1 if topic == TF else 0  # /tf (every link: bulky) in chunks of its own
            if sid is None:
                enc, data, _ = S.schema_record(schema)
                sid = self._w.schema(schema, enc, data, lane)
                self._schemas[schema] = sid
            cid = self._w.channel(topic, S.schema_record(schema)[2], sid, lane=lane)
            self._channels[topic] = cid
            self._count[topic] = 0
        return cid

    def _layout(self, topic: str, key: tuple, build: Any, strict: bool) -> cdr.Layout:
        """The CDR layout of a message shape (arms, frames), built once; a frame topic keeps
        its first message's shape (as the reader requires)."""
        lay = self._layouts.get((topic, key))
        if lay is None:
            first = self._first_key.setdefault(topic, key)
            if strict and first != key:
                raise LogError(
                    f"{_where(self.path, topic, self._count.get(topic, 0))}: "
                    f"{_shape(key)} differ from the first message's {_shape(first)}"
                )
            lay = self._layouts[(topic, key)] = build(key)
        return lay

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
        if (strict or topic == CONTEXT) and b"null" in data and data[:1] == b"{":
            self._check_null(topic, i, data)  # JSON numeric payloads only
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
        """One /robot/joint_states sample: per arm its robot name, joints and jaw (with
        `pose_hz`, the tool poses and every link on /tf when a pose is due)."""
        self._joints(JOINT_STATES, t, q_by_arm, jaw_by_arm, robots)
        if self.pose_hz and self._pose_due(float(t)):
            for arm, q in q_by_arm.items():
                self.robot_pose(t, arm, robots[arm], q, float(jaw_by_arm[arm]))

    def _joints(self, topic: str, t: float, q_by_arm: Mapping, jaw_by_arm: Mapping, robots) -> None:
        t = float(t)
        if not self.binary:
            arms = {}
            for arm, q in q_by_arm.items():
                q = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
                self._joint_count(topic, arm, robots[arm], len(q))
                arms[arm] = {"robot": robots[arm], "position": q, "jaw": float(jaw_by_arm[arm])}
            self._emit(topic, "twin.JointStates", t, orjson.dumps({"t": t, "arms": arms}), True)
            return
        key, vals, total = [], [t], t
        for arm, q in q_by_arm.items():
            q = q.tolist() if isinstance(q, np.ndarray) else [float(v) for v in q]
            self._joint_count(topic, arm, robots[arm], len(q))
            jaw = float(jaw_by_arm[arm])
            key.append((arm, robots[arm], len(q)))
            vals += (q, jaw)
            total += sum(q) + jaw
        self._finite(topic, total, "joint states")
        lay = self._layout(topic, tuple(key), cdr.joint_states, True)
        self._emit(topic, "twin_msgs/msg/JointStates", t, lay.pack(vals), True)

    def _finite(self, topic: str, total: float, what: str) -> None:
        """A NaN or inf among the values summed in `total` is refused (the JSON writer's rule)."""
        if not math.isfinite(total):
            raise LogError(
                f"{_where(self.path, topic, self._count.get(topic, 0))}: non-finite value in {what}"
            )

    def _pose_due(self, t: float) -> bool:
        """The pose clock: a pose where floor((t - t0) * pose_hz) advances (`tick_mask`);
        every sample at pose_hz inf."""
        if self.pose_hz == math.inf:
            return True
        if self._pose_t0 is None:
            self._pose_t0 = t
        k = math.floor((t - self._pose_t0) * self.pose_hz)
        if k > self._pose_tick:
            self._pose_tick = k
            return True
        return False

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
        if self.binary:
            self._finite(topic, t + sum(v), "kinematics")
            data = cdr.KINEMATICS.pack([t, v[0:3], v[3:12], v[12:15], v[15:18], v[18]])
            self._emit(topic, "twin_msgs/msg/Kinematics", t, data, True)
            return
        msg = {
            "t": t,
            "position": v[0:3],
            "rotation": v[3:12],
            "velocity": v[12:15],
            "angular_velocity": v[15:18],
            "grasper": v[18],
        }
        self._emit(topic, "twin.Kinematics", t, orjson.dumps(msg), True)

    def raw(self, topic: str, t: float, data: bytes) -> None:
        """A message of one of the twin's topics already encoded (e.g. copied verbatim from
        another log, see `iter_payloads`), JSON or CDR: written as it is at time t, with the
        topic's time checks. The payload is not decoded: it must come from a log that
        `read_log` checked."""
        schema, strict = self._raw_schema(topic, data)
        self._emit(topic, schema, float(t), data, strict)

    def _raw_schema(self, topic: str, data: bytes) -> tuple[str, bool]:
        """The schema of a copied payload (its encoding's form of the topic's schema); one
        topic keeps one encoding."""
        schema, strict = _raw_topic(topic)
        if schema is None:
            raise LogError(f"{self.path}: {topic}: not a topic of the twin's logs")
        if _is_cdr(data):
            if schema not in S.BINARY:
                raise LogError(f"{self.path}: {topic}: carries JSON only, got CDR")
            schema = S.BINARY[schema]
        first = self._encoded.setdefault(topic, schema)
        if first != schema:
            raise LogError(
                f"{_where(self.path, topic, self._count.get(topic, 0))}: a {schema} message "
                f"on a {first} channel"
            )
        return schema, strict

    def raw_block(self, topic: str, ts: Sequence[float], datas: Sequence[bytes]) -> None:
        """`raw` for a run of messages of one topic in time order, checked and framed in
        a few numpy calls (`McapFile.messages`); the same bytes as `raw` message by message."""
        if not len(datas):
            return
        schema, strict = self._raw_schema(topic, datas[0])
        t = np.asarray(ts, dtype=float)
        step = np.diff(t, prepend=self._last_t.get(topic, -1.0))
        ok = bool(((t >= 0.0) & (t < math.inf) & ((step > 0) if strict else (step >= 0))).all())
        if (
            type(self)._emit is not LogWriter._emit  # a writer that sends messages elsewhere
            or not ok
            or any(_is_cdr(d) != (schema in S.JSON_NAME) for d in datas)  # mixed encodings
            or (strict and schema not in S.JSON_NAME and any(b"null" in d for d in datas))
        ):  # one by one, with raw()'s checks and errors (a JSON NaN, or a string with null)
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

    def envelope_margin(self, t: float, margin: float, rule: str, arm: str) -> None:
        """The envelope's margin at t (`EnvelopeSample.margin`: 1 far inside, 0 at the bound,
        < 0 violated) and the rule nearest its bound; plotted by viz/foxglove_layout.json."""
        t, margin = float(t), float(margin)
        if not math.isfinite(margin):
            raise LogError(
                f"{_where(self.path, ENVELOPE, self._count.get(ENVELOPE, 0))}: margin {margin}"
            )
        msg = {"t": t, "margin": margin, "rule": str(rule), "arm": str(arm)}
        self._emit(ENVELOPE, "twin.EnvelopeMargin", t, orjson.dumps(msg), False)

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
