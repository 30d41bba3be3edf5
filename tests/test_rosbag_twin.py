"""Imported bags through the monitor: the robot's own poses, setpoints and the jaw status
survive the log round trip; pose_consistency / tracking_error are envelope rules (batch and
streaming agree); a bag without a jaw never fires a jaw rule; replay and info take a bag."""

from __future__ import annotations

import json

import numpy as np

import robots
from monitors.envelope.envelope import Envelope
from monitors.envelope.robot_rows import kin_poses, sample_fields
from monitors.envelope.rules import JAW_RULES
from scenarios.faults import inject
from scenarios.schema import load_scenario
from tests.test_rosbag import dvrk_bag
from twin.cli import main
from twin.cli import rosbag as cli_rosbag
from twin.fk import batch_poses
from twin.kinematics import Twin
from twin.logs import read_log, write_trajectory
from viz.loops.replay_loop import LogSource, envelope_monitor

DELTA, ONSET = 0.05, 2.5  # encoder offset on outer_yaw (rad) from ONSET s


def _imported(tmp_path, **kw):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=4.0, **kw)
    cli_rosbag.import_rosbag(path, tmp_path / "log.mcap")
    return path, read_log(tmp_path / "log.mcap").require_trajectory()


def test_robot_data_and_jaw_status_survive_the_log_round_trip(tmp_path):
    _bag, traj = _imported(tmp_path)
    arm = traj.arms["right"]
    assert arm.jaw_known is False
    assert arm.measured_pose.shape == (len(traj), 4, 4)
    assert np.isfinite(arm.measured_pose).all(axis=(1, 2)).mean() > 0.95
    np.testing.assert_allclose(arm.setpoint_q[np.isfinite(arm.setpoint_q)].size % 6, 0)
    # and through a rewrite (what inject / slice do with the arms)
    cut = traj.slice(10, 200)
    write_trajectory(tmp_path / "again.mcap", cut)
    again = read_log(tmp_path / "again.mcap").require_trajectory().arms["right"]
    assert again.jaw_known is False
    np.testing.assert_allclose(again.measured_pose, cut.arms["right"].measured_pose, atol=1e-12)
    np.testing.assert_array_equal(again.setpoint_q, cut.arms["right"].setpoint_q)


def _batch_and_stream(traj):
    env = Envelope(traj.robots(), traj.rate_hz)
    kin = Twin.for_trajectory(traj).run(traj)
    batch = env.run(kin, traj)
    stream, extra = env.stream(), sample_fields(traj.arms)
    rows = []
    for i, t in enumerate(traj.t.tolist()):
        q = {a: j.q[i] for a, j in traj.arms.items()}
        jaw = {a: float(j.jaw[i]) for a, j in traj.arms.items()}
        fields = extra(i)
        s = stream.step(
            t,
            {a: k[i] for a, k in kin.arms.items()},
            q,
            jaw,
            pose_by_arm=fields.get("pose"),
            setpoint_by_arm=fields.get("setpoint"),
            jaw_unknown=fields.get("jaw_unknown", ()),
        )
        rows.append((s.values, s.violated))
    return env, batch, np.array([r[0] for r in rows]), np.array([r[1] for r in rows])


