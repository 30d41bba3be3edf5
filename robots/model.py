"""`Robot`: one arm's Pinocchio model, its joint convention and its named frames.

A `Robot` is the immutable description (Pinocchio's `Model` side) and holds no scratch space.
Per-stream scratch space is a `pinocchio.Data` from `Robot.new_data()`; the convenience methods
`frame_pose`, `tool_pose` and `jacobian` take one (`data=`) or make a fresh one per call, so
they are safe to call from any thread.

The configuration `q` a user passes is the arm's own joint vector (6 values for the PSM and
Raven); the jaw (grasper opening, rad) is a separate value. Inside, both map onto
Pinocchio's configuration: finger `jaw_1` = jaw / 2, finger `jaw_2` mimics it with -1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from robots.errors import InputError

URDF_DIR = Path(__file__).parent / "urdf"
JAW_JOINT = "jaw_1"  # the actuated finger; jaw_2 is its mimic


class RobotError(InputError):
    """A robot that does not exist or a configuration that does not fit it."""


@dataclass(frozen=True, eq=False)
class Robot:
    """An arm: Pinocchio model, the arm joints (in order), limits and the tool frame."""

    name: str
    model: pin.Model
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    tool_frame: str
    jaw_lower: float = 0.0
    jaw_upper: float = 0.0
    has_jaw: bool = False
    urdf_path: Path | None = None
    _q_index: np.ndarray = field(repr=False, default=None)
    _jaw_index: int = field(repr=False, default=-1)

    @property
    def q_index(self) -> np.ndarray:
        """Indices of the arm joints in Pinocchio's configuration vector (read-only copy)."""
        return self._q_index.copy()

    @property
    def jaw_index(self) -> int:
        """Index of the actuated jaw finger in the configuration vector (-1: no jaw)."""
        return self._jaw_index

    @property
    def nq(self) -> int:
        """Number of arm joints (the length of `q`; the jaw is separate)."""
        return len(self.joint_names)

    @property
    def tool_frame_id(self) -> int:
        return self.model.getFrameId(self.tool_frame)

    def frame_id(self, name: str) -> int:
        """Pinocchio frame index of a named frame; RobotError when it does not exist."""
        if not self.model.existFrame(name):
            raise RobotError(f"robot {self.name!r} has no frame {name!r}")
        return self.model.getFrameId(name)

    def new_data(self) -> pin.Data:
        """Fresh scratch space for one stream."""
        return self.model.createData()

    def configuration(self, q: np.ndarray, jaw: float = 0.0) -> np.ndarray:
        """The Pinocchio configuration vector for arm joints `q` and grasper opening `jaw`."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise RobotError(f"robot {self.name!r} takes {self.nq} joint values, got {q.shape}")
        full = pin.neutral(self.model)
        full[self._q_index] = q
        if self._jaw_index >= 0:
            full[self._jaw_index] = 0.5 * jaw
        return full

    def frame_pose(
        self, frame: str, q: np.ndarray, jaw: float = 0.0, data: pin.Data | None = None
    ) -> np.ndarray:
        """4x4 pose of a named frame in the arm's base frame (`data`: scratch space to use)."""
        fid = self.frame_id(frame)
        data = data if data is not None else self.model.createData()
        pin.forwardKinematics(self.model, data, self.configuration(q, jaw))
        return pin.updateFramePlacement(self.model, data, fid).homogeneous

    def tool_pose(
        self, q: np.ndarray, jaw: float = 0.0, data: pin.Data | None = None
    ) -> np.ndarray:
        """4x4 pose of the tool frame (tool_tip) in the arm's base frame."""
        return self.frame_pose(self.tool_frame, q, jaw, data)

    def jacobian(self, q: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """6 x nq tool-frame Jacobian [linear; angular], both in base-frame axes.

        The linear rows are the velocity of the tool frame's origin.
        """
        full = self.configuration(q)
        data = data if data is not None else self.model.createData()
        J = pin.computeFrameJacobian(
            self.model, data, full, self.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return J[:, self._v_index]

    @property
    def _v_index(self) -> np.ndarray:
        return np.array(
            [self.model.joints[self.model.getJointId(n)].idx_v for n in self.joint_names]
        )

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        """True when every joint is inside [lower + margin, upper - margin]."""
        q = np.asarray(q)
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))


