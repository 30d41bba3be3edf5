"""`twin replay`: a log through MonitorStream.step, the MCAP it writes, the summary, bad input."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twin.cli import main
from twin.kinematics import Twin
from twin.logs import read_log, write_trajectory
from twin.types import Trajectory
from viz.loops.replay_loop import (
    LogSource,
    Replay,
    ReplayWriter,
    StatusLine,
    summarize,
    summary_lines,
)

ROOT = Path(__file__).resolve().parents[1]
RATE = 100.0


@pytest.fixture(scope="module")
def logs(sim_logs):
    """A faulty (grasper opens in G5) and two clean 100 Hz demonstrations, as MCAP logs."""
    return sim_logs


def test_envelope_only_replay_writes_foxglove_topics(logs, tmp_path, capsys):
    out, js = tmp_path / "out.mcap", tmp_path / "s.json"
    rc = main(["replay", str(logs["faulty"]), "--fast", "--out", str(out), "--json", str(js)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "robot envelope rules only" in text
    assert "erroneous gestures: 1 labelled" in text
    log = read_log(out)
    n = len(logs["traj"])
    for topic in ("/robot/joint_states", "/robot/left/tool_pose", "/robot/right/tool_pose"):
        assert log.topics[topic] == n
    assert log.topics["/labels/gesture"] == 5 and "/faults" in log.topics
    np.testing.assert_array_equal(log.trajectory.arms["left"].q, logs["traj"].arms["left"].q)
    np.testing.assert_array_equal(log.gesture, logs["traj"].gesture)
    np.testing.assert_array_equal(log.erroneous, logs["traj"].erroneous)
    # the tool pose is the twin's: the tool tip of the arm model in its base frame
    import robots

    r = robots.load("raven2_left")
    T = r.tool_pose(logs["traj"].arms["left"].q[500])
    np.testing.assert_allclose(log.tool_poses["left"][1][500][:3, 3], T[:3, 3], atol=1e-9)
    s = json.loads(js.read_text())
    assert s["envelope_only"] and s["samples"] == n and s["complete"]
    assert s["erroneous_gestures"][0]["gesture"] == "G5"


def test_streamed_alarms_match_the_batch_monitor_and_go_to_mcap(
    clean_envelope_monitor, logs, tmp_path
):
    monitor = clean_envelope_monitor
    source = LogSource.open(logs["faulty"])
    writer = ReplayWriter(tmp_path / "o.mcap", source, monitor)
    result = Replay(source, monitor, fast=True, writer=writer).run()
    batch = monitor.run(source.recording())
    assert batch.alarms, "the learned G5 envelope must catch the grasper opening"
    got = [(a["start"], a["gesture"], a["source"]) for a in result.alarms]
    assert got == [(a.start, a.gesture, a.source) for a in batch.alarms]
    np.testing.assert_array_equal(result.alarm, batch.alarm)
    log = read_log(tmp_path / "o.mcap")
    starts = [a for a in log.alarms if a["event"] == "start"]
    ends = [a for a in log.alarms if a["event"] == "end"]
    assert [(a["start"], a["source"]) for a in starts] == [(a[0], a[2]) for a in got]
    assert len(ends) == sum(a.end is not None for a in batch.alarms)
    assert sum("alarm start" in m["message"] for m in log.messages) == len(starts)
    s = summarize(result)
    g5 = s["erroneous_gestures"][0]
    assert g5["detected"] and g5["reaction_ms"] is not None
    assert s["alarms_by_gesture"]["G5"]
    lines = "\n".join(summary_lines(s))
    assert "1 detected, 0 missed" in lines and "reaction" in lines


def test_kinematics_level_log_replays(logs, tmp_path, capsys):
    traj = logs["clean"][0]
    kin = Twin.for_trajectory(traj).run(traj)
    bare = Trajectory(traj.t, {}, gesture=traj.gesture, meta={"rate_hz": RATE})
    path = write_trajectory(tmp_path / "kin.mcap", bare, kin)
    out = tmp_path / "kin_out.mcap"
    assert main(["replay", str(path), "--fast", "--out", str(out)]) == 0
    log = read_log(out)
    assert log.topics["/robot/left/kinematics"] == len(traj)
    np.testing.assert_array_equal(log.kinematics.arms["left"], kin.arms["left"])


def test_status_line_rewrites_in_place_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    s = Tty()
    line = StatusLine(s)
    line.update(1.0, "G5", 0.25, [], force=True)
    line.update(1.01, "G5", 0.5, [])  # throttled: within 0.1 s
    line.event("ALARM x")
    line.update(2.0, "G6", 0.75, ["envelope"], force=True)
    line.done()
    text = s.getvalue()
    assert text.count("\r") >= 3 and "ALARM x\n" in text
    assert "p_unsafe 0.50" not in text and "alarms: envelope" in text


def test_paced_replay_follows_the_speed(clean_envelope_monitor, logs):
    source = LogSource.open(logs["faulty"])
    monitor = clean_envelope_monitor
    t0 = time.perf_counter()
    Replay(source, monitor, speed=8.0).run()
    wall = time.perf_counter() - t0
    assert 12.0 / 8.0 * 0.9 < wall < 12.0 / 8.0 + 2.0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--fast", "--setup", "hybrid"], "--setup hybrid needs --models"),
        (["--fast", "--models", "/nonexistent/models"], "not a model folder"),
        (["--speed", "0"], "--speed must be in"),
    ],
)
def test_bad_flags_exit_2(logs, argv, message, capsys):
    assert main(["replay", str(logs["faulty"]), *argv]) == 2
    assert message in capsys.readouterr().err


def test_corrupt_log_exits_2_with_the_file_named(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["replay", str(bad), "--fast"]) == 2
    err = capsys.readouterr().err
    assert "bad.mcap" in err and "Traceback" not in err


def test_ctrl_c_leaves_a_complete_output(logs, tmp_path):
    out = tmp_path / "int.mcap"
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(logs["faulty"]), "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()  # "no --models: ...": the replay starts now
    assert b"envelope rules only" in first
    partial = out.with_name(out.name + ".partial")
    deadline = time.monotonic() + 30  # a loaded machine may take a while to get going
    while not partial.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)  # about 1.5 s of the 12 s log at 1x
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode == 130, stdout
    assert b"stopped early (interrupted)" in stdout
    log = read_log(out)  # a complete file under its final name
    assert not os.path.exists(str(out) + ".partial")
    n = log.topics["/robot/joint_states"]
    assert 10 < n < len(logs["traj"])
    assert any("interrupted" in m["message"] for m in log.messages)
