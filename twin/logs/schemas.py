"""Schemas of the twin's MCAP topics, with their versions (see docs/logs.md): JSON Schemas
for every topic, and ROS 2 message definitions (`ros2msg`, CDR messages) for the high-rate
ones (joint states, kinematics, tool poses, /tf; `BINARY`).

Every schema carries its version in the JSON Schema "$id" (`urn:surgical-twin:<name>:<n>`), so
a reader can refuse a version it does not know. Foxglove well-known names (`foxglove.*`) keep
Foxglove's field layout (checked against foxglove-sdk's own schema definitions in
tests/test_foxglove.py), so a log opens in Foxglove as it is.
"""

from __future__ import annotations

import re
from typing import Any

import orjson

ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
ROS2MSG, CDR = "ros2msg", "cdr"  # the binary topics' schema and message encodings
ID_PREFIX = "urn:surgical-twin:"
# Versions this code writes and reads; bump one when its layout changes incompatibly.
VERSIONS: dict[str, int] = {
    "twin.JointStates": 1,
    "twin.Kinematics": 1,
    "twin.Gesture": 1,
    "twin.ErrorLabel": 1,
    "twin.Fault": 1,
    "twin.Context": 1,
    "twin.EnvelopeMargin": 1,
    "twin.Alarm": 1,
    "foxglove.PoseInFrame": 1,
    "foxglove.Log": 1,
    "foxglove.FrameTransforms": 1,
    "foxglove.SceneUpdate": 1,
}

_NUM = {"type": "number"}
_STR = {"type": "string"}
_T = {"type": "number", "description": "sample time in seconds (exact float64)"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}


def _vec(n: int, what: str) -> dict[str, Any]:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n, "description": what}


def _xyz(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {k: _NUM for k in names}, "required": list(names)}


_POSITION = {**_xyz("x", "y", "z"), "title": "foxglove.Vector3"}
_ORIENTATION = {**_xyz("x", "y", "z", "w"), "title": "foxglove.Quaternion"}
_TRANSFORM = {
    "type": "object",
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": _STR,
        "child_frame_id": _STR,
        "translation": _POSITION,
        "rotation": _ORIENTATION,
    },
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}

