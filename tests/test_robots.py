"""The arm models: Pinocchio FK against an independent DH FK, frames, limits, Jacobians."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pinocchio as pin
import pytest

import robots
from robots.dh import ARMS, DVRK_PSM, RAVEN2_LEFT
from robots.generate import arm_urdf

NAMES = ["dvrk_psm", "raven2_left", "raven2_right"]


def dh_fk(spec, q: np.ndarray) -> np.ndarray:
    """Modified-DH forward kinematics written from the table, independent of URDF and Pinocchio."""

    def rot_x(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def rot_z(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def trans(x, z):
        T = np.eye(4)
        T[0, 3], T[2, 3] = x, z
        return T

    T = np.eye(4)
    for row, qi in zip(spec.rows, q, strict=True):
        theta = row.theta0 + (row.offset + qi if row.kind == "R" else 0.0)
        d = row.d0 + (row.offset + qi if row.kind == "P" else 0.0)
        T = T @ rot_x(row.alpha) @ trans(row.a, 0.0) @ rot_z(theta) @ trans(0.0, d)
    tip = np.eye(4)
    tip[:3, :3] = spec.tooltip_rotation
    return T @ tip


def random_q(robot, rng, n):
    return robot.lower + (robot.upper - robot.lower) * rng.random((n, robot.nq))


@pytest.mark.parametrize("name", NAMES)
def test_pinocchio_fk_matches_independent_dh(name):
    robot = robots.load(name)
    spec = ARMS[name]
    rng = np.random.default_rng(42)
    corners = np.array(list(itertools.product(*zip(robot.lower, robot.upper, strict=True))))
    for q in np.vstack([random_q(robot, rng, 1000), corners]):
        T = robot.tool_pose(q)
        ref = dh_fk(spec, q)
        np.testing.assert_allclose(T[:3, 3], ref[:3, 3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(T[:3, :3], ref[:3, :3], rtol=0, atol=1e-12)


def test_psm_golden_poses():
    psm = robots.load("dvrk_psm")
    np.testing.assert_allclose(psm.tool_pose(np.zeros(6))[:3, 3], [0, 0, 0.0065], atol=1e-12)
    q = np.array([0, 0, 0.12, 0, 0, 0])
    np.testing.assert_allclose(psm.tool_pose(q)[:3, 3], [0, 0, -0.1135], atol=1e-12)


def test_psm_jaw_tip_is_10_2_mm_along_the_jaw():
    psm = robots.load("dvrk_psm")
    rng = np.random.default_rng(3)
    for q in random_q(psm, rng, 50):
        tip, jaw = psm.tool_pose(q), psm.frame_pose("jaw_tip", q)
        np.testing.assert_allclose(jaw[:3, 3], tip[:3, 3] + 0.0102 * tip[:3, 2], atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_shaft_line_passes_through_the_rcm(name):
    robot = robots.load(name)
    spec = ARMS[name]
    shaft_frame = f"{spec.rows[spec.shaft_row].joint}_link"
    next_frame = f"{spec.rows[spec.shaft_row + 1].joint}_link"
    rng = np.random.default_rng(7)
    for q in random_q(robot, rng, 200):
        rcm = robot.frame_pose("rcm", q)[:3, 3]
        S = robot.frame_pose(shaft_frame, q)
        axis = S[:3, 2]
        for p in (S[:3, 3], robot.frame_pose(next_frame, q)[:3, 3]):
            assert np.linalg.norm(np.cross(p - rcm, axis)) < 1e-12


@pytest.mark.parametrize("name", NAMES)
def test_jacobian_matches_central_differences(name):
    robot = robots.load(name)
    rng = np.random.default_rng(11)
    h = 1e-6
    for q in robot.lower + (robot.upper - robot.lower) * (0.1 + 0.8 * rng.random((20, 6))):
        J = robot.jacobian(q)
        num = np.zeros((6, robot.nq))
        for k in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[k] = h
            Tp, Tm = robot.tool_pose(q + dq), robot.tool_pose(q - dq)
            num[:3, k] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            num[3:, k] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(J, num, atol=1e-7)


def test_names_dof_and_limits():
    psm = robots.load("dvrk_psm")
    assert psm.joint_names == tuple(r.joint for r in DVRK_PSM.rows)
    assert psm.nq == 6 and psm.tool_frame == "tool_tip"
    np.testing.assert_allclose(psm.lower, [-1.588, -0.925025, 0.0, -4.53786, -1.39626, -1.39626])
    np.testing.assert_allclose(psm.upper, [1.588, 0.925025, 0.24, 4.53786, 1.39626, 1.39626])
    assert (psm.jaw_lower, psm.jaw_upper) == pytest.approx((-0.698132, 1.39626))
    raven = robots.load("raven2_left")
    assert raven.joint_names == (
        "shoulder",
        "elbow",
        "insertion",
        "tool_roll",
        "wrist",
        "grasper_yaw",
    )
    np.testing.assert_allclose(
        np.degrees(raven.lower[[0, 1, 3, 4, 5]]), [0, 45, -182, -70, -105], atol=1e-12
    )
    assert (raven.lower[2], raven.upper[2]) == pytest.approx((0.23, 0.56))
    for name in NAMES:  # the jaw fingers are mimic joints: out of the configuration
        assert robots.load(name).model.nq == 7


def test_raven_joint_offsets_are_baked_in():
    """A Raven log's joint values drive the model directly: theta1 = J0 + 205 deg (left)."""
    raven = robots.load("raven2_left")
    q = np.array([0.3, 1.2, 0.4, 0.1, 0.2, -0.1])
    dh_theta_q = q.copy()  # the DH rows' theta0 holds the offsets
    assert RAVEN2_LEFT.rows[0].theta0 == pytest.approx(np.radians(205))
    np.testing.assert_allclose(raven.tool_pose(q), dh_fk(RAVEN2_LEFT, dh_theta_q), atol=1e-12)


