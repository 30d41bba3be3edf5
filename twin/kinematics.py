"""The twin: joint streams in, the 19 JIGSAWS kinematic variables per arm out.

`Twin` is the fitted-model side (the arms' robots, immutable); `Twin.stream()` gives a
`TwinStream` holding one stream's state (Pinocchio data, the previous sample) whose `step` is
the streaming path (one sample, all arms); `Twin.run` is the batch path (a whole Trajectory).
Velocities are causal backward differences over the previous sample and its timestamp, so both
paths give the same numbers (to ~1e-12; tested to 1e-9). The first sample of a stream has zero
velocity.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pinocchio as pin

from robots import Robot, RobotError, load
from twin.fk import ChainFK, poses_with_pinocchio
from twin.types import GRIP, N_KIN, OMEGA, POS, ROT, VEL, Kinematics, Trajectory, TwinInputError

_ZERO3 = np.zeros(3)


def log3_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of [N, 3, 3] rotations (the SO(3) log), accurate near 0 and pi."""
    vee = 0.5 * np.stack(
        [R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1
    )
    s = np.linalg.norm(vee, axis=1)
    c = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    theta = np.arctan2(s, c)
    small = s < 1e-8
    scale = np.where(small, 1.0 + theta**2 / 6.0, theta / np.where(small, 1.0, s))
    out = vee * scale[:, None]
    for i in np.flatnonzero(c < -0.99):  # near pi the skew part loses the axis: ask Pinocchio
        out[i] = pin.log3(R[i])
    return out


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (rad) of Ra^T Rb for stacks of [N, 3, 3] rotations, exact near 0 (unlike arccos)."""
    rel = np.einsum("nji,njk->nik", Ra, Rb)
    cos = 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0)
    vee = np.stack(
        [rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], 1
    )
    return np.arctan2(0.5 * np.linalg.norm(vee, axis=1), cos)


class _ArmStream:
    """Per-arm streaming state: Pinocchio scratch data and the previous sample."""

    def __init__(self, arm: str, robot: Robot) -> None:
        self.arm = arm
        self.robot = robot
        self.data = robot.new_data()
        self.fid = robot.tool_frame_id
        self.config = robot.configuration(np.clip(np.zeros(robot.nq), robot.lower, robot.upper))
        self.q_index = robot.q_index
        self.jaw_index = robot.jaw_index
        self.prev_p: np.ndarray | None = None
        self.prev_R: np.ndarray | None = None
        self._zeros = np.zeros(robot.nq)
        self._shape = (robot.nq,)
        self._model = robot.model
        self._jaw = np.zeros(1)  # the GRIP entry as an array: a cheaper concatenate

    def reset(self) -> None:
        self.prev_p = self.prev_R = None

    def step(self, q: np.ndarray, jaw: float, dt: float, index: int) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != self._shape:
            raise TwinInputError(
                f"arm {self.arm!r}, sample {index}: {q.size} joint values, "
                f"robot {self.robot.name!r} has {self.robot.nq}"
            )
        # q . 0 is 0 for finite q and NaN otherwise (inf * 0 = NaN): one call, not two
        if not (math.isfinite(jaw) and math.isfinite(q.dot(self._zeros))):
            raise TwinInputError(f"arm {self.arm!r}, sample {index}: non-finite joint value")
        self.config[self.q_index] = q
        if self.jaw_index >= 0:
            self.config[self.jaw_index] = 0.5 * jaw
        pin.forwardKinematics(self._model, self.data, self.config)
        M = pin.updateFramePlacement(self._model, self.data, self.fid)
        p, R = M.translation, M.rotation
        if self.prev_p is None:
            v = w = _ZERO3
        else:
            v = (p - self.prev_p) / dt
            w = pin.log3(R @ self.prev_R.T) / dt
        self.prev_p, self.prev_R = p, R
        # one concatenate instead of five slice assignments (the layout of twin.types)
        self._jaw[0] = jaw
        return np.concatenate((p, R.reshape(9), v, w, self._jaw))


def _as_robot(r: Robot | str) -> Robot:
    return r if isinstance(r, Robot) else load(r)


class TwinStream:
    """One stream through a twin: `step(t, q_by_arm, jaw_by_arm) -> {arm: 19 variables}`."""

    def __init__(self, robots: Mapping[str, Robot]) -> None:
        self.robots = robots
        self._streams = {arm: _ArmStream(arm, r) for arm, r in robots.items()}
        self._prev_t: float | None = None
        self._index = 0

    def reset(self) -> None:
        """Forget the stream's past (the next sample starts with zero velocity)."""
        self._prev_t = None
        self._index = 0
        for s in self._streams.values():
            s.reset()

    def step(
        self, t: float, q_by_arm: Mapping[str, np.ndarray], jaw_by_arm: Mapping[str, float]
    ) -> dict[str, np.ndarray]:
        """One sample through every arm: returns {arm: 19 variables}."""
        i = self._index
        if not math.isfinite(t):
            raise TwinInputError(f"sample {i}: non-finite timestamp {t}")
        if self._prev_t is not None and t <= self._prev_t:
            raise TwinInputError(
                f"sample {i}: time {t} does not increase (previous {self._prev_t})"
            )
        for arm in self._streams:  # (cheaper than a set difference per sample)
            if arm not in q_by_arm:
                missing = sorted(self.robots.keys() - q_by_arm.keys())
                raise TwinInputError(f"sample {i}: no joint values for arm(s) {missing}")
        dt = 0.0 if self._prev_t is None else t - self._prev_t
        out = {
            arm: s.step(q_by_arm[arm], jaw_by_arm.get(arm, 0.0), dt, i)
            for arm, s in self._streams.items()
        }
        self._prev_t = t
        self._index = i + 1
        return out


class Twin:
    """Kinematic twin of a set of arms, e.g. `Twin({"left": "raven2_left", ...})`.

    Holds no stream state: `stream()` makes a `TwinStream` per stream."""

    def __init__(self, robots_by_arm: Mapping[str, Robot | str]) -> None:
        if not robots_by_arm:
            raise RobotError("a twin needs at least one arm")
        self.robots = {arm: _as_robot(r) for arm, r in robots_by_arm.items()}
        self._fk: dict[str, ChainFK | None] = {}  # compiled chains: a cache, not stream state

    @classmethod
    def for_trajectory(cls, traj: Trajectory) -> Twin:
        """A twin with the robots a trajectory names."""
        return cls(traj.robots())

    def stream(self) -> TwinStream:
        """Fresh per-stream state (Pinocchio data per arm), as `Model.createData()`."""
        return TwinStream(self.robots)

    def run(self, traj: Trajectory) -> Kinematics:
        """The whole trajectory at once (same numbers as stepping through it)."""
        t = np.asarray(traj.t, dtype=float)
        validate_times(t)
        arms = {}
        for arm, robot in self.robots.items():
            if arm not in traj.arms:
                raise TwinInputError(f"trajectory has no arm {arm!r} (has {sorted(traj.arms)})")
            arms[arm] = self._run_arm(arm, robot, traj.arms[arm].q, traj.arms[arm].jaw, t)
        return Kinematics(t, arms)

    def _run_arm(self, arm: str, robot: Robot, Q, jaw, t) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        validate_joints(arm, robot, Q, np.asarray(jaw, dtype=float))
        T = self._chain(arm, robot, Q)
        n = len(t)
        out = np.zeros((n, N_KIN))
        out[:, POS] = T[:, :3, 3]
        out[:, ROT] = T[:, :3, :3].reshape(n, 9)
        if n > 1:
            dt = np.diff(t)[:, None]
            out[1:, VEL] = np.diff(T[:, :3, 3], axis=0) / dt
            rel = T[1:, :3, :3] @ np.transpose(T[:-1, :3, :3], (0, 2, 1))
            out[1:, OMEGA] = log3_batch(rel) / dt
        out[:, GRIP] = jaw
        return out

    def _chain(self, arm: str, robot: Robot, Q: np.ndarray) -> np.ndarray:
        if arm not in self._fk:
            try:
                self._fk[arm] = ChainFK(robot)
            except ValueError:
                self._fk[arm] = None
        fk = self._fk[arm]
        return fk.poses(Q) if fk is not None else poses_with_pinocchio(robot, Q)


def validate_times(t: np.ndarray) -> None:
    """Timestamps must be finite and strictly increasing; the error names the sample."""
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise TwinInputError(f"sample {bad[0]}: non-finite timestamp")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        i = back[0] + 1
        raise TwinInputError(f"sample {i}: time {t[i]} does not increase (previous {t[i - 1]})")


def validate_joints(arm: str, robot: Robot, Q: np.ndarray, jaw: np.ndarray) -> None:
    """Joint rows must have the robot's joint count and finite values."""
    if Q.ndim != 2 or Q.shape[1] != robot.nq:
        raise TwinInputError(
            f"arm {arm!r}: {Q.shape[-1] if Q.ndim else 0} joint values per sample, "
            f"robot {robot.name!r} has {robot.nq}"
        )
    bad = np.flatnonzero(~(np.isfinite(Q).all(axis=1) & np.isfinite(jaw)))
    if bad.size:
        raise TwinInputError(f"arm {arm!r}, sample {bad[0]}: non-finite joint value")