_BODIES: dict[str, dict[str, Any]] = {
    "twin.JointStates": {
        "description": "Joint positions of all arms at one sample time",
        "properties": {
            "t": _T,
            "arms": {
                "type": "object",
                "description": "per arm ('left'/'right'): robot model, joints, jaw",
                "additionalProperties": {
                    "type": "object",
                    "properties": {
                        "robot": {**_STR, "description": "robot model name, robots.load()"},
                        "position": {
                            "type": "array",
                            "items": _NUM,
                            "description": "arm joints in robot order (rad; prismatic m)",
                        },
                        "jaw": {**_NUM, "description": "grasper opening (rad)"},
                    },
                    "required": ["robot", "position", "jaw"],
                },
            },
        },
        "required": ["t", "arms"],
    },
    "twin.Kinematics": {
        "description": "The 19 JIGSAWS kinematic variables of one arm, in its base frame",
        "properties": {
            "t": _T,
            "position": _vec(3, "tool tip position (m)"),
            "rotation": _vec(9, "tool rotation matrix, row-major"),
            "velocity": _vec(3, "linear velocity (m/s)"),
            "angular_velocity": _vec(3, "angular velocity (rad/s)"),
            "grasper": {**_NUM, "description": "grasper angle (rad)"},
        },
        "required": ["t", "position", "rotation", "velocity", "angular_velocity", "grasper"],
    },
    "twin.Gesture": {
        "description": "Gesture label from this time on ('' = unlabelled)",
        "properties": {
            "t": _T,
            "gesture": {**_STR, "description": "G1..G15 or ''"},
            "source": {**_STR, "description": "'truth' for ground-truth labels"},
        },
        "required": ["t", "gesture", "source"],
    },
    "twin.ErrorLabel": {
        "description": "Error label from this time on",
        "properties": {
            "t": _T,
            "erroneous": {"type": "boolean"},
            "onset": {"type": ["number", "null"], "description": "error onset time (s)"},
        },
        "required": ["t", "erroneous", "onset"],
    },
    "twin.Fault": {
        "description": "An injected fault turning on or off",
        "properties": {
            "t": _T,
            "scenario_id": _STR,
            "target": {**_STR, "description": "what the fault acts on, e.g. a joint"},
            "value": {"description": "fault magnitude or parameters (any JSON)"},
            "active": {"type": "boolean"},
            "arm": _STR,
        },
        "required": ["t", "scenario_id", "target", "value", "active", "arm"],
    },
    "twin.Context": {
        "description": "Estimated surgical context",
        "properties": {
            "t": _T,
            "gesture": _STR,
            "posterior": {"type": "object", "additionalProperties": _NUM},
            "p_unsafe": {**_NUM, "description": "detector probability of unsafe (optional)"},
        },
        "required": ["t", "gesture", "posterior"],
    },
    "twin.EnvelopeMargin": {
        "description": (
            "The safety envelope's margin: the smallest normalised distance of any enabled "
            "rule to its bound (1: far inside, 0: at the bound, < 0: violated)"
        ),
        "properties": {
            "t": _T,
            "margin": _NUM,
            "rule": {**_STR, "description": "the rule nearest its bound, e.g. jaw_angle[...]"},
            "arm": _STR,
        },
        "required": ["t", "margin", "rule", "arm"],
    },
    "twin.Alarm": {
        "description": "A monitor alarm event (further keys allowed)",
        "properties": {
            "t": _T,
            "start": {**_NUM, "description": "alarm start time (s)"},
            "gesture": _STR,
            "source": {**_STR, "description": "'envelope' or 'learned'"},
            "reason": _STR,
            "score": _NUM,
        },
        "required": ["t"],
    },
    "foxglove.PoseInFrame": {
        "description": "A timestamped pose in a named coordinate frame",
        "properties": {
            "timestamp": _TIME,
            "frame_id": _STR,
            "pose": {
                "type": "object",
                "title": "foxglove.Pose",
                "properties": {"position": _POSITION, "orientation": _ORIENTATION},
                "required": ["position", "orientation"],
            },
        },
        "required": ["timestamp", "frame_id", "pose"],
    },
    "foxglove.Log": {
        "description": "A log message",
        "properties": {
            "timestamp": _TIME,
            "level": {
                "type": "integer",
                "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL",
                "enum": [0, 1, 2, 3, 4, 5],
            },
            "message": _STR,
            "name": _STR,
            "file": _STR,
            "line": {"type": "integer", "minimum": 0},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    },
    "foxglove.SceneUpdate": {
        "description": "An update to the entities in a 3D scene (the twin: one marker per arm)",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "title": "foxglove.SceneEntity",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": _STR,
                        "id": _STR,
                        "lifetime": {**_TIME, "title": "duration"},
                        "frame_locked": {"type": "boolean"},
                        "metadata": {"type": "array", "items": {"type": "object"}},
                        **{
                            k: {"type": "array", "items": {"type": "object"}}
                            for k in ("arrows", "cubes", "spheres", "cylinders", "lines")
                            + ("triangles", "texts", "models")
                        },
                    },
                    "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked"]
                    + ["metadata", "arrows", "cubes", "spheres", "cylinders", "lines"]
                    + ["triangles", "texts", "models"],
                },
            },
        },
        "required": ["deletions", "entities"],
    },
    "foxglove.FrameTransforms": {
        "description": "An array of FrameTransform messages",
        "properties": {"transforms": {"type": "array", "items": _TRANSFORM}},
        "required": ["transforms"],
    },
}


def schema_id(name: str, version: int | None = None) -> str:
    return f"{ID_PREFIX}{name}:{VERSIONS[name] if version is None else version}"


def schema_bytes(name: str, version: int | None = None) -> bytes:
    """The JSON Schema text of `name` (deterministic bytes)."""
    body = _BODIES[name]
    doc = {"$id": schema_id(name, version), "title": name, "type": "object", **body}
    return orjson.dumps(doc)


_ID_RE = re.compile(r"^urn:surgical-twin:(?P<name>[\w.]+):(?P<version>\d+)$")


def schema_version(name: str, data: bytes) -> int | None:
    """The version a stored schema declares; None when it declares none we can parse.

    Foxglove schemas written by other tools carry no version: they count as version 1, since
    Foxglove's layouts only ever grow.
    """
    try:
        doc = orjson.loads(data) if data else {}
    except orjson.JSONDecodeError:
        return None
    m = _ID_RE.match(str(doc.get("$id", ""))) if isinstance(doc, dict) else None
    if m and m["name"] == name:
        return int(m["version"])
    return 1 if name.startswith("foxglove.") and not m else None


