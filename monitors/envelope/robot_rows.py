"""The envelope's robot checks of real recordings: `pose_consistency` and `tracking_error` rows.

Where a recording carries the robot's own tool pose (`ArmJoints.measured_pose`, e.g. dVRK
measured_cp) the twin's FK of the measured joints (the tool pose in its 19 kinematic
variables) is compared with it through a base transform
fitted on the recording's first `pose_fit_seconds` (monitors/envelope/robot_checks.py): the rows
are the
rise of the position (mm) and orientation (deg) residual over the fitted baseline. Where it
carries joint setpoints (`setpoint_q`) the rows are |setpoint - measured| per joint. Each
value is the smallest of the last `robot_check_hold` samples, so `value > bound` holds exactly
when the bound was exceeded that many samples in a row (one glitch is not an alarm); a sample
without a pose or setpoint (NaN), and the fit window, are NaN and never violate.

`rows(...)` is the batch path (`Envelope.run`), `RobotCheckStream` the streaming one
(`EnvelopeStream.step`): the same functions on the same rows, the same values (tested).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from monitors.envelope.robot_checks import PoseConsistency, held_min
from monitors.envelope.rules import EnvelopeConfig
from robots import Robot
from twin.types import POS, ROT, Trajectory


def _pose_rule(config: EnvelopeConfig) -> PoseConsistency:
    return PoseConsistency(
        config.pose_jump_mm, config.pose_jump_deg, config.pose_fit_seconds, config.robot_check_hold
    )


def kin_poses(K: np.ndarray) -> np.ndarray:
    """[N, 4, 4] tool poses of [N, 19] kinematic rows (the twin's FK of the joints: the same
    frame and values as `twin.fk.batch_poses`, tested)."""
    T = np.zeros((len(K), 4, 4))
    T[:, :3, :3] = K[:, ROT].reshape(-1, 3, 3)
    T[:, :3, 3] = K[:, POS]
    T[:, 3, 3] = 1.0
    return T


def pose_rows(t: np.ndarray, twin_T: np.ndarray, pose: np.ndarray, config) -> np.ndarray:
    """[N, 2] pose_consistency values of one arm (batch)."""
    out = np.full((len(t), 2), np.nan)
    win = t - t[0] <= config.pose_fit_seconds
    after = ~win
    if after.any():
        rule = _pose_rule(config).fit(t[win], twin_T[win], pose[win])
        out[after] = rule.rises(twin_T[after], pose[after])
    return held_min(out, config.robot_check_hold)


def rows(
    robots: Mapping[str, Robot],
    arms: tuple[str, ...],
    traj: Trajectory,
    K: np.ndarray,
    config: EnvelopeConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """[N, A, 2] pose_consistency and [N, A, nq] tracking_error values (NaN where the
    recording has no robot pose / setpoint); K [N, A, 19] the twin's kinematics of traj."""
    t = np.asarray(traj.t, dtype=float)
    nq = next(iter(robots.values())).nq
    P = np.full((len(t), len(arms), 2), np.nan)
    E = np.full((len(t), len(arms), nq), np.nan)
    for a, arm in enumerate(arms):
        j = traj.arms[arm]
        if j.measured_pose is not None and len(t):
            P[:, a] = pose_rows(t, kin_poses(K[:, a]), j.measured_pose, config)
        if j.setpoint_q is not None:
            E[:, a] = held_min(np.abs(j.setpoint_q - j.q), config.robot_check_hold)
    return P, E


