"""The robots' published modified-DH tables: the one place these numbers live in code.

Sources (see ../shared/robots.md): the dVRK software's PSM.json and
LARGE_NEEDLE_DRIVER_400006.json for the Classic PSM, and the Raven II control software's
r2_kinematics / defines for the gold (left) and green (right) Raven arms. The URDF generator
(`robots.generate`) and the tests' independent DH forward kinematics both read these rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import pi, radians

import numpy as np


@dataclass(frozen=True)
class DHRow:
    """One modified-DH (Craig) row: T = RotX(alpha) TransX(a) RotZ(theta) TransZ(d).

    For a revolute joint theta = theta0 + offset + q and d = d0; for a prismatic joint
    d = d0 + offset + q and theta = theta0. `lower`/`upper` bound the joint value q
    in the robot's own convention (rad or m).
    """

    joint: str
    kind: str  # "R" revolute, "P" prismatic
    alpha: float
    a: float
    d0: float
    theta0: float
    offset: float
    lower: float
    upper: float

    @property
    def theta_const(self) -> float:
        """The constant part of theta (everything but q for a revolute joint)."""
        return self.theta0 + (self.offset if self.kind == "R" else 0.0)

    @property
    def d_const(self) -> float:
        """The constant part of d (everything but q for a prismatic joint)."""
        return self.d0 + (self.offset if self.kind == "P" else 0.0)


@dataclass(frozen=True)
class ArmSpec:
    """Everything the generator needs to write one arm's URDF."""

    name: str
    rows: tuple[DHRow, ...]
    tooltip_rotation: np.ndarray  # 3x3, tool_tip frame in the last DH frame
    jaw_lower: float  # grasper opening limits (rad)
    jaw_upper: float
    jaw_tip_offset: float | None  # metres along the tool_tip z axis, or None
    shaft_row: int  # index of the row whose z axis is the instrument shaft
    jaw_axis: tuple[float, float, float]  # direction the jaws extend, in the last DH frame
    description: str


_PSM_TOOLTIP = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])

DVRK_PSM = ArmSpec(
    name="dvrk_psm",
    rows=(
        DHRow("outer_yaw", "R", pi / 2, 0.0, 0.0, 0.0, pi / 2, -1.588, 1.588),
        DHRow("outer_pitch", "R", -pi / 2, 0.0, 0.0, 0.0, -pi / 2, -0.925025, 0.925025),
        DHRow("outer_insertion", "P", pi / 2, 0.0, 0.0, 0.0, -0.4318, 0.0, 0.240),
        DHRow("outer_roll", "R", 0.0, 0.0, 0.4162, 0.0, 0.0, -4.53786, 4.53786),
        DHRow("outer_wrist_pitch", "R", -pi / 2, 0.0, 0.0, 0.0, -pi / 2, -1.39626, 1.39626),
        DHRow("outer_wrist_yaw", "R", -pi / 2, 0.0091, 0.0, 0.0, -pi / 2, -1.39626, 1.39626),
    ),
    tooltip_rotation=_PSM_TOOLTIP,
    jaw_lower=-0.698132,
    jaw_upper=1.39626,
    jaw_tip_offset=0.0102,
    shaft_row=2,
    jaw_axis=(0.0, 1.0, 0.0),  # = the tooltip's z axis
    description="dVRK Classic PSM with Large Needle Driver 400006",
)


def _raven(name: str, side: str) -> ArmSpec:
    """Raven II arm; the software's joint2theta offsets are folded into theta0."""
    left = side == "left"
    rows = (
        # shoulder J0: theta1 = J0 + 205 deg (left) / J0 + 25 deg (right)
        DHRow(
            "shoulder",
            "R",
            0.0 if left else pi,
            0.0,
            0.0,
            radians(205.0 if left else 25.0),
            0.0,
            0.0,
            radians(90),
        ),
        # elbow J1: theta2 = J1 + 180 deg (left) / J1 (right)
        DHRow(
            "elbow",
            "R",
            radians(75),
            0.0,
            0.0,
            radians(180.0) if left else 0.0,
            0.0,
            radians(45),
            radians(135),
        ),
        # insertion J2 = d3; theta3 = +pi/2 (left) / -pi/2 (right)
        DHRow(
            "insertion",
            "P",
            radians(128 if left else 52),
            0.0,
            0.0,
            pi / 2 if left else -pi / 2,
            0.0,
            0.23,
            0.56,
        ),
        DHRow("tool_roll", "R", 0.0, 0.0, -0.47, 0.0, 0.0, radians(-182), radians(182)),
        # wrist J4: theta5 = J4 - 90 deg
        DHRow("wrist", "R", pi / 2, 0.0, 0.0, radians(-90), 0.0, radians(-70), radians(70)),
        # grasper yaw theta6 = (grasp2 - grasp1) / 2, each jaw +-105 deg
        DHRow("grasper_yaw", "R", pi / 2, 0.013, 0.0, 0.0, 0.0, radians(-105), radians(105)),
    )
    return ArmSpec(
        name=name,
        rows=rows,
        tooltip_rotation=np.eye(3),
        jaw_lower=0.0,
        jaw_upper=radians(105),
        jaw_tip_offset=None,
        shaft_row=2,
        jaw_axis=(1.0, 0.0, 0.0),  # along the wrist link a6, turning with theta6
        description=f"Raven II {side} arm ({'gold' if left else 'green'}), standard grasper",
    )


RAVEN2_LEFT = _raven("raven2_left", "left")
RAVEN2_RIGHT = _raven("raven2_right", "right")

ARMS: dict[str, ArmSpec] = {a.name: a for a in (DVRK_PSM, RAVEN2_LEFT, RAVEN2_RIGHT)}


def dh_transform(alpha: float, a: float, theta: float, d: float) -> np.ndarray:
    """RotX(alpha) TransX(a) RotZ(theta) TransZ(d) as a 4x4 matrix."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -sa * d],
            [st * sa, ct * sa, ca, ca * d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
