"""The twin: streaming equals batch, causal velocities, bad input, IK convergence."""

from __future__ import annotations

import numpy as np
import pytest

import robots
from twin import ArmJoints, Trajectory, Twin, TwinInputError
from twin.ik import IK
from twin.types import GRIP, OMEGA, POS, VEL

ARMS = {"left": "raven2_left", "right": "raven2_right"}


def smooth_trajectory(n: int = 400, seed: int = 0, irregular: bool = True) -> Trajectory:
    rng = np.random.default_rng(seed)
    dt = 1e-3 * (1 + (0.5 * rng.random(n) if irregular else 0))
    t = np.cumsum(dt)
    arms = {}
    for arm, name in ARMS.items():
        r = robots.load(name)
        mid, half = (r.lower + r.upper) / 2, (r.upper - r.lower) / 4
        phase = rng.random(r.nq) * 6
        q = mid + half * np.sin(2 * np.pi * 0.8 * t[:, None] + phase)
        arms[arm] = ArmJoints(name, q, 0.5 + 0.3 * np.sin(3 * t))
    return Trajectory(t, arms, meta={"robot": "raven2"})


def stream(twin: Twin, traj: Trajectory) -> dict[str, np.ndarray]:
    rows = {arm: [] for arm in traj.arms}
    ts = twin.stream()
    for i, t in enumerate(traj.t):
        out = ts.step(
            t,
            {a: j.q[i] for a, j in traj.arms.items()},
            {a: j.jaw[i] for a, j in traj.arms.items()},
        )
        for arm, v in out.items():
            rows[arm].append(v)
    return {arm: np.array(v) for arm, v in rows.items()}


def test_streaming_and_batch_agree():
    traj = smooth_trajectory()
    twin = Twin.for_trajectory(traj)
    batch = twin.run(traj)
    streamed = stream(twin, traj)
    for arm in ARMS:
        np.testing.assert_allclose(streamed[arm], batch.arms[arm], rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.arms[arm][:, GRIP], traj.arms[arm].jaw)
        for i in (0, 100, 399):
            pose = robots.load(ARMS[arm]).tool_pose(traj.arms[arm].q[i])
            np.testing.assert_allclose(batch.arms[arm][i, POS], pose[:3, 3], atol=1e-12)


def test_velocities_are_causal():
    traj = smooth_trajectory(200)
    changed = traj.arms["left"].q.copy()
    changed[150:] += 0.1
    other = Trajectory(
        traj.t, {**traj.arms, "left": ArmJoints("raven2_left", changed, traj.arms["left"].jaw)}
    )
    a, b = Twin(ARMS).run(traj), Twin(ARMS).run(other)
    np.testing.assert_array_equal(a.arms["left"][:150], b.arms["left"][:150])
    assert not np.allclose(a.arms["left"][150:], b.arms["left"][150:])


def test_velocity_values():
    """Insertion at constant speed -> linear velocity along the shaft; roll -> omega on it."""
    psm = robots.load("dvrk_psm")
    t = np.arange(50) * 1e-3
    q = np.tile([0.1, -0.2, 0.1, 0.0, 0.0, 0.0], (50, 1))
    q[:, 2] += 0.05 * t  # 5 cm/s insertion
    q[:, 3] += 2.0 * t  # 2 rad/s tool roll
    k = Twin({"left": psm}).run(Trajectory(t, {"left": ArmJoints("dvrk_psm", q, np.zeros(50))}))
    assert np.all(k.arms["left"][0, VEL] == 0) and np.all(k.arms["left"][0, OMEGA] == 0)
    shaft = psm.frame_pose("outer_insertion_link", q[10])[:3, 2]
    v, w = k.arms["left"][10, VEL], k.arms["left"][10, OMEGA]
    assert np.linalg.norm(v) == pytest.approx(0.05, rel=1e-6)
    assert abs(v @ shaft) == pytest.approx(0.05, rel=1e-6)  # along the shaft
    assert np.linalg.norm(w) == pytest.approx(2.0, rel=1e-6)
    assert abs(w @ shaft) == pytest.approx(2.0, rel=1e-6)


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"q": np.zeros(5)}, "arm 'left', sample 3: 5 joint values, robot 'raven2_left' has 6"),
        ({"q": np.array([0.5, 1.0, np.nan, 0, 0, 0])}, "arm 'left', sample 3: non-finite"),
        ({"jaw": np.inf}, "arm 'left', sample 3: non-finite"),
        ({"t": 0.001}, "sample 3: time 0.001 does not increase"),
    ],
)
def test_bad_streaming_input_names_arm_and_sample(bad, message):
    twin = Twin({"left": "raven2_left"}).stream()
    q = np.array([0.5, 1.0, 0.4, 0, 0, 0])
    for i in range(3):
        twin.step(0.001 * (i + 1), {"left": q}, {"left": 0.3})
    with pytest.raises(TwinInputError, match=message.replace("(", r"\(")):
        twin.step(bad.get("t", 0.004), {"left": bad.get("q", q)}, {"left": bad.get("jaw", 0.3)})


