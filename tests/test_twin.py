"""The twin: streaming equals batch, causal velocities, bad input, IK convergence."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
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
    """Both paths run the same compiled function per sample: the same bits."""
    traj = smooth_trajectory()
    twin = Twin.for_trajectory(traj)
    batch = twin.run(traj)
    streamed = stream(twin, traj)
    for arm in ARMS:
        np.testing.assert_array_equal(streamed[arm], batch.arms[arm])
        np.testing.assert_allclose(batch.arms[arm][:, GRIP], traj.arms[arm].jaw)
        for i in (0, 100, 399):
            pose = robots.load(ARMS[arm]).tool_pose(traj.arms[arm].q[i])
            np.testing.assert_allclose(batch.arms[arm][i, POS], pose[:3, 3], atol=1e-12)


def _pinocchio_rows(robot, t, Q, jaw) -> np.ndarray:
    """The 19 variables by pinocchio.forwardKinematics + pin.log3 per sample (the reference)."""
    model, data = robot.model, robot.new_data()
    out = np.zeros((len(t), 19))
    for i, q in enumerate(Q):
        pin.forwardKinematics(model, data, robot.configuration(q))
        M = pin.updateFramePlacement(model, data, robot.tool_frame_id)
        out[i, POS], out[i, 3:12], out[i, GRIP] = M.translation, M.rotation.reshape(9), jaw[i]
        if i:
            dt = t[i] - t[i - 1]
            out[i, VEL] = (out[i, POS] - out[i - 1, POS]) / dt
            R0 = out[i - 1, 3:12].reshape(3, 3)
            out[i, OMEGA] = pin.log3(M.rotation @ R0.T) / dt
    return out


@pytest.mark.parametrize("name", ["raven2_left", "raven2_right", "dvrk_psm", "example:panda"])
def test_compiled_chain_matches_pinocchio_on_random_configurations(name):
    robot = robots.load(name)
    rng = np.random.default_rng(3)
    n = 300
    Q = robot.lower + (robot.upper - robot.lower) * rng.random((n, robot.nq))  # jumps too
    t = np.cumsum(rng.uniform(5e-4, 2e-3, n))
    jaw = rng.random(n)
    k = Twin({"left": robot}).run(Trajectory(t, {"left": ArmJoints(name, Q, jaw)}))
    ref = _pinocchio_rows(robot, t, Q, jaw)
    np.testing.assert_allclose(k.arms["left"][:, :12], ref[:, :12], rtol=0, atol=1e-12)
    # velocities: differences of poses over ~1 ms, so the pose rounding is divided by dt
    np.testing.assert_allclose(k.arms["left"][:, 12:], ref[:, 12:], rtol=1e-9, atol=1e-8)


def test_log3_matches_pinocchio_from_zero_to_near_pi():
    from scipy.spatial.transform import Rotation

    from twin.fk_kernel import log3

    rng = np.random.default_rng(4)
    axes = rng.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1)[:, None]
    angles = np.r_[0.0, 1e-12, 1e-9, 1e-6, rng.uniform(0, np.pi, 40), np.pi - 1e-3,
                   np.pi - 1e-6, np.pi - 1e-9, rng.uniform(3.0, np.pi, 13)]  # fmt: skip
    for axis, angle in zip(axes, angles, strict=True):
        R = Rotation.from_rotvec(angle * axis).as_matrix()
        got = np.array(log3(*R.reshape(9)))
        np.testing.assert_allclose(got, pin.log3(R), rtol=0, atol=1e-9)
        np.testing.assert_allclose(got, angle * axis, rtol=0, atol=1e-8)


def test_an_arm_without_a_compiled_chain_goes_through_pinocchio():
    """The twin's fallback (a joint type ChainFK cannot take): Pinocchio per sample, in both
    paths, with the same velocities."""
    traj = smooth_trajectory(100)
    twin = Twin.for_trajectory(traj)
    compiled = twin.run(traj)
    twin.chains["left"] = None
    fallback = twin.run(traj)
    streamed = stream(twin, traj)
    np.testing.assert_array_equal(streamed["left"], fallback.arms["left"])
    np.testing.assert_allclose(fallback.arms["left"], compiled.arms["left"], atol=1e-9)
    np.testing.assert_array_equal(fallback.arms["right"], compiled.arms["right"])


def test_stream_rows_and_lists():
    """`step_rows` is the stream's buffer; `step` copies; lists of joint values are taken."""
    twin = Twin({"left": "raven2_left"})
    st = twin.stream()
    q = [0.5, 1.0, 0.4, 0.0, 0.0, 0.0]
    rows = st.step_rows(0.0, {"left": q}, {"left": 0.2}).copy()
    out = st.step(0.001, {"left": np.array(q) + 0.01}, {"left": 0.2})
    assert rows.shape == (1, 19) and out["left"].shape == (19,)
    assert not np.shares_memory(out["left"], st.step_rows(0.002, {"left": q}, {"left": 0.2}))
    assert np.all(out["left"][VEL] != 0)
    st.reset()
    assert np.all(st.step(0.0, {"left": q}, {"left": 0.2})["left"][VEL] == 0)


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
        ({"q": np.zeros(1)}, "arm 'left', sample 3: 1 joint values, robot 'raven2_left' has 6"),
        ({"q": 0.5}, "arm 'left', sample 3: 1 joint values, robot 'raven2_left' has 6"),
        ({"q": None}, "arm 'left', sample 3: 1 joint values"),
        ({"jaw": "open"}, "arm 'left', sample 3: jaw is not a number"),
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


