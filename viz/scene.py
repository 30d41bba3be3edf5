"""The 3-D scene: the arms from their URDFs (Pinocchio's MeshcatVisualizer), task objects,
tool-tip trails, and alarm colouring (links red while an alarm is active, the faulted part
highlighted).

`TwinScene` only draws; it holds no monitor state. It is driven by `viz.view.View`, which
calls `update(...)` from its own thread at <= 60 Hz.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping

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


def _default_bases(arms: list[str]) -> dict[str, np.ndarray]:
    """Side-by-side placement when the log does not say where the arm bases are."""
    out = {}
    for i, arm in enumerate(arms):
        T = np.eye(4)
        T[1, 3] = 0.15 * (i - (len(arms) - 1) / 2)
        out[arm] = T
    return out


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
        objects: Mapping[str, Mapping] | None = None,
    ) -> None:
        self.vis = meshcat.Visualizer(zmq_url=zmq_url)
        self.vis.delete()
        self.bases = {
            a: np.asarray(T) for a, T in (bases or _default_bases(list(robots_by_arm))).items()
        }
        self.robots = {arm: robots.load(name) for arm, name in robots_by_arm.items()}
        self._viz: dict[str, MeshcatVisualizer] = {}
        self._trails = {arm: deque(maxlen=TRAIL_POINTS) for arm in robots_by_arm}
        self._colour: dict[str, list[float]] = {}  # per leaf path, as last sent
        self._parts: dict[str, dict[str, str]] = {}
        for arm, robot in self.robots.items():
            self._viz[arm] = self._load_arm(arm, robot)
        self._draw_objects(objects or {})
        self._frame_camera()

    def _frame_camera(self) -> None:
        """Look at the arms from the front-right, close enough to see the instruments."""
        centre = np.mean([T[:3, 3] for T in self.bases.values()], axis=0)
        self.vis["/Cameras/default"].set_transform(_translation(centre - [0, 0, 0.15]))
        # the camera's own node is y-up: (x, y, z) here is (x, z, -y) in the world
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [0.55, 0.35, 0.45])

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

    def _draw_objects(self, objects: Mapping[str, Mapping]) -> None:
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
        q_by_arm: Mapping[str, np.ndarray],
        jaw_by_arm: Mapping[str, float],
        alarm_arms: set[str] = frozenset(),
        fault_targets: Mapping[str, str] | None = None,
    ) -> None:
        """Move the arms, extend the trails, colour alarmed arms red and the faulted part
        (the jaw for grasper faults, else the whole arm) orange."""
        fault_targets = fault_targets or {}
        for arm, viz in self._viz.items():
            robot = self.robots[arm]
            viz.display(robot.configuration(q_by_arm[arm], jaw_by_arm.get(arm, 0.0)))
            tip = self.bases[arm] @ robot.tool_pose(q_by_arm[arm])
            self._trails[arm].append(tip[:3, 3])
            for name, path in self._parts[arm].items():
                self._set_colour(path, self._part_colour(arm, name, alarm_arms, fault_targets))
        self._draw_trails(alarm_arms)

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
        self.vis.close()
