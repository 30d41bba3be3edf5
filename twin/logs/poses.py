"""The pose topics of the log writer: tool poses, the robot's links on /tf, the URDF (a mixin
of `LogWriter`, twin/logs/writer.py, which holds the channels, checks and encodings).

Every tool pose goes out twice, as a PoseInFrame on /robot/<arm>/tool_pose and on /tf
(world -> <arm>_base -> <arm>_tool); `robot_pose` (from the joints) adds every URDF link
(twin/logs/robot_frames.py) so that Foxglove's 3D panel draws the arm from the log alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import orjson
import pinocchio as pin

import robots as robot_models
from twin.logs import cdr
from twin.logs.robot_frames import LinkFK, link_tree
from twin.logs.topics import (
    SETPOINTS,
    TF,
    LogError,
    measured_pose_topic,
    robot_description_topic,
    scene_topic,
    stamp,
    tool_pose_topic,
)
from twin.logs.topics import where as _where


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


def _xyz(d: Mapping[str, float], keys: str = "xyz") -> list[float]:
    return [d[k] for k in keys]


MARKER_COLORS = {  # r, g, b, a of the arm marker per state
    "ok": (0.2, 0.8, 0.3, 0.8),
    "alarm": (0.95, 0.15, 0.1, 0.95),
    "stalled": (1.0, 0.65, 0.0, 0.95),
}
PATH_COLOR = (0.85, 0.85, 0.85, 0.7)  # the tool path's line


class PoseTopics:
    """The pose-writing methods of `LogWriter` (see the module doc)."""

    # provided by LogWriter
    path: Any
    epoch_ns: int
    binary: bool
    _bases: dict
    _count: dict
    _fk: dict
    _described: set
    _w: Any
    _emit: Any
    _layout: Any
    _finite: Any
    _joints: Any

    def tool_pose(self, t: float, arm: str, T: Any) -> None:
        """One /robot/<arm>/tool_pose (foxglove.PoseInFrame in frame '<arm>_base') and the
        matching /tf (foxglove.FrameTransforms: world -> <arm>_base -> <arm>_tool)."""
        T = np.asarray(T, dtype=float)
        self._tool_pose(float(t), arm, T[:3, 3].tolist(), T[:3, :3].reshape(9).tolist())

    def _tool_pose(self, t: float, arm: str, p: list[float], rot: list[float]) -> None:
        """tool_pose from the position (3) and the row-major rotation (9) as Python floats."""
        self._pose(tool_pose_topic(arm), f"{arm}_base", t, p, list(_quat(*rot)))
        base = self._bases.get(arm, _IDENTITY)
        self._frames(
            t,
            [("world", f"{arm}_base"), (f"{arm}_base", f"{arm}_tool")],
            [_xyz(base["position"]), p],
            [_xyz(base["orientation"], "xyzw"), list(_quat(*rot))],
        )

    def _pose(self, topic: str, frame: str, t: float, p: list[float], q: list[float]) -> None:
        """One PoseInFrame (position, quaternion x y z w) in `frame`."""
        if not math.isfinite(t):
            raise LogError(f"{_where(self.path, topic, self._count.get(topic, 0))}: time {t}")
        ns = self.epoch_ns + round(t * 1e9)
        if self.binary:
            self._finite(topic, sum(p) + sum(q), "pose")
            lay = self._layout(topic, (frame,), lambda k: cdr.pose_in_frame(k[0]), True)
            data = lay.pack([ns // 1_000_000_000, ns % 1_000_000_000, p, q])
            self._emit(topic, "foxglove_msgs/msg/PoseInFrame", t, data, True)
            return
        pose = {
            "position": dict(zip("xyz", p, strict=True)),
            "orientation": dict(zip("xyzw", q, strict=True)),
        }
        msg = {"timestamp": stamp(t, self.epoch_ns), "frame_id": frame, "pose": pose}
        self._emit(topic, "foxglove.PoseInFrame", t, orjson.dumps(msg), True)

    def _frames(self, t: float, pairs: list, ps: list, qs: list) -> None:
        """One /tf message: (parent, child) transforms with their translations and rotations."""
        if not math.isfinite(t):
            raise LogError(f"{_where(self.path, TF, self._count.get(TF, 0))}: time {t}")
        ns = self.epoch_ns + round(t * 1e9)
        sec, nsec = ns // 1_000_000_000, ns % 1_000_000_000
        if self.binary:
            lay = self._layout(TF, tuple(pairs), cdr.frame_transforms, False)
            vals: list = []
            for p, q in zip(ps, qs, strict=True):
                vals += (sec, nsec, p, q)
            self._emit(TF, "foxglove_msgs/msg/FrameTransforms", t, lay.pack(vals), False)
            return
        ts = {"sec": sec, "nsec": nsec}
        tf = {
            "transforms": [
                {
                    "timestamp": ts,
                    "parent_frame_id": a,
                    "child_frame_id": b,
                    "translation": dict(zip("xyz", p, strict=True)),
                    "rotation": dict(zip("xyzw", q, strict=True)),
                }
                for (a, b), p, q in zip(pairs, ps, qs, strict=True)
            ]
        }
        self._emit(TF, "foxglove.FrameTransforms", t, orjson.dumps(tf), False)

    def robot_pose(self, t: float, arm: str, robot: str, q: Any, jaw: float = 0.0) -> None:
        """The arm drawn from its joints: /robot/<arm>/tool_pose and one /tf message with
        every link (twin/logs/robot_frames.py) from the twin's FK; the URDF goes out first
        (`robot_description`). A robot without a URDF gets the tool pose only."""
        fk = self._link_fk(arm, robot)
        if fk is None:
            self.tool_pose(t, arm, robot_models.load(robot).tool_pose(np.asarray(q, float), jaw))
            return
        links, tool = fk.one(np.asarray(q, float), float(jaw))
        base = self._bases.get(arm, _IDENTITY)
        p_tool = tool.translation.tolist()
        q_tool = list(_quat(*tool.rotation.ravel().tolist()))  # as the block path's `quats`
        ps = [_xyz(base["position"]), [0.0, 0.0, 0.0]]
        qs = [_xyz(base["orientation"], "xyzw"), [0.0, 0.0, 0.0, 1.0]]
        for M in links:
            ps.append(M.translation.tolist())
            qs.append(pin.Quaternion(M.rotation).coeffs().tolist())  # x, y, z, w
        ps.append(p_tool)
        qs.append(q_tool)
        t = float(t)
        self._pose(tool_pose_topic(arm), f"{arm}_base", t, p_tool, q_tool)
        self._frames(t, fk.tree.pairs(arm), ps, qs)

    def _link_fk(self, arm: str, robot: str) -> LinkFK | None:
        key = (arm, robot)
        if key not in self._fk:
            tree = link_tree(robot)
            self._fk[key] = LinkFK(robot_models.load(robot), tree) if tree else None
        fk = self._fk[key]
        if fk is not None and arm not in self._described:
            self.robot_description(arm, robot)
        return fk

    def robot_description(self, arm: str, robot: str, t: float | None = None) -> None:
        """The arm's URDF, link names prefixed '<arm>/': an MCAP attachment '<arm>.urdf' and
        one std_msgs/msg/String message on /robot/<arm>/robot_description (at t, default the
        epoch: it applies to the whole log), for Foxglove's 3D panel."""
        tree = link_tree(robot)
        if tree is None or arm in self._described:
            return
        self._described.add(arm)
        text = tree.prefixed_urdf(arm)
        t = 0.0 if t is None else float(t)
        self._attach(f"{arm}.urdf", "application/xml", text.encode(), t)
        data = cdr.Layout().string(text).done().template
        self._emit(robot_description_topic(arm), "std_msgs/msg/String", t, data, False)

    def _attach(self, name: str, media_type: str, data: bytes, t: float) -> None:
        self._w.attachment(name, media_type, data, self.epoch_ns + round(t * 1e9))

    def kinematics_pose(self, t: float, arm: str, vec19: Any) -> None:
        """The tool pose (and /tf) held by one kinematics sample: position and row-major
        rotation of the 19 variables (for sources with no joints, e.g. JIGSAWS)."""
        v = vec19.tolist() if isinstance(vec19, np.ndarray) else [float(x) for x in vec19]
        self._tool_pose(float(t), arm, v[0:3], v[3:12])

    def measured_pose(self, t: float, arm: str, T: Any) -> None:
        """One /robot/<arm>/measured_pose: the robot's own tool pose (foxglove.PoseInFrame in
        frame '<arm>_robot_base', its base frame; the twin's base differs by a fitted
        transform, so no /tf is written for it). Real recordings only, at joint sample times."""
        T = np.asarray(T, dtype=float)
        q = list(quat(T[:3, :3]))
        self._pose(measured_pose_topic(arm), f"{arm}_robot_base", float(t), T[:3, 3].tolist(), q)

    def setpoint_joint_states(
        self, t: float, q_by_arm: Mapping[str, Any], robots: Mapping[str, str]
    ) -> None:
        """One /robot/setpoint_joint_states sample (twin.JointStates, jaw 0.0: not a setpoint):
        the robot's own joint setpoints, at joint sample times, arms with a setpoint only."""
        q_by_arm = {a: np.asarray(q, dtype=float) for a, q in q_by_arm.items()}
        self._joints(SETPOINTS, t, q_by_arm, dict.fromkeys(q_by_arm, 0.0), robots)

    def scene(
        self,
        t: float,
        arm: str,
        state: str,
        text: str,
        path: Sequence[Sequence[float]] | np.ndarray | None = None,
    ) -> None:
        """The arm's marker on /monitor/<arm>/scene (foxglove.SceneUpdate): a sphere at the
        tool tip coloured by `state` (ok / alarm / stalled) and a text (the active rule or
        the gesture), drawn in the frame '<arm>_tool' of /tf; with `path` (the recent tool
        positions [K, 3] in '<arm>_base'), the tool's path as a line strip beside it."""
        if state not in MARKER_COLORS:
            raise LogError(f"{self.path}: marker state {state!r} (ok, alarm, stalled)")
        t = float(t)
        color = dict(zip("rgba", MARKER_COLORS[state], strict=True))
        entities = [self._marker(t, arm, state, text, color)]
        if path is not None and len(path) >= 2:
            entities.append(self._path_entity(t, arm, np.asarray(path, dtype=float)))
        data = orjson.dumps({"deletions": [], "entities": entities})
        self._emit(scene_topic(arm), "foxglove.SceneUpdate", t, data, False)

    def _path_entity(self, t: float, arm: str, path: np.ndarray) -> dict[str, Any]:
        """The tool path: a line strip of tool positions in the arm's base frame."""
        if path.ndim != 2 or path.shape[1] != 3 or not np.isfinite(path).all():
            raise LogError(f"{self.path}: {scene_topic(arm)}: tool path must be finite [K, 3]")
        line = {
            "type": 0,  # LINE_STRIP
            "pose": _IDENTITY,
            "thickness": 2.0,
            "scale_invariant": True,  # pixels
            "points": [{"x": x, "y": y, "z": z} for x, y, z in path.tolist()],
            "color": dict(zip("rgba", PATH_COLOR, strict=True)),
            "colors": [],
            "indices": [],
        }
        return {
            **self._entity(t, f"{arm}_base", f"{arm}/path"),
            "metadata": [{"key": "what", "value": "tool path"}],
            "lines": [line],
        }

    def _entity(self, t: float, frame: str, eid: str) -> dict[str, Any]:
        """An empty foxglove.SceneEntity (every field Foxglove's JSON Schema requires)."""
        return {
            "timestamp": stamp(t, self.epoch_ns),
            "frame_id": frame,
            "id": eid,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True,
            "metadata": [],
            "arrows": [],
            "cubes": [],
            "spheres": [],
            "cylinders": [],
            "lines": [],
            "triangles": [],
            "texts": [],
            "models": [],
        }

    def _marker(self, t: float, arm: str, state: str, text: str, color: dict) -> dict[str, Any]:
        """The state marker: a sphere at the tool tip and the text above it."""
        at = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY["orientation"]}
        above = {**at, "position": {"x": 0.0, "y": 0.0, "z": 0.012}}
        return {
            **self._entity(t, f"{arm}_tool", f"{arm}/state"),
            "metadata": [{"key": "state", "value": state}],
            "spheres": [{"pose": at, "size": {"x": 0.008, "y": 0.008, "z": 0.008}, "color": color}],
            "texts": [
                {
                    "pose": above,
                    "billboard": True,
                    "font_size": 14.0,
                    "scale_invariant": True,
                    "color": color,
                    "text": str(text),
                }
            ],
        }