class RobotCheckStream:
    """Streaming pose_consistency / tracking_error values of one stream (all arms)."""

    def __init__(self, robots: Mapping[str, Robot], arms: tuple[str, ...], config) -> None:
        self.robots, self.arms, self.config = robots, arms, config
        self._t0: float | None = None
        self._fit: dict[str, list] = {a: [] for a in arms}  # (t, twin_T, pose) in the window
        self._rule: dict[str, PoseConsistency | None] = dict.fromkeys(arms)
        hold = config.robot_check_hold
        self._ring_p = np.full((hold, len(arms), 2), np.nan)
        self._ring_e = np.full((hold, len(arms), next(iter(robots.values())).nq), np.nan)
        self._n = 0
        self._written = -hold  # the last sample that wrote a value into the rings
        self._nan_p = np.full(self._ring_p.shape[1:], np.nan)
        self._nan_e = np.full(self._ring_e.shape[1:], np.nan)

    def step(
        self,
        t: float,
        kin_by_arm: Mapping[str, np.ndarray],
        q_by_arm: Mapping[str, np.ndarray] | None,
        pose_by_arm: Mapping[str, np.ndarray] | None,
        setpoint_by_arm: Mapping[str, np.ndarray] | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One sample (the twin's 19 variables, joints, robot poses, setpoints per arm):
        [A, 2] pose and [A, nq] tracking values."""
        if self._t0 is None:
            self._t0 = t
        slot = self._n % self.config.robot_check_hold
        self._ring_p[slot], self._ring_e[slot] = np.nan, np.nan
        if pose_by_arm is None and setpoint_by_arm is None:  # simulated logs: nothing to check
            self._n += 1
            return self._nan_p, self._nan_e
        for a, arm in enumerate(self.arms):
            q = None if q_by_arm is None else q_by_arm.get(arm)
            pose = None if pose_by_arm is None else pose_by_arm.get(arm)
            sp = None if setpoint_by_arm is None else setpoint_by_arm.get(arm)
            if pose is not None or sp is not None:
                self._written = self._n
            if pose is not None:
                twin_T = kin_poses(np.asarray(kin_by_arm[arm], float)[None])
                self._ring_p[slot, a] = self._pose(arm, t, twin_T, pose)
            if q is not None and sp is not None:
                self._ring_e[slot, a] = np.abs(np.asarray(sp, float) - np.asarray(q, float))
        self._n += 1
        if self._n < self.config.robot_check_hold:
            return self._nan_p, self._nan_e
        return self._ring_p.min(axis=0), self._ring_e.min(axis=0)

    def skip(self, t: float) -> None:
        """A sample without robot pose or setpoint (what `step` does then, without building
        its all-NaN result): the slot is cleared while it may still hold a written value."""
        if self._t0 is None:
            self._t0 = t
        if self._n - self._written <= self.config.robot_check_hold:
            slot = self._n % self.config.robot_check_hold
            self._ring_p[slot], self._ring_e[slot] = np.nan, np.nan
        self._n += 1

    def _pose(self, arm: str, t: float, twin_T: np.ndarray, pose: np.ndarray) -> np.ndarray:
        if t - self._t0 <= self.config.pose_fit_seconds:
            self._fit[arm].append((t, twin_T[0], np.asarray(pose, float)))
            return np.full(2, np.nan)
        if self._rule[arm] is None:
            if not self._fit[arm]:  # no pose in the fit window: nothing to compare with
                return np.full(2, np.nan)
            ts, tw, ps = (np.array(x) for x in zip(*self._fit[arm], strict=True))
            self._rule[arm] = _pose_rule(self.config).fit(ts, tw, ps)
            self._fit[arm] = []
        return self._rule[arm].rises(twin_T, np.asarray(pose, float)[None])[0]


def sample_fields(arms: Mapping) -> Callable[[int], dict]:
    """For streaming a Trajectory's arms: i -> the `Sample` fields of frame i that carry the
    robot checks and the jaw status ({} for simulated logs, so their samples stay as they were)."""
    poses = {a: j.measured_pose for a, j in arms.items() if j.measured_pose is not None}
    sps = {a: j.setpoint_q for a, j in arms.items() if j.setpoint_q is not None}
    unknown = tuple(a for a, j in arms.items() if not j.jaw_known)
    base = {"jaw_unknown": unknown} if unknown else {}

    def fields(i: int) -> dict:
        out = dict(base)
        if poses:
            out["pose"] = {a: x[i] for a, x in poses.items()}
        if sps:
            out["setpoint"] = {a: x[i] for a, x in sps.items()}
        return out

    return fields
