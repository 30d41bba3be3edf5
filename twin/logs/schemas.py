"""JSON Schemas of the twin's MCAP topics, with their versions (see docs/logs.md).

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
ID_PREFIX = "urn:surgical-twin:"
# Versions this code writes and reads; bump one when its layout changes incompatibly.
VERSIONS: dict[str, int] = {
    "twin.JointStates": 1,
    "twin.Kinematics": 1,
    "twin.Gesture": 1,
    "twin.ErrorLabel": 1,
    "twin.Fault": 1,
    "twin.Context": 1,
    "twin.Alarm": 1,
    "foxglove.PoseInFrame": 1,
    "foxglove.Log": 1,
    "foxglove.FrameTransforms": 1,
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
