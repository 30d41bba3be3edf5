"""The MCAP log reader: `read_log(path) -> Log`, every message checked.

Bad logs raise `LogError` naming the file, the topic and the message index (0-based, per
topic): not an MCAP file, a damaged container (twin/logs/container.py), no frames (neither
`/robot/joint_states` nor kinematics), a joint count that does not match the robot named in the
message, non-finite values, time going backwards, an unknown schema version, malformed messages.
A truncated file is read up to its last complete chunk with a `LogWarning` naming the file and
the last complete messages (`Log.truncated` is True).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from twin.logs import binary as B
from twin.logs import decode as D
from twin.logs import schemas as S
from twin.logs.container import Container, Payloads, check_schema
from twin.logs.topics import (
    ALARM,
    CONTEXT,
    ERROR,
    FAULTS,
    FORMAT_VERSION,
    GESTURE,
    JOINT_STATES,
    LABELS,
    LOG,
    META_NAME,
    SETPOINTS,
    TF,
    LogError,
    LogWarning,
    gc_paused,
    kinematics_topic,
    measured_pose_topic,
    schema_for_topic,
)
from twin.logs.topics import where as _where
from twin.types import ArmJoints, Kinematics, Trajectory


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
    payloads: dict[str, list[bytes]] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def rate_hz(self) -> float:
        """meta['rate_hz'] when given, else from the median frame step."""
        if self.meta.get("rate_hz") is not None:
            return float(self.meta["rate_hz"])
        return float(1.0 / np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    def alarm_starts(self) -> list[dict[str, Any]]:
        """The /monitor/alarm events that start an alarm: a replayed log (viz/loops/replay_loop.py)
        holds
        one message with event "start" when an alarm starts and one with "end" when it ends."""
        return [a for a in self.alarms if a.get("event") != "end"]

    def require_trajectory(self) -> Trajectory:
        """The joint trajectory; LogError when the log has no /robot/joint_states."""
        if self.trajectory is None:
            raise LogError(
                f"{self.path}: missing {JOINT_STATES} (this log has "
                f"{', '.join(self.topics) or 'no topics'})"
            )
        return self.trajectory


def _group(path: Path, scanner: Container) -> tuple[dict[str, Payloads], set[str]]:
    """The messages per topic, and the topics that carry CDR (their ROS 2 schema)."""
    by_channel = scanner.by_channel()
    out: dict[str, Payloads] = {}
    binary = set()
    for cid, ch in scanner.channels.items():
        if ch.topic in out:
            raise LogError(f"{path}: {ch.topic}: more than one channel with this topic")
        if check_schema(path, ch.topic, ch, scanner.schemas) in S.JSON_NAME:
            binary.add(ch.topic)
        out[ch.topic] = by_channel.get(cid) or Payloads()
    return out, binary


def _meta(path: Path, scanner: Container) -> tuple[dict[str, Any], dict[str, str]]:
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


def read_log(path: str | os.PathLike[str], *, keep_payloads: bool = False) -> Log:
    """Read and check a whole log (see the module docstring for the errors it raises).

    `keep_payloads` keeps the frame topics' message bytes in `Log.payloads` (topic -> list,
    one per frame), for copying them verbatim into another log without reading the file again.
    """
    with gc_paused():
        return _read_log(Path(path), keep_payloads)


def _epoch(path: Path, info: dict[str, str]) -> int:
    """The absolute time (ns) of t = 0; 0 in logs written before the epoch was recorded."""
    text = info.get("epoch_ns", "0")
    if not text.isdigit() or len(text) > 20:
        raise LogError(f"{path}: {META_NAME} epoch_ns {text!r} is not a whole number of ns")
    return int(text)


def _read_log(path: Path, keep_payloads: bool = False) -> Log:
    if not path.exists():
        raise LogError(f"{path}: no such file")
    scanner = Container(path, skip_topics=(TF,))  # /tf is not decoded: its chunks counted
    raw, binary = _group(path, scanner)
    if scanner.truncated:
        last = ", ".join(f"{k} {len(v)}" for k, v in raw.items() if v) or "none"
        warnings.warn(
            LogWarning(
                f"{path}: truncated ({scanner.problem}); read the complete messages only: {last}"
            ),
            stacklevel=2,
        )
    meta, info = _meta(path, scanner)
    epoch = _epoch(path, info)
    msgs = {  # /tf and the markers are for Foxglove only: counted, containers checked
        topic: D.decode(path, topic, d.tolist())
        for topic, d in raw.items()
        if len(d)
        and schema_for_topic(topic) not in (None, "foxglove.SceneUpdate")
        and topic != TF
        and topic not in binary
    }
    msgs |= {t: _Binary(raw[t]) for t in binary if len(raw[t]) and t != TF}
    topics = {topic: len(d) for topic, d in raw.items()}

    t_js, arms = _joints(path, msgs, JOINT_STATES) if JOINT_STATES in msgs else (None, {})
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
            labels[n] = D.project(frames, np.zeros(0), [], *_DEFAULTS[n])
            if n in ("gesture", "fault"):
                labels[n] = labels[n].astype(str)
    if t_js is not None:
        arms = _robot_data(path, msgs, arms, meta, frames, epoch)
    traj = Trajectory(frames, arms, meta=meta, **labels) if t_js is not None else None
    poses = {
        topic.split("/")[2]: _poses(path, topic, m, epoch)
        for topic, m in msgs.items()
        if schema_for_topic(topic) == "foxglove.PoseInFrame" and topic.endswith("/tool_pose")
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
        messages=_events(path, msgs, LOG, epoch),
        truncated=scanner.truncated,
        payloads=_frame_payloads(raw, t_js is not None, len(frames)) if keep_payloads else {},
        **labels,
    )


def _robot_data(path, msgs, arms, meta, frames, epoch) -> dict[str, ArmJoints]:
    """Per arm: `jaw_known` from meta["jaw_known"] and the robot's own poses and setpoints
    (real recordings; on the frame timeline, NaN where a frame has none)."""
    known = meta.get("jaw_known") if isinstance(meta.get("jaw_known"), dict) else {}
    setpoints = _joints(path, msgs, SETPOINTS) if SETPOINTS in msgs else None
    out = {}
    for arm, a in arms.items():
        extra: dict[str, Any] = {"jaw_known": bool(known.get(arm, True))}
        topic = measured_pose_topic(arm)
        if topic in msgs:
            t, T = _poses(path, topic, msgs[topic], epoch)
            extra["measured_pose"] = _on_frames(path, topic, frames, t, T)
        if setpoints is not None and arm in setpoints[1]:
            t, sp = setpoints[0], setpoints[1][arm].q
            extra["setpoint_q"] = _on_frames(path, SETPOINTS, frames, t, sp)
        out[arm] = replace(a, **extra)
    return out


def _on_frames(path: Path, topic: str, frames: np.ndarray, t: np.ndarray, x: np.ndarray):
    """Rows x at times t (a subset of the frames, 1 us tolerance) placed on the frames."""
    out = np.full((len(frames),) + x.shape[1:], np.nan)
    i = np.clip(np.searchsorted(frames, t - 1e-6), 0, max(len(frames) - 1, 0))
    bad = np.flatnonzero(np.abs(frames[i] - t) > 1e-6) if len(frames) else np.arange(len(t))
    if len(bad):
        raise LogError(f"{_where(path, topic, int(bad[0]))}: time {t[bad[0]]!r} is not a frame")
    out[i] = x
    return out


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
        topic.split("/")[2]: (
            B.kinematics(path, topic, m.p)
            if isinstance(m, _Binary)
            else D.kinematics(path, topic, m)
        )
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
        g = D.field(path, GESTURE, m, "gesture", (str,))
        out["gesture"] = D.project(frames, D.times(path, GESTURE, m, False), g, "", object)
    if ERROR in msgs:
        m = msgs[ERROR]
        t = D.times(path, ERROR, m, False)
        er = D.field(path, ERROR, m, "erroneous", (bool,))
        on = D.field(path, ERROR, m, "onset", (int, float), optional=True)
        on = [np.nan if v is None else float(v) for v in on]
        if not all(np.isfinite(on) | np.isnan(on)):
            i = int(np.argmax(np.isinf(on)))
            raise LogError(f"{_where(path, ERROR, i)}: non-finite onset")
        out["erroneous"] = D.project(frames, t, er, False, bool)
        out["error_onset"] = D.project(frames, t, on, np.nan, float)
    if FAULTS in msgs:
        m = msgs[FAULTS]
        out["fault"] = D.project(
            frames, D.times(path, FAULTS, m, False), D.fault_states(m, path), "", object
        )
    for n in ("gesture", "fault"):
        if out[n] is not None:
            out[n] = out[n].astype(str)
    return out


def _frame_payloads(raw: dict[str, Payloads], joints: bool, n: int) -> dict[str, list[bytes]]:
    """The message bytes of the frame topics, one per frame (a truncated log's extra
    kinematics messages of one arm dropped)."""
    if joints:
        return {JOINT_STATES: raw[JOINT_STATES].tolist()}
    return {k: v.tolist()[:n] for k, v in raw.items() if schema_for_topic(k) == "twin.Kinematics"}


class _Binary:
    """A CDR topic's messages, decoded in bulk by twin/logs/binary.py (`msgs` holds the JSON
    topics' decoded dicts and these side by side)."""

    def __init__(self, p: Payloads) -> None:
        self.p = p

    def __len__(self) -> int:
        return len(self.p)

    def __getitem__(self, k: slice) -> _Binary:  # a truncated log's kinematics cut to n
        rows = self.p.tolist()[k]
        out = Payloads()
        buf = np.frombuffer(b"".join(rows) + bytes(8), np.uint8)
        lengths = np.array([len(r) for r in rows], np.int64)
        out.add(buf, np.cumsum(lengths) - lengths, lengths)
        return _Binary(out)


def _joints(path: Path, msgs: dict, topic: str) -> tuple[np.ndarray, dict[str, ArmJoints]]:
    m = msgs[topic]
    return (
        B.joint_states(path, topic, m.p)
        if isinstance(m, _Binary)
        else D.joint_states(path, m, topic)
    )


def _poses(path: Path, topic: str, m, epoch: int) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(m, _Binary):
        return B.tool_poses(path, topic, m.p, epoch)
    return D.tool_poses(path, topic, m, epoch)


def _events(
    path: Path, msgs: dict[str, list[dict]], topic: str, epoch_ns: int = 0
) -> list[dict[str, Any]]:
    m = msgs.get(topic, [])
    t = D.times(path, topic, m, False, epoch_ns)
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
        D.fault_states(m, path)  # type checks
    return m