def test_encoder_offset_fires_pose_consistency_in_batch_and_stream(tmp_path):
    _bag, traj = _imported(tmp_path, offset=(0, DELTA, ONSET))
    env, batch, values, violated = _batch_and_stream(traj)
    np.testing.assert_allclose(values, batch.values, rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_array_equal(violated, batch.violated)
    fired = batch.rule_violated("pose_consistency", "right")
    t = traj.t
    assert not fired[t < ONSET].any()
    assert fired[t > ONSET + 0.1].mean() > 0.9
    first = t[np.argmax(fired)]
    assert ONSET <= first < ONSET + 0.06  # hold: 3 samples in a row
    # the fit window reports NaN, not a verdict
    col = batch.columns("pose_consistency", "right")
    assert np.isnan(batch.values[t <= 2.0][:, col]).all()
    # the setpoints are the true joints: tracking_error sees the offset on outer_yaw only,
    # below its 0.1 rad bound
    cols = batch.columns("tracking_error", "right")
    te = batch.values[:, cols]
    np.testing.assert_allclose(te[t > ONSET + 0.1, 0], DELTA, atol=1e-9)
    assert np.nanmax(te[t < ONSET]) < 1e-9 and not batch.violated[:, cols].any()


def test_a_bag_without_a_jaw_never_fires_a_jaw_rule(tmp_path):
    _bag, traj = _imported(tmp_path)
    env, batch, values, violated = _batch_and_stream(traj)
    for rule in JAW_RULES:
        cols = batch.columns(rule, "right")
        assert np.isnan(batch.values[:, cols]).all() and not batch.violated[:, cols].any()
        assert not violated[:, cols].any()
    assert not batch.rule_violated("pose_consistency").any()
    # a learned envelope on it has no grasper bounds (nothing to learn them from)
    env.fit([traj])
    assert np.isinf(env.upper_[0, 0, 0]) and np.isinf(env.lower_[0, 0, 0])


def test_info_and_replay_take_a_bag(tmp_path, capsys):
    bag, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", offset=(0, DELTA, 2.5))
    assert main(["info", str(bag), "--json", str(tmp_path / "info.json")]) == 0
    out = capsys.readouterr().out
    assert "pose_check: median" in out and "jaw unknown" in out
    info = json.loads((tmp_path / "info.json").read_text())
    assert info["path"] == str(bag) and info["rosbag"]["arms"]["right"]["jaw"] == "unknown"
    code = main(["replay", str(bag), "--fast", "--quiet", "--json", str(tmp_path / "r.json")])
    assert code == 0
    out = capsys.readouterr().out
    assert "jaw unknown" in out
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["complete"] and summary["samples"] == 300
    assert summary["skipped"] and "grasper_range" in summary["skipped"][0]


def test_replay_samples_of_an_offset_bag_fire_pose_consistency(tmp_path):
    """The replay's path: LogSource.samples -> Monitor.stream().step (alarms merge rules, so
    the verdicts are checked, not the alarm reasons)."""
    _bag, _traj = _imported(tmp_path, offset=(0, DELTA, ONSET))
    source = LogSource.open(tmp_path / "log.mcap")
    stream = envelope_monitor(source).stream()
    fired = [
        s.t
        for _, s in source.samples()
        if any(v.rule == "pose_consistency" for v in stream.step(s).violations)
    ]
    assert fired and ONSET <= fired[0] < ONSET + 0.06 and min(fired) >= ONSET


def test_an_encoder_offset_injected_into_an_imported_bag_fires_pose_consistency(tmp_path):
    """scenarios/faults.py on a healthy imported bag: the measured joints get the offset, the
    robot's own poses stay (the robot still reports where the tool is), the jaw stays unknown;
    the replay's stream of the rewritten log fires pose_consistency in the window only."""
    _bag, traj = _imported(tmp_path)
    spec = tmp_path / "yaw.yaml"
    spec.write_text(
        "id: yaw_encoder\nfaults:\n  - target: joint:outer_yaw\n    arm: right\n"
        "    window: {start_s: 2.5, end_s: 3.5}\n    value: {offset: 0.05}\n"
    )
    faulty = inject(traj, load_scenario(spec), np.random.default_rng(0))
    arm = faulty.arms["right"]
    assert arm.jaw_known is False
    np.testing.assert_array_equal(arm.measured_pose, traj.arms["right"].measured_pose)
    write_trajectory(tmp_path / "faulty.mcap", faulty)
    source = LogSource.open(tmp_path / "faulty.mcap")
    stream = envelope_monitor(source).stream()
    fired = np.array(
        [
            any(v.rule == "pose_consistency" for v in stream.step(s).violations)
            for _, s in source.samples()
        ]
    )
    t = source.t
    assert fired.any() and not fired[(t < 2.5) | (t > 3.5 + 0.02)].any()
    assert fired[(t > 2.55) & (t < 3.45)].all()


def test_the_twin_tool_pose_of_the_kinematics_is_batch_poses(tmp_path):
    """pose_consistency reads the twin's FK from its 19 variables: the same as twin.fk."""
    _bag, traj = _imported(tmp_path)
    kin = Twin.for_trajectory(traj).run(traj)
    T = batch_poses(robots.load("dvrk_psm"), traj.arms["right"].q)
    np.testing.assert_allclose(kin_poses(kin.arms["right"]), T, rtol=0, atol=1e-12)


def test_robot_checks_skip_equals_a_step_without_pose_or_setpoint():
    """`RobotCheckStream.skip` (the envelope's path for samples without robot data) keeps the
    hold rings as `step(..., None, None)` does, between samples that carry setpoints."""
    from monitors.envelope.robot_rows import RobotCheckStream
    from monitors.envelope.rules import EnvelopeConfig

    psm = robots.load("dvrk_psm")
    cfg = EnvelopeConfig()
    a = RobotCheckStream({"right": psm}, ("right",), cfg)
    b = RobotCheckStream({"right": psm}, ("right",), cfg)
    rng = np.random.default_rng(0)
    kin = {"right": np.zeros(19)}
    held = 0
    for i in range(40):
        q = {"right": rng.random(6)}
        if i % 7 < 4:  # setpoints on some samples only
            sp = {"right": q["right"] + rng.normal(0, 0.2, 6)}
            pa, ea = a.step(0.01 * i, kin, q, None, sp)
            pb, eb = b.step(0.01 * i, kin, q, None, sp)
        else:
            a.skip(0.01 * i)
            pb, eb = b.step(0.01 * i, kin, q, None, None)
            continue
        np.testing.assert_array_equal(ea, eb)
        held += np.isfinite(eb).any()
    assert held >= 10  # the hold saw values between the skipped samples
