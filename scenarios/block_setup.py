"""The Block Transfer work cell: where each arm's base stands, and joints for a tool position.

The task is planned in a world frame (z up, table top at z = 0, x to the operator's right,
y away from the operator); each arm's base (its remote centre of motion) has a fixed world
placement per set-up ("raven2": two Raven II arms, "dvrk": two dVRK PSMs), from
`base_placements`. `natural_joints` puts a tool tip at a base-frame position with the wrist
joints given, which is how the planner (scenarios/block_transfer.py) makes its waypoint
orientations reachable by construction. docs/simulator.md describes the set-ups.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from scipy.spatial.transform import Rotation

import robots
from robots.errors import InputError

ARM_MODELS = {
    "raven2": {"left": "raven2_left", "right": "raven2_right"},
    "dvrk": {"left": "dvrk_psm", "right": "dvrk_psm"},
}
# Set-up names -> the robot model of each arm. World frame in m.
RCM = np.array([0.09, 0.0, 0.12])  # right arm's RCM; the left one is mirrored in x


class SimulationError(InputError, RuntimeError):
    """The generator cannot keep its guarantees for these settings (robot, rate, duration,
    seed): the settings are the user's, so the CLI reports it and exits 2."""


def _mirror_x(T: np.ndarray) -> np.ndarray:
    """Placement of the mirror-image arm: world x flipped, base y flipped (det stays +1)."""
    out = T.copy()
    out[:3, :3] = np.diag([-1.0, 1.0, 1.0]) @ T[:3, :3] @ np.diag([1.0, -1.0, 1.0])
    out[0, 3] = -T[0, 3]
    return out


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Right-handed frame whose first axis is a and whose second lies in the (a, b) plane."""
    a = a / np.linalg.norm(a)
    b = b - (b @ a) * a
    b = b / np.linalg.norm(b)
    return np.column_stack([a, b, np.cross(a, b)])


@cache
def _bases(robot: str) -> tuple[tuple[str, tuple], ...]:
    left = np.eye(4)
    left[:3, 3] = RCM * [-1.0, 1.0, 1.0]
    if robot == "raven2":
        # Chosen by a search over base rotations for the widest joint margins over the work
        # box x, y in +-45 mm, z in 0..65 mm (shoulder 0.19..1.30 rad, elbow 1.04..2.15 rad,
        # insertion 0.30..0.41 m with the natural wrist); rounded to 5 degrees.
        left[:3, :3] = Rotation.from_euler("ZYX", [135.0, -45.0, 40.0], degrees=True).as_matrix()
        right = _mirror_x(left)
    elif robot == "dvrk":
        # Shaft (base -z at zero joints) aimed from the RCM at the table centre, the outer-yaw
        # axis (base -y) as close to vertical as that allows.
        pm = robots.load("dvrk_psm")
        shaft = pm.tool_pose(np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0]))[:3, 3]
        mats = {}
        for arm, sign in (("left", -1.0), ("right", 1.0)):
            T = np.eye(4)
            T[:3, 3] = RCM * [sign, 1.0, 1.0]
            aim = np.array([0.0, 0.0, 0.02]) - T[:3, 3]
            T[:3, :3] = (
                _frame(aim, np.array([0.0, 0.0, 1.0])) @ _frame(shaft, np.array([0, -1.0, 0])).T
            )
            mats[arm] = T
        left, right = mats["left"], mats["right"]
    else:
        raise ValueError(f"unknown robot set-up {robot!r} (known: {', '.join(ARM_MODELS)})")
    return tuple((arm, tuple(map(tuple, T))) for arm, T in (("left", left), ("right", right)))


def base_placements(robot: str) -> dict[str, np.ndarray]:
    """World placement (4x4) of each arm's base frame for set-up "raven2" or "dvrk"."""
    return {arm: np.array(T) for arm, T in _bases(robot)}


def check_robot(robot: str) -> None:
    if robot not in ARM_MODELS:
        raise ValueError(f"unknown robot set-up {robot!r} (known: {', '.join(ARM_MODELS)})")


def natural_joints(
    robot: robots.Robot, p_base: np.ndarray, wrist: np.ndarray, q0: np.ndarray | None = None
) -> np.ndarray:
    """Joints that put the tool tip at p_base (base frame) with the wrist joints (3..5) fixed.

    Newton on the three positioning joints (two angles about the RCM and the insertion);
    the orientation is whatever the shaft and this wrist give, which is how waypoint
    orientations are made reachable by construction.
    """
    q = (robot.lower + robot.upper) / 2 if q0 is None else np.array(q0, dtype=float)
    q[3:] = wrist
    for _ in range(50):
        e = p_base - robot.tool_pose(q)[:3, 3]
        if np.linalg.norm(e) < 1e-10:
            return q
        q[:3] += np.linalg.solve(robot.jacobian(q)[:3, :3], e)
    raise SimulationError(f"{robot.name}: no joints reach {p_base} (residual {np.linalg.norm(e)})")