def test_jaw_fingers_open_symmetrically():
    psm = robots.load("dvrk_psm")
    q = np.zeros(6)
    f1 = psm.frame_pose("jaw_1_link", q, jaw=0.6)
    f2 = psm.frame_pose("jaw_2_link", q, jaw=0.6)
    rel = np.linalg.inv(f2[:3, :3]) @ f1[:3, :3]
    assert pin.log3(rel) == pytest.approx([0, 0, 0.6], abs=1e-12)


_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _text_and_numbers(urdf: str) -> tuple[list[str], np.ndarray]:
    return _NUMBER.split(urdf), np.array([float(x) for x in _NUMBER.findall(urdf)])


def test_generated_urdfs_are_up_to_date():
    # the same text, and numbers equal to a few ulps: numpy's trigonometry may differ in the
    # last bit between CPUs (one arctan2 did between this project's two machines)
    for spec in ARMS.values():
        committed = (robots.model.URDF_DIR / f"{spec.name}.urdf").read_text()
        text, numbers = _text_and_numbers(committed)
        new_text, new_numbers = _text_and_numbers(arm_urdf(spec))
        stale = f"run `python -m robots.generate` ({spec.name})"
        assert text == new_text and numbers.shape == new_numbers.shape, stale
        assert np.allclose(numbers, new_numbers, rtol=1e-15, atol=1e-18), stale


def test_example_robot_data_arm_with_mimic_joint():
    panda = robots.load("example:panda")
    no_mimic = pin.buildModelFromUrdf(str(panda.urdf_path))
    assert no_mimic.nq == 9  # 7 arm joints + 2 fingers
    assert panda.model.nq == 8  # the second finger mimics the first
    T = panda.tool_pose(np.zeros(panda.nq))
    assert T.shape == (4, 4) and np.isfinite(T).all()


def test_unknown_robot_is_a_clear_error():
    with pytest.raises(robots.RobotError, match="unknown robot 'raven3'"):
        robots.load("raven3")
    with pytest.raises(robots.RobotError, match="no URDF named 'nope'"):
        robots.load("example:nope")
    with pytest.raises(robots.RobotError, match="takes 6 joint values"):
        robots.load("dvrk_psm").tool_pose(np.zeros(5))