def test_bad_batch_input_names_arm_and_sample():
    traj = smooth_trajectory(20)
    q = traj.arms["right"].q.copy()
    q[7, 2] = np.nan
    bad = Trajectory(
        traj.t, {**traj.arms, "right": ArmJoints("raven2_right", q, traj.arms["right"].jaw)}
    )
    with pytest.raises(TwinInputError, match="arm 'right', sample 7: non-finite"):
        Twin(ARMS).run(bad)
    t = traj.t.copy()
    t[5] = t[4]
    with pytest.raises(TwinInputError, match="sample 5: time .* does not increase"):
        Twin(ARMS).run(Trajectory(t, traj.arms))
    short = {
        **traj.arms,
        "left": ArmJoints("raven2_left", traj.arms["left"].q[:, :4], traj.arms["left"].jaw),
    }
    with pytest.raises(TwinInputError, match="arm 'left': 4 joint values per sample"):
        Twin(ARMS).run(Trajectory(traj.t, short))
    with pytest.raises(robots.RobotError, match="unknown robot"):
        Twin({"left": "raven9"})


def test_twin_runs_an_example_robot_data_arm():
    panda = robots.load("example:panda")
    q = np.tile((panda.lower + panda.upper) / 2, (10, 1))
    traj = Trajectory(np.arange(10) * 0.01, {"left": ArmJoints("example:panda", q, np.zeros(10))})
    k = Twin({"left": panda}).run(traj)
    np.testing.assert_allclose(k.arms["left"][3, POS], panda.tool_pose(q[3])[:3, 3], atol=1e-12)


@pytest.mark.parametrize("name", ["dvrk_psm", "raven2_left", "raven2_right"])
def test_ik_converges_on_reachable_targets_near_the_start(name):
    robot = robots.load(name)
    ik = IK(robot)
    rng = np.random.default_rng(5)
    span = robot.upper - robot.lower
    ok, n = 0, 200
    for _ in range(n):
        q0 = robot.lower + span * (0.1 + 0.8 * rng.random(robot.nq))
        goal = np.clip(q0 + rng.normal(0, 0.02, robot.nq) * span, robot.lower, robot.upper)
        res = ik.solve(robot.tool_pose(goal), q0)
        reached = np.linalg.norm(robot.tool_pose(res.q)[:3, 3] - robot.tool_pose(goal)[:3, 3])
        ok += res.success and reached < 1e-6 and robot.within_limits(res.q)
    assert ok / n >= 0.99


def test_ik_track_follows_a_cartesian_path():
    psm = robots.load("dvrk_psm")
    q_path = np.linspace([0.1, 0.1, 0.10, 0.2, 0.1, -0.1], [0.3, -0.1, 0.14, 0.5, -0.2, 0.2], 60)
    targets = np.array([psm.tool_pose(q) for q in q_path])
    Q, results = IK(psm).track(targets, q_path[0])
    assert all(r.success for r in results)
    np.testing.assert_allclose(Q, q_path, atol=1e-5)


def test_rotation_angle_is_exact_from_zero_to_pi():
    from scipy.spatial.transform import Rotation

    from twin.kinematics import rotation_angle

    angles = np.array([0.0, 1e-9, 1e-4, 0.5, 2.0, np.pi - 1e-6])
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    Ra = Rotation.from_rotvec([[0.3, -0.2, 0.1]] * len(angles)).as_matrix()
    Rb = Ra @ Rotation.from_rotvec(angles[:, None] * axis).as_matrix()
    np.testing.assert_allclose(rotation_angle(Ra, Rb), angles, rtol=1e-6, atol=1e-12)
