"""Block Transfer simulator: gesture order, joint limits, smoothness, grasper profile,
contact with block and receptacle, determinism, subject styles, the `twin simulate` CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

import robots
from scenarios import block_transfer as bt
from scenarios.motion import CartesianPath, Move, Profile, min_jerk
from scenarios.subjects import PRESETS, subject_style
from twin.cli import main
from twin.fk import batch_poses

RATE = 100.0  # Hz: fast tests; the 1 kHz path is the same code with a spline on top
DUR = 14.0


def demo(robot="raven2", subject=1, trial=1, seed=0, **kw):
    kw.setdefault("duration_s", DUR)
    return bt.simulate_demo(robot, subject, trial, bt.demo_rng(seed, subject, trial), RATE, **kw)


@pytest.fixture(scope="module")
def demos():
    """Both set-ups, both subjects, both transfer arms."""
    return [
        demo(robot, subject, trial)
        for robot in ("raven2", "dvrk")
        for subject, trial in ((1, 1), (2, 2), (2, 3))
    ]


def test_min_jerk_and_profile_end_at_rest():
    s = np.linspace(0, 1, 1001)
    x = min_jerk(s)
    assert x[0] == 0 and x[-1] == 1 and np.all(np.diff(x) >= 0)
    v = np.gradient(x, s)
    assert abs(v[0]) < 1e-3 and abs(v[-1]) < 1e-3 and abs(v.max() - 1.875) < 1e-3
    p = Profile((0.0, 1.0, 2.0), (0.2, 0.2, 1.2)).sample(np.array([-1.0, 0.5, 1.5, 2.0, 9.0]))
    assert np.allclose(p, [0.2, 0.2, 0.7, 1.2, 1.2])


def test_cartesian_path_holds_between_moves_and_passes_the_via_point():
    from scipy.spatial.transform import Rotation

    r0, r1 = Rotation.identity(), Rotation.from_rotvec([0, 0, 0.5])
    m = Move(1.0, 2.0, np.zeros(3), np.array([1.0, 0, 0]), np.array([0.5, 0.2, 0]), r0, r1)
    path = CartesianPath(np.zeros(3), r0, [m])
    pos, rot = path.sample(np.array([0.0, 1.5, 3.0]))
    assert np.allclose(pos[0], 0) and np.allclose(pos[2], [1, 0, 0])
    assert np.allclose(pos[1], [0.5, 0.2, 0])  # the via point, at half time
    assert np.allclose(rot[2], r1.as_matrix())
    with pytest.raises(ValueError, match="overlap"):
        CartesianPath(np.zeros(3), r0, [m, Move(1.5, 2.5, *[np.zeros(3)] * 3, r0, r1)])


def test_gestures_in_order_covering_the_demo(demos):
    for d in demos:
        g = d.gesture
        assert g[0] == "G12" and g[-1] == "G11" and (g != "").all()
        change = np.flatnonzero(g[1:] != g[:-1]) + 1
        assert [g[0], *g[change]] == list(bt.GESTURES)  # each gesture once, in order
        T = d.duration
        spans = d.meta["gestures"]
        assert spans["G12"][0] == 0 and abs(spans["G11"][1] - T) < 1e-9
        assert 0.43 <= spans["G5"][0] / T <= 0.52 and 0.68 <= spans["G5"][1] / T <= 0.76
        for name, (a, b) in spans.items():
            inside = (d.t > a + 0.02) & (d.t < b - 0.02)
            assert (g[inside] == name).all()


def test_joint_limits_and_ik(demos):
    for d in demos:
        for arm, a in d.arms.items():
            r = robots.load(a.robot)
            assert np.all(a.q >= r.lower) and np.all(a.q <= r.upper), (d.meta["robot"], arm)
            assert np.all(a.jaw >= r.jaw_lower) and np.all(a.jaw <= r.jaw_upper)
            ik = d.meta["ik"][arm]
            assert ik["max_ik_position_error"] < 1e-7 and ik["max_ik_rotation_error"] < 1e-6
            assert ik["min_relative_joint_margin"] > 0.05


def test_joint_and_tool_streams_are_smooth(demos):
    dt = 1.0 / RATE
    for d in demos:
        world = bt.world_tool_positions(d)
        for arm, a in d.arms.items():
            qd = np.diff(a.q, axis=0) / dt
            assert np.abs(qd).max() < 1.5  # rad/s or m/s, the Raven's limit is 3 rad/s
            v = np.diff(world[arm], axis=0) / dt
            assert np.linalg.norm(v, axis=1).max() < 0.15  # m/s (plan <= 0.1 plus tremor)
            acc = np.diff(v, axis=0) / dt
            # Tremor (<= 0.3 mm at <= 12 Hz) is ~1.7 m/s^2 at most; a 0.3 mm jump at 100 Hz is 3.
            assert np.linalg.norm(acc, axis=1).max() < 3.0
            assert np.abs(np.diff(a.jaw)).max() / dt < 6.0  # rad/s: ~4 at the fastest release


def test_grasper_profile(demos):
    for d in demos:
        m, t = d.meta, d.t
        jaw = d.arms[m["transfer_arm"]].jaw
        grip = m["grip_angle"]
        assert 0.15 <= grip <= 0.30
        hold = (t > m["grasp_time"] + 0.05) & (t < m["release_time"][0])
        assert np.isin(d.gesture[hold], ["G2", "G6", "G5", "G11"]).all()
        assert np.abs(jaw[hold] - grip).max() < 1e-6
        assert np.isin(["G6", "G5"], d.gesture[hold]).all()
        g2 = t >= m["gestures"]["G2"][0]
        approach = jaw[np.flatnonzero(g2)[0]]  # open while approaching
        assert 0.6 <= approach <= 1.0 and np.isclose(approach, m["approach_angle"])
        rel0, rel1 = np.array(m["release_time"]) / d.duration
        assert 0.72 <= rel0 and rel1 <= 0.85
        after = t >= m["release_time"][1]
        assert np.allclose(jaw[after], m["release_angle"]) and 1.1 <= m["release_angle"] <= 1.4


def test_tool_reaches_block_and_receptacle(demos):
    for d in demos:
        m, t = d.meta, d.t
        tip = bt.world_tool_positions(d)[m["transfer_arm"]]
        i_grasp = np.searchsorted(t, m["grasp_time"])
        block = np.array(m["block"]["position"])
        assert np.linalg.norm(tip[i_grasp] - block) < 2e-3
        rel = (t >= m["release_time"][0]) & (t <= m["release_time"][1])
        rec = np.array(m["receptacle"]["position"])
        horizontal = np.linalg.norm(tip[rel, :2] - rec[:2], axis=1)
        assert horizontal.max() < 0.5 * m["receptacle"]["radius"]
        height = tip[rel, 2] - rec[2]
        assert (height > 0).all() and (height < 0.02).all()
        assert np.linalg.norm(tip[rel] - np.array(m["release_point"]), axis=1).max() < 2e-3
        assert np.linalg.norm(tip[-1] - np.array(m["end_point"])) < 2e-3
        # the support arm stays near its hover point, well away from the block
        other = bt.world_tool_positions(d)[m["support_arm"]]
        assert np.ptp(other, axis=0).max() < 0.025


def test_world_positions_are_base_times_fk(demos):
    d = demos[0]
    for arm, a in d.arms.items():
        B = np.array(d.meta["bases"][arm])
        T = B @ batch_poses(robots.load(a.robot), a.q[::50])
        assert np.allclose(bt.world_tool_positions(d)[arm][::50], T[:, :3, 3])


def test_meta_is_json_and_complete(demos):
    keys = {"robot", "task", "subject", "trial", "rate_hz", "seed", "generator", "bases"}
    keys |= {"transfer_arm", "block", "receptacle", "end_point", "grip_angle", "gestures"}
    for d in demos:
        m = json.loads(json.dumps(d.meta))
        assert keys <= set(m) and m["task"] == "block_transfer"
        assert m["robot"] in ("raven2", "dvrk") and np.array(m["bases"]["left"]).shape == (4, 4)
    assert {d.meta["transfer_arm"] for d in demos} == {"left", "right"}


def test_interpolated_stream_follows_the_plan():
    d = bt.simulate_demo("dvrk", 2, 1, bt.demo_rng(3, 2, 1), 400.0, duration_s=10.0, ik_rate_hz=100)
    for arm in d.arms:
        ik = d.meta["ik"][arm]
        assert ik["ik_rate_hz"] == 100 and ik["solves"] == 1001
        assert ik["max_stream_position_error"] < bt.MAX_STREAM_ERROR
    assert len(d) == 4001


def test_determinism_by_seed():
    a, b, c = demo(seed=5), demo(seed=5), demo(seed=6)
    for arm in a.arms:
        assert np.array_equal(a.arms[arm].q, b.arms[arm].q)
        assert np.array_equal(a.arms[arm].jaw, b.arms[arm].jaw)
        assert not np.allclose(a.arms[arm].q, c.arms[arm].q)
    assert a.meta == b.meta and a.meta["block"] != c.meta["block"]
    # a set is its demos, each regenerated alone from (seed, subject, trial)
    s = bt.simulate_set("raven2", 2, 3, seed=5, rate_hz=RATE, progress=False, duration_s=DUR)
    assert [(x.meta["subject"], x.meta["trial"]) for x in s] == [("S1", 1), ("S1", 2), ("S2", 1)]
    assert np.array_equal(s[0].arms["left"].q, a.arms["left"].q)


def test_subjects_differ_in_style():
    durations = {
        s: [
            bt.simulate_demo("raven2", s, k, bt.demo_rng(0, s, k), 50.0).duration for k in (1, 2, 3)
        ]
        for s in (1, 2)
    }
    assert max(durations[1]) < min(durations[2])
    assert len(set(durations[1])) == 3  # and demonstrations differ within a subject
    assert PRESETS[1].grip_angle != PRESETS[2].grip_angle
    s7 = subject_style(7)
    assert s7 == subject_style(7) and s7.name == "S7" and s7 != subject_style(8)
    assert 1e-4 <= s7.tremor_amplitude <= 3e-4 and 8 <= s7.tremor_hz <= 12
    with pytest.raises(ValueError):
        subject_style(0)


def test_demo_plan_and_bad_input():
    assert bt.demo_plan(2, 20).count((1, 10)) == 1 and len(bt.demo_plan(2, 20)) == 20
    assert [s for s, _ in bt.demo_plan(3, 4)] == [1, 1, 2, 3]
    with pytest.raises(ValueError, match="unknown robot"):
        demo(robot="ur5")
    with pytest.raises(ValueError, match="transfer_arm"):
        demo(transfer_arm="middle")
    with pytest.raises(ValueError, match="duration_s"):
        demo(duration_s=4.0)


def test_cli_writes_identical_mcap_for_the_same_seed(tmp_path, capsys):
    from twin.logs import read_log

    args = ["simulate", "--robot", "dvrk", "--subjects", "2", "--demos", "2", "--seed", "4"]
    args += ["--rate", "100", "--duration", "10"]
    assert main(args + ["--out", str(tmp_path / "a"), "--json", str(tmp_path / "s.json")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "2 demonstrations by 2 subjects" in out and "IK:" in out
    files = sorted(p.name for p in (tmp_path / "a").glob("*.mcap"))
    assert files == ["block_transfer_dvrk_S1_T01.mcap", "block_transfer_dvrk_S2_T01.mcap"]
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    log = read_log(tmp_path / "a" / files[1])
    ref = bt.simulate_demo("dvrk", 2, 1, bt.demo_rng(4, 2, 1), 100.0, duration_s=10.0)
    assert np.array_equal(log.trajectory.arms["right"].q, ref.arms["right"].q)
    assert (log.gesture == ref.gesture).all() and log.meta["gestures"] == ref.meta["gestures"]
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["demos"] == 2 and summary["max_stream_position_error"] < 5e-5


def test_cli_rejects_bad_flags(tmp_path, capsys):
    base = ["simulate", "--out", str(tmp_path)]
    assert main(base + ["--demos", "0"]) == 2
    assert main(base + ["--rate", "0"]) == 2
    assert main(base + ["--duration", "3"]) == 2
    assert main(base + ["--task", "suturing"]) == 2
    assert "twin simulate: error:" in capsys.readouterr().err
