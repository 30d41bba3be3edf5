"""The twin's MCAP logs: topic names and errors, the writer, the reader (see docs/logs.md).

topics.py     topic and schema names, LogError / LogWarning, time stamps
schemas.py    versioned JSON Schemas of the topics (twin.* and foxglove.*)
writer.py     LogWriter (streaming, one call per message)
container.py  MCAP records on the mcap library, lengths checked; iter_payloads
decode.py     per-topic payload checks
reader.py     read_log -> Log
trajectory.py write_trajectory (a Trajectory and its labels as one log)
"""

from twin.logs.container import iter_payloads
from twin.logs.reader import Log, read_log
from twin.logs.topics import (
    ALARM,
    CONTEXT,
    ERROR,
    FAULTS,
    GESTURE,
    JOINT_STATES,
    LABELS,
    LOG,
    SIM_EPOCH_NS,
    TF,
    LogError,
    LogWarning,
    kinematics_topic,
    schema_for_topic,
    tool_pose_topic,
)
from twin.logs.trajectory import write_trajectory
from twin.logs.writer import POSE_HZ, LogWriter

__all__ = [
    "ALARM",
    "CONTEXT",
    "ERROR",
    "FAULTS",
    "GESTURE",
    "JOINT_STATES",
    "LABELS",
    "LOG",
    "POSE_HZ",
    "SIM_EPOCH_NS",
    "TF",
    "Log",
    "LogError",
    "LogWarning",
    "LogWriter",
    "iter_payloads",
    "kinematics_topic",
    "read_log",
    "schema_for_topic",
    "tool_pose_topic",
    "write_trajectory",
]