def _from_model(
    name: str,
    model: pin.Model,
    tool_frame: str,
    urdf_path: Path | None,
    arm_joints: list[str] | None = None,
) -> Robot:
    if not model.existFrame(tool_frame):
        raise RobotError(f"robot {name!r} has no frame {tool_frame!r}")
    one_dof = [
        n
        for jid, n in enumerate(model.names)
        if jid > 0 and model.joints[jid].nq == 1 and model.joints[jid].idx_q >= 0
    ]
    has_jaw = JAW_JOINT in one_dof
    names = arm_joints or [n for n in one_dof if n != JAW_JOINT]
    idx = np.array([model.joints[model.getJointId(n)].idx_q for n in names], dtype=int)
    jaw_lo = jaw_hi = 0.0
    jaw_index = -1
    if has_jaw:
        jaw_index = model.joints[model.getJointId(JAW_JOINT)].idx_q
        jaw_lo = 2.0 * float(model.lowerPositionLimit[jaw_index])
        jaw_hi = 2.0 * float(model.upperPositionLimit[jaw_index])
    return Robot(
        name=name,
        model=model,
        joint_names=tuple(names),
        lower=np.array(model.lowerPositionLimit[idx]),
        upper=np.array(model.upperPositionLimit[idx]),
        tool_frame=tool_frame,
        jaw_lower=jaw_lo,
        jaw_upper=jaw_hi,
        has_jaw=has_jaw,
        urdf_path=urdf_path,
        _q_index=idx,
        _jaw_index=jaw_index,
    )


def builtin_names() -> list[str]:
    """Names of the project's own arm models."""
    return sorted(p.stem for p in URDF_DIR.glob("*.urdf"))


def example_robot_data_dir() -> Path:
    """Where example-robot-data installed its robots (it ships files, not Python loaders)."""
    import sys

    for base in map(Path, sys.path):
        candidate = base / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    prefix = Path(sys.prefix) / "lib"
    for candidate in prefix.glob(
        "python3*/site-packages/cmeel.prefix/share/example-robot-data/robots"
    ):
        return candidate
    raise RobotError("example-robot-data is not installed (pip install example-robot-data)")


def _load_example(spec: str) -> Robot:
    """`example:<urdf stem>[:<tool frame>]`, e.g. example:panda or example:ur5:tool0."""
    parts = spec.split(":")
    stem = parts[1] if len(parts) > 1 else ""
    matches = sorted(example_robot_data_dir().glob(f"*/*/{stem}.urdf"))
    if not stem or not matches:
        raise RobotError(f"example-robot-data has no URDF named {stem!r}")
    path = matches[0]
    model = pin.buildModelFromUrdf(str(path), mimic=True)
    tool = parts[2] if len(parts) > 2 else model.frames[len(model.frames) - 1].name
    return _from_model(spec, model, tool, path)


_CACHE: dict[str, Robot] = {}


def load(name: str) -> Robot:
    """Load an arm by name: `dvrk_psm`, `raven2_left`, `raven2_right`, or `example:<name>`.

    Robots are cached: loading the same name twice returns the same (immutable) model.
    """
    if name in _CACHE:
        return _CACHE[name]
    if name.startswith("example:"):
        robot = _load_example(name)
    else:
        path = URDF_DIR / f"{name}.urdf"
        if not path.is_file():
            known = ", ".join(builtin_names())
            raise RobotError(f"unknown robot {name!r} (known: {known}, or example:<name>)")
        model = pin.buildModelFromUrdf(str(path), mimic=True)
        robot = _from_model(name, model, "tool_tip", path)
    _CACHE[name] = robot
    return robot
