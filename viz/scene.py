"""The 3-D scene: the arms from their URDFs (Pinocchio's MeshcatVisualizer), task objects,
tool-tip trails, and alarm colouring (links red while an alarm is active, the faulted part
highlighted).

`TwinScene` only draws; it holds no monitor state. It is driven by `viz.view.View`, which
calls `update(...)` from its own thread at <= 60 Hz.
"""

from __future__ import annotations

import contextlib
import io
import time
from collections import deque
from collections.abc import Mapping, Sequence

import meshcat
import meshcat.geometry as g
import numpy as np
import pinocchio as pin
from pinocchio.visualize import MeshcatVisualizer

import robots

ALARM_RGBA = [0.9, 0.05, 0.05, 1.0]  # the alarm colour the browser test looks for
FAULT_RGBA = [1.0, 0.55, 0.0, 1.0]
ARM_RGBA = [0.62, 0.64, 0.70, 1.0]
TRAIL_POINTS = 400
TRAIL_HZ = 10.0


def _default_bases(arms: list[str]) -> dict[str, np.ndarray]:
    """Side-by-side placement when the log does not say where the arm bases are."""
    out = {}
    for i, arm in enumerate(arms):
        T = np.eye(4)
        T[1, 3] = 0.15 * (i - (len(arms) - 1) / 2)
        out[arm] = T
    return out


class _Task:
    """Where the Block Transfer block is: on the table, then with the transfer arm's tool tip
    from the grasp until the release (or the drop the consequence model labelled), then on
    the table below the last carried position."""

    def __init__(self, meta: Mapping) -> None:
        self.block = np.asarray(meta["block"]["position"], float) if "block" in meta else None
        self.size = float(meta.get("block", {}).get("size", 0.01))
        self.arm = meta.get("transfer_arm")
        grasp = meta.get("grasp_point")
        self.offset = self.block - np.asarray(grasp, float) if grasp is not None else None
        self.t_grasp = meta.get("grasp_time")
        rel = meta.get("release_time")
        rel = rel[0] if isinstance(rel, list) and rel else rel
        drops = [e["time"] for e in meta.get("errors", []) if "drop" in str(e.get("type", ""))]
        ends = [x for x in [rel, *drops] if x is not None]
        self.t_end = min(ends) if ends else None
        self.reset()

    def reset(self) -> None:
        self.carried = None

    def block_at(self, t: float, tips: Mapping[str, np.ndarray]) -> np.ndarray | None:
        if self.block is None or self.offset is None or self.t_grasp is None:
            return None
        if t < self.t_grasp:
            return self.block
        if (self.t_end is None or t < self.t_end) and self.arm in tips:
            self.carried = tips[self.arm] + self.offset
            return self.carried
        if self.carried is None:
            return None  # jumped past the carry: leave the block where it was
        return np.r_[self.carried[:2], self.size / 2]


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


