"""The kinematic twin: trajectories and kinematics types, FK, velocities, IK, log I/O, CLI."""

from twin.kinematics import Twin
from twin.types import ArmJoints, Kinematics, Trajectory, TwinInputError

__all__ = ["ArmJoints", "Kinematics", "Trajectory", "Twin", "TwinInputError"]
