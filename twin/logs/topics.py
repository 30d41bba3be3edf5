"""Names shared by the log writer and reader: topics, their schemas, errors, time stamps.

Simulated logs have no wall clock: their sample time `t` (s) counts from 0 and the MCAP log
time and every Foxglove `timestamp` are `SIM_EPOCH_NS + round(t * 1e9)`, a fixed documented
epoch (2020-01-01T00:00:00Z), so that Foxglove shows a sensible date and the same input gives
the same bytes. Logs from real recordings keep their absolute time in `meta["epoch_ns"]`,
which replaces the default epoch.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from robots.errors import InputError

JOINT_STATES = "/robot/joint_states"
SETPOINTS = "/robot/setpoint_joint_states"  # the robot's own joint setpoints (real arms)
GESTURE = "/labels/gesture"
ERROR = "/labels/error"
FAULTS = "/faults"
CONTEXT = "/monitor/context"
ENVELOPE = "/monitor/envelope"  # the envelope margin (a display rate, for plots)
ALARM = "/monitor/alarm"
LOG = "/monitor/log"
TF = "/tf"
META_NAME = "twin.meta"
FORMAT_VERSION = 1
LIBRARY = "surgical-twin twin.logs/1"  # fixed: the same input gives the same bytes
CHUNK_SIZE = 256 * 1024
COMPRESSION = "zstd"  # see benchmarks/bench_mcap.py for none/lz4/zstd numbers
LABELS = ("gesture", "erroneous", "error_onset", "fault")
SIM_EPOCH_NS = 1_577_836_800_000_000_000  # 2020-01-01T00:00:00Z: t = 0 of a simulated log
LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}


class LogError(InputError):
    """A log that cannot be written or read; the message names file, topic and message index."""


class LogWarning(UserWarning):
    """Something a reader should know about a log it still reads (e.g. a truncated file)."""


def kinematics_topic(arm: str) -> str:
    return f"/robot/{arm}/kinematics"


def tool_pose_topic(arm: str) -> str:
    return f"/robot/{arm}/tool_pose"


def measured_pose_topic(arm: str) -> str:
    """The robot's own tool pose (e.g. dVRK measured_cp), in frame '<arm>_robot_base'."""
    return f"/robot/{arm}/measured_pose"


def robot_description_topic(arm: str) -> str:
    """The arm's URDF (std_msgs/msg/String, once, link names prefixed '<arm>/')."""
    return f"/robot/{arm}/robot_description"


def scene_topic(arm: str) -> str:
    """The arm's alarm marker (foxglove.SceneUpdate at the tool tip, coloured by state)."""
    return f"/monitor/{arm}/scene"


def schema_for_topic(topic: str) -> str | None:
    """The schema name a known topic must carry (None for topics this module does not read)."""
    fixed = {
        JOINT_STATES: "twin.JointStates",
        SETPOINTS: "twin.JointStates",
        GESTURE: "twin.Gesture",
        ERROR: "twin.ErrorLabel",
        FAULTS: "twin.Fault",
        CONTEXT: "twin.Context",
        ENVELOPE: "twin.EnvelopeMargin",
        ALARM: "twin.Alarm",
        LOG: "foxglove.Log",
        TF: "foxglove.FrameTransforms",
    }
    if topic in fixed:
        return fixed[topic]
    parts = topic.split("/")
    if len(parts) == 4 and parts[1] == "monitor" and parts[2] and parts[3] == "scene":
        return "foxglove.SceneUpdate"
    if len(parts) == 4 and parts[1] == "robot" and parts[2]:
        return {
            "kinematics": "twin.Kinematics",
            "tool_pose": "foxglove.PoseInFrame",
            "measured_pose": "foxglove.PoseInFrame",
        }.get(parts[3])
    return None


def where(path: Path | str, topic: str, index: int) -> str:
    return f"{path}: {topic} message {index}"


def stamp(t: float, epoch_ns: int = SIM_EPOCH_NS) -> dict[str, int]:
    """A Foxglove time {sec, nsec} of sample time t (s) after `epoch_ns`."""
    ns = epoch_ns + round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


@contextmanager
def gc_paused() -> Iterator[None]:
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