# ---------------------------------------------------------------- ROS 2 message definitions

# The JSON schema name -> its ROS 2 (CDR) form: Foxglove's own ROS 2 schemas where one fits
# (foxglove_msgs, field for field the JSON layout), twin_msgs for the twin's.
BINARY: dict[str, str] = {
    "twin.JointStates": "twin_msgs/msg/JointStates",
    "twin.Kinematics": "twin_msgs/msg/Kinematics",
    "foxglove.PoseInFrame": "foxglove_msgs/msg/PoseInFrame",
    "foxglove.FrameTransforms": "foxglove_msgs/msg/FrameTransforms",
}
JSON_NAME = {v: k for k, v in BINARY.items()}
_SEP = "=" * 80
_TIME_MSG = "int32 sec\nuint32 nanosec\n"
_DEPS = {
    "builtin_interfaces/Time": _TIME_MSG,
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "twin_msgs/ArmJoints": (
        "string arm  # 'left' / 'right'\n"
        "string robot  # robot model name, robots.load()\n"
        "float64[] position  # arm joints in robot order (rad; prismatic m)\n"
        "float64 jaw  # grasper opening (rad)\n"
    ),
    "foxglove_msgs/FrameTransform": (
        "builtin_interfaces/Time timestamp\nstring parent_frame_id\nstring child_frame_id\n"
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    ),
}
_MSGS: dict[str, tuple[str, list[str]]] = {  # name -> (definition, its dependencies)
    "twin_msgs/msg/JointStates": (
        "# Joint positions of all arms at one sample time\n"
        "float64 t  # sample time in seconds (exact float64)\n"
        "twin_msgs/ArmJoints[] arms\n",
        ["twin_msgs/ArmJoints"],
    ),
    "twin_msgs/msg/Kinematics": (
        "# The 19 JIGSAWS kinematic variables of one arm, in its base frame\n"
        "float64 t  # sample time in seconds (exact float64)\n"
        "float64[3] position  # tool tip position (m)\n"
        "float64[9] rotation  # tool rotation matrix, row-major\n"
        "float64[3] velocity  # linear velocity (m/s)\n"
        "float64[3] angular_velocity  # angular velocity (rad/s)\n"
        "float64 grasper  # grasper angle (rad)\n",
        [],
    ),
    "foxglove_msgs/msg/PoseInFrame": (
        "builtin_interfaces/Time timestamp\nstring frame_id\ngeometry_msgs/Pose pose\n",
        [
            "builtin_interfaces/Time",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Quaternion",
        ],
    ),  # fmt: skip
    "foxglove_msgs/msg/FrameTransforms": (
        "foxglove_msgs/FrameTransform[] transforms\n",
        [
            "foxglove_msgs/FrameTransform",
            "builtin_interfaces/Time",
            "geometry_msgs/Vector3",
            "geometry_msgs/Quaternion",
        ],
    ),  # fmt: skip
    "std_msgs/msg/String": ("string data\n", []),  # the URDF on /robot/<arm>/robot_description
}


def ros2msg_bytes(name: str) -> bytes:
    """The concatenated ROS 2 message definition of `name` (the MCAP `ros2msg` form: the
    type, then each dependency after a line of '=' and `MSG: pkg/Type`); the twin's own
    types start with their version comment."""
    text, deps = _MSGS[name]
    if name.startswith("twin_msgs/"):
        text = f"# {schema_id(JSON_NAME[name])}\n{text}"
    parts = [text] + [f"{_SEP}\nMSG: {d}\n{_DEPS[d]}" for d in deps]
    return "".join(parts).encode()


def schema_record(name: str) -> tuple[str, bytes, str]:
    """(schema encoding, schema data, message encoding) of a JSON or ROS 2 schema name."""
    if name in _MSGS:
        return ROS2MSG, ros2msg_bytes(name), CDR
    return ENCODING, schema_bytes(name), MESSAGE_ENCODING


def ros2msg_version(name: str, data: bytes) -> int | None:
    """The version a stored ros2msg schema declares (twin_msgs: its first comment line;
    foxglove_msgs: 1, Foxglove's layouts only grow)."""
    if name.startswith("foxglove_msgs/"):
        return 1
    m = _ID_RE.match(data.split(b"\n", 1)[0].decode(errors="replace").removeprefix("# "))
    return int(m["version"]) if m and m["name"] == JSON_NAME.get(name) else None
