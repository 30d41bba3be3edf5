"""Vectorised forward kinematics over many samples, read off a Robot's Pinocchio model.

Pinocchio's Python bindings have no batched FK, and a per-sample loop costs a few µs of
interpreter time per call. For serial chains of one-axis joints (revolute or prismatic, the
surgical arms and most manipulators), the chain is compiled here from the model's own joint
placements and axes into a product of [N, 4, 4] transforms evaluated with numpy. Pinocchio
stays the source of truth: the tests check this against `pinocchio.forwardKinematics`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robots import Robot

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_axis(jmodel) -> tuple[str, np.ndarray] | None:
    """('R'|'P', unit axis) for a one-axis joint, or None when the chain cannot be compiled."""
    short = jmodel.shortname()
    for kind, prefix in (("R", "JointModelR"), ("P", "JointModelP")):
        if short in (f"{prefix}X", f"{prefix}Y", f"{prefix}Z"):
            return kind, np.array(_AXES[short[-1]])
    if short == "JointModelRevoluteUnaligned":
        return "R", np.array(jmodel.axis)
    if short == "JointModelPrismaticUnaligned":
        return "P", np.array(jmodel.axis)
    return None


def _rotations(axis: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """[N, 3, 3] rotations by theta about a fixed unit axis (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s = np.sin(theta)[:, None, None]
    c = (1.0 - np.cos(theta))[:, None, None]
    return np.eye(3) + s * K + c * (K @ K)


class ChainFK:
    """Batch FK of one frame of a robot: `poses(Q)` maps [N, nq] joint values to [N, 4, 4].

    `Q` holds the robot's arm joints in `robot.joint_names` order (the jaw does not move the
    tool frame). Raises ValueError when the chain has a joint type it cannot vectorise.
    """

    def __init__(self, robot: Robot, frame: str | None = None) -> None:
        model = robot.model
        frame_obj = model.frames[robot.frame_id(frame or robot.tool_frame)]
        self.frame_placement = frame_obj.placement.homogeneous
        position = {n: i for i, n in enumerate(robot.joint_names)}
        chain = []
        jid = frame_obj.parentJoint
        while jid > 0:
            name = model.names[jid]
            spec = _joint_axis(model.joints[jid])
            if spec is None or name not in position:
                raise ValueError(f"joint {name!r} ({model.joints[jid].shortname()}) not batchable")
            chain.append((model.jointPlacements[jid].homogeneous, spec[0], spec[1], position[name]))
            jid = model.parents[jid]
        self.chain = chain[::-1]

    def poses(self, Q: np.ndarray) -> np.ndarray:
        n = Q.shape[0]
        T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        for placement, kind, axis, col in self.chain:
            motion = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            if kind == "R":
                motion[:, :3, :3] = _rotations(axis, Q[:, col])
            else:
                motion[:, :3, 3] = Q[:, col, None] * axis
            T = T @ placement @ motion
        return T @ self.frame_placement


def poses_with_pinocchio(robot: Robot, Q: np.ndarray, frame: str | None = None) -> np.ndarray:
    """Reference per-sample FK loop (used where ChainFK cannot compile a chain)."""
    data = robot.new_data()
    fid = robot.frame_id(frame or robot.tool_frame)
    out = np.empty((len(Q), 4, 4))
    for i, q in enumerate(Q):
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        out[i] = pin.updateFramePlacement(robot.model, data, fid).homogeneous
    return out


def batch_poses(robot: Robot, Q: np.ndarray, frame: str | None = None) -> np.ndarray:
    """[N, 4, 4] poses of a frame for joint rows Q: vectorised where the chain allows it."""
    try:
        return ChainFK(robot, frame).poses(np.asarray(Q, dtype=float))
    except ValueError:
        return poses_with_pinocchio(robot, Q, frame)