def test_a_refused_sample_leaves_the_stream_as_it_was():
    twin = Twin(ARMS)
    q = {"left": np.full(6, 0.3), "right": np.full(6, 0.3)}
    jaw = {"left": 0.2, "right": 0.2}
    a, b = twin.stream(), twin.stream()
    a.step(0.001, q, jaw)
    b.step(0.001, q, jaw)
    bad = {"left": q["left"], "right": np.r_[0.3, np.nan, 0.3, 0.3, 0.3, 0.3]}
    with pytest.raises(TwinInputError, match="arm 'right', sample 1: non-finite"):
        a.step(0.002, bad, jaw)
    with pytest.raises(TwinInputError, match=r"sample 1: no joint values for arm\(s\) \['right'\]"):
        a.step(0.002, {"left": q["left"]}, jaw)
    moved = {arm: v + 0.01 for arm, v in q.items()}
    got, want = a.step(0.002, moved, jaw), b.step(0.002, moved, jaw)
    for arm in ARMS:
        np.testing.assert_array_equal(got[arm], want[arm])


def test_arm_rows_is_a_read_only_mapping_of_rows():
    from twin.kinematics import ArmRows

    rows = np.arange(38.0).reshape(2, 19)
    kin = ArmRows({"left": 0, "right": 1}, rows)
    assert list(kin) == ["left", "right"] and len(kin) == 2 and "right" in kin
    np.testing.assert_array_equal(kin["right"], rows[1])
    assert dict(kin).keys() == {"left", "right"} and kin.get("middle") is None
    with pytest.raises(KeyError):
        kin["middle"]
    with pytest.raises(TypeError):
        kin["left"] = rows[0]


def test_read_only_and_other_dtype_inputs_reuse_the_compiled_kernel():
    """numba compiles anew for each array type (a read-only array, decoded from a log, is one
    of its own; a compile takes seconds): the batch paths hand the kernels one type."""
    from monitors.envelope import kernel as envelope_kernel
    from monitors.envelope.envelope import Envelope
    from twin import fk_kernel

    traj = smooth_trajectory(30)
    twin = Twin.for_trajectory(traj)
    kin = twin.run(traj)
    env = Envelope(ARMS, 1000.0)
    env.run(kin, traj)
    frozen = {}
    for arm, j in traj.arms.items():
        q, jaw = j.q.astype(np.float32).astype(float), j.jaw.copy()
        q.flags.writeable = jaw.flags.writeable = False
        frozen[arm] = ArmJoints(j.robot, q, jaw)
    t = traj.t.copy()
    t.flags.writeable = False
    ro = Trajectory(t, frozen)
    kin_ro = twin.run(ro)
    env.run(type(kin)(t, kin_ro.arms), ro)
    assert len(fk_kernel.twin_run.signatures) == 1
    assert len(envelope_kernel.envelope_run.signatures) == 1
