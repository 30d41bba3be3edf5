"""`twin replay --foxglove` and `twin monitor --foxglove`: the live replay or the monitored
stream over Foxglove's WebSocket protocol (foxglove-sdk).

The messages are the ones the replay writes to MCAP (`viz.loops.outputs.ReplayWriter`): a
`FoxgloveSink` is a `twin.logs.LogWriter` whose messages go to a foxglove-sdk WebSocket server
on 127.0.0.1 instead of a file, with the same topics and JSON schemas (foxglove.FrameTransforms
on /tf, foxglove.PoseInFrame tool poses, twin.JointStates, twin.Context with p_unsafe,
twin.Alarm, foxglove.Log alarm lines), so viz/foxglove_layout.json works for both. Channels
are advertised when the server starts. `Writers` fans one replay (or live stream) out to
several writers (--out and --foxglove together).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import foxglove

from robots.errors import InputError
from twin.logs import schemas as S
from twin.logs.cdr import HEADER
from twin.logs.topics import (
    ALARM,
    CONTEXT,
    ENVELOPE,
    JOINT_STATES,
    LOG,
    SIM_EPOCH_NS,
    TF,
    kinematics_topic,
    robot_description_topic,
    scene_topic,
    tool_pose_topic,
)
from twin.logs.writer import LogWriter
from viz.loops.live_loop import LiveWriter
from viz.loops.outputs import ReplayWriter
from viz.loops.ws_proxy import SubprotocolRelay

HOST = "127.0.0.1"  # never another interface


class FoxgloveSink(LogWriter):
    """A LogWriter that publishes on a Foxglove WebSocket server (no file, no time checks
    beyond the writer's message building)."""

    def __init__(self, port: int, meta: Mapping[str, Any], topics: Iterable[tuple[str, str]]):
        # the LogWriter state its message builders use (no file is opened)
        self.path = Path(f"ws://{HOST}:{port}")
        self.epoch_ns = int(meta.get("epoch_ns", SIM_EPOCH_NS))
        self._init_builders(meta, "cdr", None)
        self._ctx = foxglove.Context()
        self._latched: dict[str, tuple[str, bytes]] = {}  # the URDFs, sent again each second
        self._relatched = -math.inf
        self.server = None
        try:  # the SDK server on a free loopback port, the relay on the one asked for
            self.server = foxglove.start_server(
                name="surgical-twin replay", host=HOST, port=0, context=self._ctx
            )
            self.relay = SubprotocolRelay(HOST, port, self.server.port)
        except Exception as exc:  # a port in use
            if self.server is not None:
                self.server.stop()
            raise InputError(f"--foxglove {port}: cannot serve there ({exc})") from None
        self._ch: dict[str, foxglove.Channel] = {}
        for topic, schema in topics:
            self._channel_for(topic, schema)

    @property
    def port(self) -> int:
        """The public port (the relay's: both subprotocol names are accepted there)."""
        return self.relay.port

    def _channel_for(self, topic: str, schema: str) -> foxglove.Channel:
        ch = self._ch.get(topic)
        if ch is None:
            encoding, data, message_encoding = S.schema_record(schema)
            sch = foxglove.Schema(name=schema, encoding=encoding, data=data)
            ch = foxglove.Channel(
                topic, schema=sch, message_encoding=message_encoding, context=self._ctx
            )
            self._ch[topic] = ch
        return ch

    def _emit(self, topic: str, schema: str, t: float, data: bytes, strict: bool) -> None:
        if self._closed or not math.isfinite(t):
            return
        if topic.endswith("/robot_description"):  # latched: a late client gets it too
            self._latched[topic] = (schema, data)
        elif self._latched and t >= self._relatched + 1.0:
            self._relatched = t
            for tp, (sc, d) in self._latched.items():
                self._channel_for(tp, sc).log(d, log_time=self.epoch_ns + round(t * 1e9))
        self._channel_for(topic, schema).log(data, log_time=self.epoch_ns + round(t * 1e9))
        self._count[topic] = self._count.get(topic, 0) + 1

    def _attach(self, name: str, media_type: str, data: bytes, t: float) -> None:
        """No file to attach the URDF to: it goes on /robot/<arm>/robot_description only."""

    def close(self) -> None:
        """Stop the server (clients are disconnected, the port is freed)."""
        if not self._closed:
            self._closed = True
            self.relay.close()
            self.server.stop()


def live_topics(source: Any) -> list[tuple[str, str]]:
    """The channels advertised from the start: frames, tool poses, /tf, context, alarms."""
    kept = source.log.payloads
    first = next((v[0] for v in kept.values() if v), b"") if kept else b""
    cdr = first[:4] == HEADER  # the input frames are copied: their encoding
    frames = (
        [(JOINT_STATES, "twin_msgs/msg/JointStates" if cdr else "twin.JointStates")]
        if source.joints
        else [
            (kinematics_topic(a), "twin_msgs/msg/Kinematics" if cdr else "twin.Kinematics")
            for a in source.arms
        ]
    )
    return frames + output_topics(source.arms)


def output_topics(arms: Iterable[str]) -> list[tuple[str, str]]:
    """The monitor's output channels: tool poses, /tf, URDFs, markers, context, alarms."""
    poses = [(tool_pose_topic(a), "foxglove_msgs/msg/PoseInFrame") for a in arms]
    fixed = [
        (TF, "foxglove_msgs/msg/FrameTransforms"),
        *[(robot_description_topic(a), "std_msgs/msg/String") for a in arms],
        *[(scene_topic(a), "foxglove.SceneUpdate") for a in arms],
        (CONTEXT, "twin.Context"),
        (ENVELOPE, "twin.EnvelopeMargin"),
        (ALARM, "twin.Alarm"),
        (LOG, "foxglove.Log"),
    ]
    return poses + fixed


class FoxgloveReplayWriter(ReplayWriter):
    """The replay's output, live on a Foxglove WebSocket server on 127.0.0.1:port."""

    def __init__(self, port: int, source: Any, monitor: Any, pose_rate_hz: float | None):
        self._port = port
        super().__init__(Path(f"foxglove-ws-{port}"), source, monitor, pose_rate_hz)
        self.path = None  # no file holds this output

    def _log_writer(self, path, meta: dict, labels: list[str], info: dict) -> FoxgloveSink:
        return FoxgloveSink(self._port, meta, live_topics(self.source))

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.w.port}"


