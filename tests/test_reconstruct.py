"""Joint reconstruction from tool poses: synthetic recordings made from a known base and joints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import robots
from robots.dh import DVRK_PSM
from twin.fk import batch_poses
from twin.jigsaws.reconstruct import (
    COORDS,
    ReconstructionError,
    Settings,
    casadi_fk,
    perturb,
    reconstruct_arm,
    reconstruct_trial,
    recorded_poses,
    to_trajectory,
)
from twin.kinematics import Twin
from twin.types import GRIP, N_KIN, POS, ROT, Kinematics

FAST = Settings(n_pairs=24, n_worst=6, sweep_points=5)
JIGSAWS = Path(__file__).resolve().parents[2] / "shared" / "data" / "jigsaws" / "Needle_Passing"


def _base(rng: np.random.Generator) -> np.ndarray:
    """A tilted RCM pose some way from the origin of a 'recording frame'."""
    b = np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.6, 0.6, 3)])
    return perturb(np.eye(4), np.array([0.05, 0.03, 0.12, 0.0, 0.0, 0.0])) @ perturb(np.eye(4), b)


def _joints(robot: robots.Robot, n: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth joints inside the limits: sums of slow sines around the middle of each range."""
    t = np.arange(n) / 30.0
    mid = 0.5 * (robot.lower + robot.upper)
    half = 0.5 * (robot.upper - robot.lower)
    Q = np.empty((n, robot.nq))
    for j in range(robot.nq):
        f = rng.uniform(0.05, 0.4, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        Q[:, j] = mid[j] + half[j] * (
            0.3 * np.sin(2 * np.pi * f[0] * t + ph[0]) + 0.2 * np.sin(2 * np.pi * f[1] * t + ph[1])
        )
    return Q


def _recording(n: int = 240, seed: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kin [n, 19] in the recording frame, t, true base)."""
    rng = np.random.default_rng(seed)
    robot = robots.load("dvrk_psm")
    base = _base(rng)
    T = base @ batch_poses(robot, _joints(robot, n, rng))
    kin = np.zeros((n, N_KIN))
    kin[:, POS] = T[:, :3, 3]
    kin[:, ROT] = T[:, :3, :3].reshape(n, 9)  # row-major, as JIGSAWS and Kinematics store it
    kin[:, GRIP] = 0.3 + 0.2 * np.sin(np.arange(n) / 20.0)
    return kin, np.arange(n) / 30.0, base


@pytest.fixture(scope="module")
def synthetic():
    kin, t, base = _recording()
    return kin, t, base, reconstruct_arm(kin, t, settings=FAST)


def test_casadi_fk_matches_the_urdf_model():
    robot = robots.load("dvrk_psm")
    fk = casadi_fk(DVRK_PSM)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper)
        b = rng.uniform(-0.5, 0.5, 6)
        ref = perturb(np.eye(4), rng.uniform(-1, 1, 6))
        got = np.asarray(fk(ref, b, q))
        np.testing.assert_allclose(got, perturb(ref, b) @ robot.tool_pose(q), atol=1e-12)


def test_residuals_and_limits_on_synthetic_recording(synthetic):
    kin, t, _, rc = synthetic
    assert rc.q.shape == (len(t), 6)
    assert rc.position_residual.max() <= 1e-4  # 0.1 mm
    assert np.degrees(rc.orientation_residual.max()) <= 0.1
    assert rc.fraction_inside_limits == 1.0
    assert rc.min_margin_fraction > 0.0
    assert rc.margin.shape == rc.margin_fraction.shape == (6,)
    np.testing.assert_array_equal(rc.jaw, kin[:, GRIP])


def test_joint_stream_drives_the_twin_to_the_recorded_poses(synthetic):
    kin, t, _, rc = synthetic
    kinematics = Kinematics(t, {"left": kin})
    traj = to_trajectory(kinematics, {"left": rc})
    assert traj.arms["left"].robot == "dvrk_psm"
    out = Twin.for_trajectory(traj).run(traj).arms["left"]  # positions in the arm's base frame
    T = np.broadcast_to(np.eye(4), (len(t), 4, 4)).copy()
    T[:, :3, :3] = out[:, ROT].reshape(-1, 3, 3)
    T[:, :3, 3] = out[:, POS]
    T = np.asarray(traj.meta["base_pose"]["left"]) @ T
    rec = recorded_poses(kin)
    assert np.abs(T[:, :3, 3] - rec[:, :3, 3]).max() <= 1e-4
    assert np.abs(T[:, :3, :3] - rec[:, :3, :3]).max() <= np.radians(0.1)


def test_identifiability_sweep_is_finite_and_the_fit_is_its_minimum(synthetic):
    idf = synthetic[3].identifiability
    S = FAST.sweep_points
    for a in (idf.objective, idf.data_term, idf.prior_term, idf.min_margin, idf.offsets):
        assert a.shape == (6, S) and np.isfinite(a).all()
    assert np.isfinite(idf.curvature).all() and np.isfinite(idf.rise).all()
    np.testing.assert_allclose(idf.offsets[:3, -1], 0.02)
    np.testing.assert_allclose(idf.offsets[3:, -1], np.radians(10))
    # The fitted base is (to solver tolerance) the best point of every one-coordinate sweep.
    assert np.all(idf.objective >= idf.objective[:, [S // 2]] - 1e-6)
    # Every swept base still reproduces the poses: the residual alone cannot pin the base.
    assert idf.max_position_residual.max() < 1e-6
    assert set(idf.summary()) == set(COORDS)


def test_reconstruct_trial_does_both_arms():
    kin_l, t, _ = _recording(n=120, seed=5)
    kin_r, _, _ = _recording(n=120, seed=6)
    recon = reconstruct_trial(Kinematics(t, {"left": kin_l, "right": kin_r}), settings=FAST)
    assert set(recon) == {"left", "right"}
    traj = to_trajectory(Kinematics(t, {"left": kin_l, "right": kin_r}), recon)
    assert set(traj.arms) == {"left", "right"} and len(traj) == 120
    for rc in recon.values():
        assert rc.identifiability is not None and rc.position_residual.max() <= 1e-4


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda k, t: (k[:, :18], t), "must be"),
        (lambda k, t: (k, t[:-1]), "t has shape"),
        (lambda k, t: (np.where(np.arange(len(k))[:, None] == 7, np.nan, k), t), "frame 7"),
        (lambda k, t: (k, np.where(np.arange(len(t)) == 9, t[8], t)), "frame 9"),
        (lambda k, t: (np.where(np.arange(len(k))[:, None] == 4, 2 * k, k), t), "frame 4"),
        (lambda k, t: (k[:2], t[:2]), "at least 3"),
    ],
)
def test_bad_input_raises_clearly(mutate, message):
    kin, t, _ = _recording(n=30)
    bad_k, bad_t = mutate(kin.copy(), t.copy())
    with pytest.raises(ReconstructionError, match=message):
        reconstruct_arm(bad_k, bad_t, settings=FAST, sweep=False)


def test_unknown_robot_and_bad_nominal_raise():
    kin, t, _ = _recording(n=30)
    with pytest.raises(ReconstructionError, match="no DH table"):
        reconstruct_arm(kin, t, robot="nope", sweep=False)
    with pytest.raises(ReconstructionError, match="nominal"):
        reconstruct_arm(kin, t, nominal=np.eye(3), sweep=False)


@pytest.mark.skipif(not JIGSAWS.is_dir(), reason="shared JIGSAWS data not present")
def test_a_real_needle_passing_excerpt_meets_the_targets():
    path = JIGSAWS / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt.gz"
    kin = np.loadtxt(path, max_rows=300)[:, 38:57]  # PSM left, columns 39-57
    rc = reconstruct_arm(kin, np.arange(len(kin)) / 30.0, settings=FAST, sweep=False)
    assert rc.position_residual.max() <= 1e-4
    assert np.degrees(rc.orientation_residual.max()) <= 0.1
    assert rc.fraction_inside_limits == 1.0


def test_import_jigsaws_reconstruct_joints_writes_joint_states(tmp_path):
    """`twin import-jigsaws --reconstruct-joints` on a tiny folder made from known joints."""
    import json

    from twin.cli import main
    from twin.logs import read_log

    n = 150
    left, _, _ = _recording(n, seed=5)
    right, _, _ = _recording(n, seed=6)
    rows = np.zeros((n, 76))
    rows[:, 38:57], rows[:, 57:76] = left, right
    task = tmp_path / "Needle_Passing"
    (task / "kinematics" / "AllGestures").mkdir(parents=True)
    (task / "transcriptions").mkdir()
    np.savetxt(task / "kinematics" / "AllGestures" / "Needle_Passing_B001.txt", rows, fmt="%.9f")
    (task / "transcriptions" / "Needle_Passing_B001.txt").write_text("1 80 G1 \n81 150 G2 \n")
    out = tmp_path / "out"
    assert main(["import-jigsaws", str(task), "--out", str(out), "--reconstruct-joints"]) == 0
    log = read_log(out / "Needle_Passing_B001.mcap")
    traj = log.require_trajectory()
    assert traj.robots() == {"left": "dvrk_psm", "right": "dvrk_psm"}
    assert traj.arms["left"].q.shape == (n, 6)
    figures = json.loads((out / "index.json").read_text())["trials"][0]["reconstruction"]
    for arm in ("left", "right"):
        assert figures[arm]["position_residual_max_mm"] < 0.1
        assert figures[arm]["inside_limits"] == 1.0