class TwinScene:
    """A meshcat scene of a set of arms; `update` moves them and colours alarms."""

    def __init__(
        self,
        zmq_url: str,
        robots_by_arm: Mapping[str, str],
        bases: Mapping[str, np.ndarray] | None = None,
        meta: Mapping | None = None,
        arms: Sequence[str] = (),
    ) -> None:
        import zmq
        from meshcat.visualizer import ViewerWindow

        # meshcat's sockets (one per connect, in its class-wide context) must not linger: a
        # message pending to a server that has gone holds up the interpreter's exit by seconds
        ViewerWindow.context.setsockopt(zmq.LINGER, 0)
        with contextlib.redirect_stdout(io.StringIO()):  # it prints the URL: we print ours
            self.vis = meshcat.Visualizer(zmq_url=zmq_url)
        self.vis.delete()
        arms = list(arms or robots_by_arm)
        self.bases = {a: np.asarray(T) for a, T in (bases or _default_bases(arms)).items()}
        self.robots = {arm: robots.load(name) for arm, name in robots_by_arm.items()}
        self._viz: dict[str, MeshcatVisualizer] = {}
        self._trails = {arm: deque(maxlen=TRAIL_POINTS) for arm in arms}
        self._colour: dict[str, list[float]] = {}  # per leaf path, as last sent
        self._parts: dict[str, dict[str, str]] = {}
        for arm, robot in self.robots.items():
            self._viz[arm] = self._load_arm(arm, robot)
        for arm in arms:
            if arm not in self.robots:  # kinematics-level log: a sphere at the tool tip
                self.vis[f"tips/{arm}"].set_object(g.Sphere(0.003), g.MeshLambertMaterial())
                self._parts[arm] = {"tip": f"tips/{arm}"}
        self._next_trails, self._trail_alarm = 0.0, set()
        self.task = _Task(meta or {})
        self._draw_objects(meta or {})
        self._frame_camera(meta or {})

    def _frame_camera(self, meta: Mapping) -> None:
        """Look at the task (block and receptacle) when the log says where it is, else at
        the arm bases, from the front-right and close enough to see the jaws."""
        task = [
            np.asarray(meta[k]["position"], float) for k in ("block", "receptacle") if k in meta
        ]
        if task:
            centre, offset = np.mean(task, axis=0), [0.16, 0.12, 0.16]
        else:
            centre = np.mean([T[:3, 3] for T in self.bases.values()], axis=0) - [0, 0, 0.15]
            offset = [0.55, 0.35, 0.45]
        self.vis["/Cameras/default"].set_transform(_translation(centre))
        # the camera's own node is y-up: (x, y, z) here is (x, z, -y) in the world
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", offset)
        self.vis["/Axes"].set_property("visible", False)

    def _load_arm(self, arm: str, robot: robots.Robot) -> MeshcatVisualizer:
        _, collision, visual = pin.buildModelsFromUrdf(str(robot.urdf_path), mimic=True)
        viz = MeshcatVisualizer(robot.model, collision, visual)
        viz.initViewer(viewer=self.vis)
        viz.loadViewerModel(rootNodeName=f"arms/{arm}")
        self.vis[f"arms/{arm}"].set_transform(self.bases[arm])
        # colours go on the leaves: a property on a parent node is replayed to a newly
        # connected browser before the children exist, so it would not reach them
        self._parts[arm] = {
            geom.name: f"arms/{arm}/visuals/{geom.name}" for geom in visual.geometryObjects
        }
        return viz

    def _draw_objects(self, objects: Mapping) -> None:
        if "block" in objects:
            size = float(objects["block"].get("size", 0.01))
            self.vis["task/block"].set_object(
                g.Box([size] * 3), g.MeshLambertMaterial(color=0x3366CC)
            )
            self.set_block(np.asarray(objects["block"]["position"], dtype=float))
        if "receptacle" in objects:
            r = float(objects["receptacle"].get("radius", 0.02))
            T = np.eye(4)
            T[:3, 3] = objects["receptacle"]["position"]
            T[:3, :3] = pin.utils.rotate("x", np.pi / 2)  # meshcat cylinders run along y
            self.vis["task/receptacle"].set_object(
                g.Cylinder(0.004, r), g.MeshLambertMaterial(color=0x33AA55, opacity=0.6)
            )
            self.vis["task/receptacle"].set_transform(T)

    def set_block(self, position: np.ndarray) -> None:
        T = np.eye(4)
        T[:3, 3] = position
        self.vis["task/block"].set_transform(T)

    def update(
        self,
        t: float,
        q_by_arm: Mapping[str, np.ndarray] | None,
        jaw_by_arm: Mapping[str, float],
        alarm_arms: set[str] = frozenset(),
        fault_targets: Mapping[str, str] | None = None,
        kin_by_arm: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Move the arms (or the tool tips of a kinematics-level log), extend the trails,
        colour alarmed arms red and the faulted part (the jaw for grasper faults, else the
        whole arm) orange, and move the block with the transfer arm."""
        fault_targets = fault_targets or {}
        tips = {}
        for arm, parts in self._parts.items():
            if arm in self._viz and q_by_arm is not None:
                robot = self.robots[arm]
                self._viz[arm].display(robot.configuration(q_by_arm[arm], jaw_by_arm.get(arm, 0.0)))
                tips[arm] = (self.bases[arm] @ robot.tool_pose(q_by_arm[arm]))[:3, 3]
            elif kin_by_arm is not None and arm in kin_by_arm:
                tips[arm] = (self.bases[arm] @ np.r_[np.asarray(kin_by_arm[arm][0:3]), 1.0])[:3]
                if arm not in self._viz:
                    self.vis[f"tips/{arm}"].set_transform(_translation(tips[arm]))
            for name, path in parts.items():
                self._set_colour(path, self._part_colour(arm, name, alarm_arms, fault_targets))
        for arm, p in tips.items():
            self._trails[arm].append(p)
        now = time.perf_counter()
        if now >= self._next_trails or alarm_arms != self._trail_alarm:
            # a trail is a few kB per arm: 10 Hz looks the same and costs a sixth
            self._draw_trails(alarm_arms)
            self._next_trails, self._trail_alarm = now + 1.0 / TRAIL_HZ, set(alarm_arms)
        block = self.task.block_at(t, tips)
        if block is not None:
            self.set_block(block)

    def clear_trails(self) -> None:
        for pts in self._trails.values():
            pts.clear()
        self.task.reset()

    @staticmethod
    def _part_colour(arm, part, alarm_arms, fault_targets) -> list[float]:
        target = fault_targets.get(arm)
        if target and (part.startswith("jaw") or target != "grasper_angle"):
            return FAULT_RGBA if arm not in alarm_arms or part.startswith("jaw") else ALARM_RGBA
        return ALARM_RGBA if arm in alarm_arms else ARM_RGBA

    def _set_colour(self, path: str, rgba: list[float]) -> None:
        if self._colour.get(path) != rgba:  # only send changes: keeps the socket quiet
            self.vis[path].set_property("color", rgba)
            self._colour[path] = rgba

    def _draw_trails(self, alarm_arms: set[str]) -> None:
        for arm, pts in self._trails.items():
            if len(pts) < 2:
                continue
            colour = 0xE01010 if arm in alarm_arms else 0xF0C020
            self.vis[f"trails/{arm}"].set_object(
                g.Line(g.PointsGeometry(np.array(pts).T), g.LineBasicMaterial(color=colour))
            )

    def close(self) -> None:
        """Close the zmq socket to the meshcat server at once (linger 0)."""
        self.vis.window.zmq_socket.close(linger=0)