def live_sink(port: int, source: Any) -> FoxgloveSink:
    """`twin monitor --foxglove`: the server, serving from before the first sample (the
    stream's epoch is set when it arrives, `FoxgloveLiveWriter`)."""
    topics = [(JOINT_STATES, "twin_msgs/msg/JointStates"), *output_topics(source.arms)]
    return FoxgloveSink(port, dict(source.meta), topics)


class FoxgloveLiveWriter(LiveWriter):
    """The live monitor's output on a `live_sink` server (the file writer's messages)."""

    def __init__(self, sink: FoxgloveSink, source: Any, monitor: Any, pose_rate_hz=100.0):
        self._sink = sink
        super().__init__(sink.path, source, monitor, pose_rate_hz)
        self.path = None  # no file holds this output

    def _log_writer(self, path, meta: dict, labels: list[str], info: dict) -> FoxgloveSink:
        self._sink.epoch_ns = int(meta.get("epoch_ns", self._sink.epoch_ns))  # the stream's
        return self._sink


class Writers:
    """Several replay writers as one (what `Replay` calls on its writer)."""

    def __init__(self, *writers: ReplayWriter) -> None:
        self.writers = writers
        self.path = writers[0].path

    @property
    def last_t(self) -> float:
        return self.writers[0].last_t

    def sample(self, *args: Any, **kw: Any) -> bool:
        return any([w.sample(*args, **kw) for w in self.writers])

    def watch(self, stream: Any) -> None:
        for w in self.writers:
            w.watch(stream)

    def alarm(self, *args: Any) -> None:
        for w in self.writers:
            w.alarm(*args)

    def note(self, *args: Any) -> None:
        for w in self.writers:
            w.note(*args)

    def close(self) -> None:
        for w in self.writers:
            w.close()
