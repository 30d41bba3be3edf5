"""Live monitoring over real DDS on the loopback interface (`twin monitor`, docs/live.md): a
simulated faulty log published by `--source replay:` in one process and monitored by
`--source ros2` in another gives the alarms `twin replay` gives on the same log; a publisher
that stops raises `stream_stalled`; SIGTERM stops both cleanly, their files complete.
Each test uses its own random DDS domain. Skipped only where DDS cannot start here."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cyclonedds.core import Listener
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from scenarios.consequence import label
from scenarios.faults import inject
from scenarios.schema import load_scenario
from tests.conftest import ROOT, sim_demo
from twin.cli import main
from twin.logs import read_log, write_trajectory
from twin.ros.dds import DdsError, String, dds_topic, participant, ros_qos

TIME_TOL_S = 1e-6  # alarm times: the same samples on the same timeline (stamps are whole ns)
NOISE = """id: noisy_g6
description: strong joint noise while lifting (test)
faults:
  - target: noise
    arm: transfer
    window: {at: G6}
    sigma: 0.02
    sigma_jaw: 0.02
"""
ARMS = ["--robot", "raven2", "--arms", "PSM1=left,PSM2=right"]


@pytest.fixture(scope="module")
def faulty(tmp_path_factory) -> Path:
    """A 12 s, 100 Hz two-arm Raven II demo with strong joint noise in G6 (envelope alarms)."""
    d = tmp_path_factory.mktemp("live")
    (d / "noise.yaml").write_text(NOISE)
    traj = label(inject(sim_demo(1, 1), load_scenario(d / "noise.yaml"), np.random.default_rng(0)))
    write_trajectory(d / "faulty.mcap", traj)
    return d / "faulty.mcap"


@pytest.fixture
def domain():
    """A random DDS domain, and a participant on it (skip where DDS cannot start)."""
    dom = random.randint(1, 200)
    try:
        dp = participant(dom)
    except DdsError as exc:
        pytest.skip(f"DDS cannot start here: {exc}")
    return dom, dp


class Collector:
    """JSON messages of a std_msgs/String topic, read over DDS by the test itself."""

    def __init__(self, dp, ros_topic: str) -> None:
        self.items: list[dict] = []
        self._lock = threading.Lock()

        def on_data(reader):
            with self._lock:
                self.items += [json.loads(m.data) for m in reader.take(N=256) if hasattr(m, "data")]

        topic = Topic(dp, dds_topic(ros_topic), String, qos=ros_qos())
        self.reader = DataReader(
            dp, topic, qos=ros_qos(), listener=Listener(on_data_available=on_data)
        )

    def wait(self, pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if any(pred(x) for x in self.items):
                    return True
            time.sleep(0.05)
        return False


def _twin(*argv: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "twin.cli", "monitor", *argv]
    return subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def _stop(p: subprocess.Popen, timeout: float = 20) -> tuple[int, str]:
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=timeout)
    return p.returncode, out


def test_live_alarms_equal_replay_and_stalls_are_alarms(faulty, domain, tmp_path):
    dom, dp = domain
    js = tmp_path / "replay.json"
    assert main(["replay", str(faulty), "--fast", "--quiet", "--json", str(js)]) == 0
    expected = json.loads(js.read_text())["alarms"]
    assert expected, "the faulty log must raise envelope alarms"

    alarms, status = Collector(dp, "/twin/alarm"), Collector(dp, "/twin/status")
    out, summary = tmp_path / "live.mcap", tmp_path / "live.json"
    mon = _twin("--source", f"ros2:{dom}", *ARMS, "--rate", "100", "--out", str(out),
                "--json", str(summary))  # fmt: skip
    try:
        assert status.wait(lambda s: s["state"] == "ready", 30), "no heartbeat"
        pub = _twin("--source", f"replay:{faulty}", "--domain", str(dom), *ARMS[2:],
                    "--speed", "2", "--wait", "30")  # fmt: skip
        text, _ = pub.communicate(timeout=60)
        assert pub.returncode == 0, text
        assert "published 1201 of 1201 samples" in text
        # the publisher has stopped: the stream is stalled
        assert alarms.wait(lambda a: a["rule"] == "stream_stalled" and a["t"] > 11.9, 10)
    finally:
        rc, text = _stop(mon)
    assert rc == 0, text
    s = json.loads(summary.read_text())
    assert s["samples"] == 1201 and s["dropped"] == 0 and s["unpaired"] == 0, s
    got = [a for a in s["alarms"] if a["source"] != "stream"]
    starts = [a for a in got if a["event"] == "start"]
    assert len(starts) == len(expected)
    for a, e in zip(starts, expected, strict=True):
        assert a["reason"] == e["reason"] and a["source"] == e["source"]
        assert abs(a["start"] - e["start"]) <= TIME_TOL_S
    ends = {a["start"]: a["end"] for a in got if a["event"] == "end"}
    for e in expected:
        if e["end"] is not None:
            assert any(abs(k - e["start"]) <= TIME_TOL_S and abs(v - e["end"]) <= TIME_TOL_S
                       for k, v in ends.items())  # fmt: skip
    # what went out on /twin/alarm is what the summary lists; the heartbeat ran at ~10 Hz
    assert alarms.wait(lambda a: True, 1)
    assert [(a["event"], a["start"]) for a in alarms.items] == [
        (a["event"], a["start"]) for a in s["alarms"]
    ]
    assert len(status.items) >= 50 and status.items[-1]["state"] == "stopped"
    log = read_log(out)  # complete and readable
    assert len(log.t) == 1201
    assert log.topics["/monitor/alarm"] == len(s["alarms"])


def test_sigterm_stops_publisher_and_monitor_cleanly(faulty, domain, tmp_path):
    dom, dp = domain
    alarms, status = Collector(dp, "/twin/alarm"), Collector(dp, "/twin/status")
    out = tmp_path / "live.mcap"
    mon = _twin("--source", f"ros2:{dom}", *ARMS, "--rate", "100", "--out", str(out))
    pub = None
    try:
        assert status.wait(lambda s: s["state"] == "ready", 30), "no heartbeat"
        pub = _twin("--source", f"replay:{faulty}", "--domain", str(dom), *ARMS[2:],
                    "--wait", "30")  # fmt: skip
        assert status.wait(lambda s: s["samples"] > 100, 30)
        pub.send_signal(signal.SIGSTOP)  # the robot stalls (0.4 s = 40 periods)
        time.sleep(0.4)
        pub.send_signal(signal.SIGCONT)
        assert alarms.wait(lambda a: a["rule"] == "stream_stalled" and a["event"] == "end", 10)
        rc, text = _stop(pub)
        assert rc == 0 and "(stopped)" in text, text
    finally:
        if pub is not None and pub.poll() is None:
            pub.kill()
        rc, text = _stop(mon)
    assert rc == 0, text
    assert "stalls" in text and "wrote" in text
    log = read_log(out)  # closed and complete although stopped by a signal
    assert 100 < len(log.t) < 1201
    assert status.wait(lambda s: s["state"] == "stopped", 5)


def test_joint_state_codec_is_the_bindings_byte_for_byte():
    from cyclonedds.idl import IdlStruct

    from twin.ros.dds import Header, JointState, Time, joint_state

    msgs = [
        JointState(),
        joint_state(1_500_000_123, ["outer_yaw", "outer_pitch"], np.array([0.1, -2.5])),
        JointState(Header(Time(3, 4), "base"), ["x"], [1.5], [2.5], [-1.0, 2.0]),
        joint_state(5, ["jaw"], np.array([])),
    ]
    for m in msgs:
        raw = IdlStruct.serialize(m)  # the binding's generic encoder
        assert m.serialize() == raw
        assert JointState.deserialize(raw) == m
        assert IdlStruct.deserialize.__func__(JointState, raw) == m
    with pytest.raises(Exception):  # noqa: B017 - a truncated buffer is refused, not misread
        JointState.deserialize(msgs[1].serialize()[:-12])


def test_pairer_pairs_like_the_bag_importer():
    """Online pairing gives what the importer's batch `pair_nearest` gives on the same stamps:
    the right arm jittered by up to +-4 ms and missing cycles, the jaw stamped 5 ms early."""
    from twin.ros.bag_io import pair_nearest
    from twin.ros.ros2_client import Msg, Pairer

    rng = np.random.default_rng(3)
    ms = 1_000_000
    ref = 100 * ms + 10 * ms * np.arange(60)
    keep = rng.random(60) > 0.2
    right = (ref + rng.integers(-4 * ms, 4 * ms, 60))[keep]
    p = Pairer(("left", "right"), {("left", "jaw")})
    out, j = [], 0
    for k, t in enumerate(ref):
        out += p.push(Msg("left", "js", int(t), np.full(6, float(k)), 0.0))
        out += p.push(Msg("left", "jaw", int(t) - 5 * ms, float(k), 0.0))
        while j < len(right) and right[j] <= t + 4 * ms:
            out += p.push(Msg("right", "js", int(right[j]), np.full(6, float(j)), 0.0))
            j += 1
    out += p.flush()
    idx = pair_nearest(ref, right, 10 * ms)
    assert [x.stamp for x in out] == ref[idx >= 0].tolist()
    assert [x.q["right"][0] for x in out] == idx[idx >= 0].tolist()
    assert p.unpaired == int((idx < 0).sum()) and p.period_ns == 10 * ms
    jaw = np.interp(ref, ref - 5 * ms, np.arange(60.0))  # the importer's jaw interpolation
    np.testing.assert_allclose([x.jaw["left"] for x in out], jaw[idx >= 0])


def test_stall_flags_set_the_loops_limit(domain, tmp_path):
    """`--stall-periods` / `--stall-floor` reach the live loop (its summary says the limit);
    their defaults are the loop's: 3 periods, 20 ms."""
    from twin.cli import build_parser
    from viz.loops.live_loop import STALL_FLOOR_S, STALL_PERIODS

    args = build_parser().parse_args(["monitor", "--source", "ros2"])
    assert (args.stall_periods, args.stall_floor * 1e-3) == (STALL_PERIODS, STALL_FLOOR_S)
    dom, _dp = domain
    js = tmp_path / "s.json"
    mon = _twin("--source", f"ros2:{dom}", *ARMS, "--duration", "0.2", "--stall-periods", "5",
                "--stall-floor", "2.5", "--json", str(js))  # fmt: skip
    out, _ = mon.communicate(timeout=60)
    assert mon.returncode == 0, out
    s = json.loads(js.read_text())
    assert s["stall_limit_ms"] == {"periods": 5.0, "floor_ms": 2.5}
    assert s["samples"] == 0 and s["stalls"] == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--source", "kafka:x"], "ros2[:DOMAIN], ros1[:MASTER_URI] or replay:LOG.mcap"),
        (["--source", "ros2:999"], "outside 0..232"),
        (["--source", "ros2:abc"], "not an integer"),
        (["--source", "replay:/nonexistent.mcap"], "no such file"),
        (["--source", "ros2", "--robot", "raven2", "--arms", "PSM1=top"], "left and right"),
        (["--source", "ros2", "--arms", "PSM1=left,PSM2=left"], "named twice"),
        (["--source", "replay:x.mcap", "--foxglove"], "twin replay x.mcap --foxglove"),
        (["--source", "ros2", "--foxglove", "70000"], "--foxglove must be a port"),
        (["--source", "ros2", "--foxglove", "9000", "--view", "--port", "9000"], "pick another"),
        (["--source", "ros2", "--pose-rate", "-1"], "--pose-rate"),
    ],
)
def test_bad_flags_are_one_line_errors(argv, message, capsys):
    assert main(["monitor", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
