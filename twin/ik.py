"""Inverse kinematics: damped least squares on the SE(3) error, inside the joint limits.

The error is Pinocchio's log6 of the current-to-target transform in the tool frame, the
step is J^T (J J^T + lambda^2 I)^-1 e with the frame Jacobian in the same (local) frame, and
the joints are clipped to their limits after each step. The damping grows with the error
(Levenberg-Marquardt style), so far targets take cautious steps and the last steps near the
solution are Gauss-Newton (quadratic convergence). `track` warm-starts frame to frame, which
is how Cartesian trajectories become joint streams.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robots import Robot


@dataclass(frozen=True)
class IKResult:
    """Solution of one IK problem; `success` when both errors are inside the tolerances."""

    q: np.ndarray
    success: bool
    iterations: int
    position_error: float  # m
    rotation_error: float  # rad


class IK:
    """IK for one robot's tool frame (or another named frame)."""

    def __init__(
        self,
        robot: Robot,
        frame: str | None = None,
        tol_position: float = 1e-7,
        tol_rotation: float = 1e-6,
        max_iterations: int = 100,
        damping: float = 1e-3,
        max_step: float = 0.5,
    ) -> None:
        self.robot = robot
        self.fid = robot.frame_id(frame or robot.tool_frame)
        self.tol_position = tol_position
        self.tol_rotation = tol_rotation
        self.max_iterations = max_iterations
        self.damping = damping
        self.max_step = max_step
        self._data = robot.new_data()
        self._config = robot.configuration(np.clip(np.zeros(robot.nq), robot.lower, robot.upper))
        self._qi = robot.q_index
        self._vi = np.array(
            [robot.model.joints[robot.model.getJointId(n)].idx_v for n in robot.joint_names]
        )

    def _error(self, q: np.ndarray, target: pin.SE3) -> tuple[np.ndarray, pin.SE3]:
        """log6 of current^-1 target (in the frame), and current^-1 target itself."""
        self._config[self._qi] = q
        pin.forwardKinematics(self.robot.model, self._data, self._config)
        current = pin.updateFramePlacement(self.robot.model, self._data, self.fid)
        diff = current.actInv(target)
        return pin.log6(diff).vector, diff

    def solve(self, target: np.ndarray | pin.SE3, q0: np.ndarray) -> IKResult:
        """Joint values that put the frame at `target` (4x4 or SE3), starting from q0."""
        goal = target if isinstance(target, pin.SE3) else pin.SE3(np.asarray(target))
        lo, hi = self.robot.lower, self.robot.upper
        q = np.clip(np.asarray(q0, dtype=float), lo, hi)
        model, data = self.robot.model, self._data
        eye = np.eye(6)
        for it in range(self.max_iterations + 1):
            e, diff = self._error(q, goal)
            pos_err, rot_err = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
            if pos_err < self.tol_position and rot_err < self.tol_rotation:
                return IKResult(q, True, it, float(pos_err), float(rot_err))
            if it == self.max_iterations:
                break
            J = pin.computeFrameJacobian(model, data, self._config, self.fid, pin.LOCAL)[
                :, self._vi
            ]
            J = pin.Jlog6(diff.inverse()) @ J  # d log6 / dq, as in Pinocchio's IK example
            lam2 = self.damping * float(e @ e) + 1e-12
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * eye, e)
            norm = np.linalg.norm(dq)
            if norm > self.max_step:
                dq *= self.max_step / norm
            q = np.clip(q + dq, lo, hi)
        return IKResult(q, False, self.max_iterations, float(pos_err), float(rot_err))

    def track(self, targets: np.ndarray, q0: np.ndarray) -> tuple[np.ndarray, list[IKResult]]:
        """Solve a sequence of [N, 4, 4] targets, each warm-started from the previous answer."""
        q = np.asarray(q0, dtype=float)
        out = np.empty((len(targets), self.robot.nq))
        results = []
        for i, T in enumerate(targets):
            res = self.solve(T, q)
            out[i] = q = res.q
            results.append(res)
        return out, results
