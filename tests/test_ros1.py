"""Live monitoring over ROS 1 against a real `roscore` and real rospy nodes (Debian's ros-core,
python3-rospy, python3-std-msgs; the nodes run under /usr/bin/python3, not the venv):
a rospy node plays a ROS 1 bag of a simulated robot at 1 kHz with an injected joint jump
(Raven II `ravenstate`, and CRTK JointStates of two PSMs with their setpoints), `twin monitor
--source ros1` monitors it, and a rospy subscriber on `/twin/alarm` receives what `twin
replay` of the same bag raises (count, rules, sources, times), with no sample lost, the
heartbeat running, and SIGTERM leaving the master and the nodes as they were. Our own
publisher (`--source replay:LOG --ros1`) feeds the monitor the same way. Skipped only where
roscore or rospy are not installed (.ci/run installs them)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer

import robots
from scenarios.block_transfer import simulate_demo
from tests.conftest import ROOT, demo_rng
from twin.cli import main
from twin.ros import messages as M
from twin.ros.ros1_client import raven_rows

SYS_PYTHON = "/usr/bin/python3"
NODES = ROOT / "tests" / "ros1_nodes"
TIME_TOL_S = 1e-6
START_NS = 1_700_000_000 * 10**9
JUMP = slice(2800, 2810)  # samples with the injected joint jump (after the 2 s pose fit)
OFFSET = slice(3300, 3350)  # samples whose setpoint is off (a tracking error alone)


def _has_rospy() -> bool:
    if not (shutil.which("roscore") and Path(SYS_PYTHON).exists()):
        return False
    ok = subprocess.run([SYS_PYTHON, "-c", "import rospy, std_msgs.msg"], capture_output=True)
    return ok.returncode == 0


needs_ros = pytest.mark.skipif(not _has_rospy(), reason="roscore / rospy not installed")


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    """A real roscore on a random port of the loopback; its URI."""
    port = random.randint(20000, 40000)
    home = tmp_path_factory.mktemp("roshome")
    uri = f"http://127.0.0.1:{port}"
    env = dict(os.environ, ROS_HOME=str(home), ROS_MASTER_URI=uri, ROS_IP="127.0.0.1")
    core = subprocess.Popen(
        ["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    proxy = xmlrpc.client.ServerProxy(uri)
    end = time.monotonic() + 30
    while time.monotonic() < end:
        try:
            proxy.getSystemState("/test")
            break
        except OSError:
            time.sleep(0.2)
    else:
        core.kill()
        pytest.fail("roscore did not start")
    yield uri
    os.killpg(core.pid, signal.SIGINT)
    core.wait(timeout=20)


def _env(uri: str) -> dict:
    return dict(os.environ, ROS_MASTER_URI=uri, ROS_IP="127.0.0.1", PYTHONPATH=str(ROOT),
                OMP_NUM_THREADS="1", ROS_HOME=os.environ.get("TMPDIR", "/tmp"))  # fmt: skip


def _node(uri: str, script: str, *argv: str) -> subprocess.Popen:
    return subprocess.Popen(
        [SYS_PYTHON, str(NODES / script), *argv], env=_env(uri), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


def _twin(uri: str, *argv: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "twin.cli", "monitor", *argv], env=_env(uri),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip


N = 4000  # samples published (the first 4 s of a 10 s demonstration at 1 kHz)


def _demo(robot: str, rate: float = 1000.0):
    return simulate_demo(robot, 1, 1, demo_rng(0, 1, 1), rate, duration_s=10.0, seed=0)


@pytest.fixture(scope="module")
def raven_bag(tmp_path_factory) -> Path:
    """4 s of a two-arm Raven II at 1 kHz as /ravenstate, the gold shoulder jumping by 10
    degrees for 10 samples (jpos only: its setpoint jpos_d does not jump), later the gold
    elbow's setpoint 12 degrees off for 50 samples."""
    store = M.typestore(1, M.RAVEN_VARIANTS[0])
    rows = raven_rows(_demo("raven2"), {"gold": "left", "green": "right"}, store)[:N]
    rows["jpos"][JUMP, 0] += 10.0
    rows["jpos_d"][OFFSET, 1] += 12.0  # degrees: above tracking_error's 0.1 rad
    stamps = START_NS + np.arange(len(rows), dtype=np.int64) * 1_000_000
    rows["hdr"]["stamp"]["sec"], rows["hdr"]["stamp"]["nanosec"] = divmod(stamps, 10**9)
    path = tmp_path_factory.mktemp("ros1") / "raven.bag"
    with Writer(path) as w:
        conn = w.add_connection("/ravenstate", M.RAVEN_TYPE, typestore=store)
        for i, s in enumerate(stamps):
            w.write(conn, int(s), rows[i : i + 1].tobytes()[4:])
    return path


@pytest.fixture(scope="module")
def crtk_bag(tmp_path_factory) -> Path:
    """4 s of two dVRK PSMs at 1 kHz: measured_js, jaw/measured_js and setpoint_js per arm;
    PSM2's first joint jumps by 0.2 rad for 10 samples in measured_js only; later PSM1's
    second setpoint is 0.2 rad off for 50 samples."""
    traj = _demo("dvrk")
    store = M.typestore(1)
    T = store.types
    names = list(robots.load("dvrk_psm").joint_names)
    path = tmp_path_factory.mktemp("ros1") / "crtk.bag"
    js = "sensor_msgs/msg/JointState"

    def msg(ns: int, n: list[str], pos) -> bytes:
        head = T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](*divmod(ns, 10**9)), "")
        m = T[js](head, n, np.asarray(pos, float), np.zeros(0), np.zeros(0))
        return bytes(store.serialize_ros1(m, js))

    with Writer(path) as w:
        conns = {}
        for ns in ("PSM1", "PSM2"):
            for crtk in ("measured_js", "jaw/measured_js", "setpoint_js"):
                conns[ns, crtk] = w.add_connection(f"/{ns}/{crtk}", js, typestore=store)
        for i in range(N):
            stamp = START_NS + i * 1_000_000
            for ns, arm in (("PSM1", "left"), ("PSM2", "right")):
                a = traj.arms[arm]
                q = a.q[i].copy()
                if ns == "PSM2" and JUMP.start <= i < JUMP.stop:
                    q[0] += 0.2
                w.write(conns[ns, "measured_js"], stamp, msg(stamp, names, q))
                w.write(conns[ns, "jaw/measured_js"], stamp, msg(stamp, ["jaw"], [a.jaw[i]]))
                sp = a.q[i].copy()
                if ns == "PSM1" and OFFSET.start <= i < OFFSET.stop:
                    sp[1] += 0.2
                w.write(conns[ns, "setpoint_js"], stamp, msg(stamp, names, sp))
    return path


def _replayed(bag: Path, tmp_path: Path) -> list[dict]:
    js = tmp_path / "replay.json"
    assert main(["replay", str(bag), "--fast", "--quiet", "--json", str(js)]) == 0
    return json.loads(js.read_text())["alarms"]


def _lines(path: Path, topic: str) -> list[dict]:
    if not path.exists():
        return []
    rows = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    return [r["msg"] for r in rows if r["topic"] == topic]


def _wait(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _system_state(uri: str) -> list:
    return xmlrpc.client.ServerProxy(uri).getSystemState("/test")[2]


def _same_alarms(got: list[dict], expected: list[dict]) -> None:
    """Live start events equal the replay's alarms: count, reasons, sources, start and end."""
    got = [a for a in got if a["source"] != "stream"]
    starts = [a for a in got if a["event"] == "start"]
    assert [(a["reason"], a["source"]) for a in starts] == [
        (e["reason"], e["source"]) for e in expected
    ]
    for a, e in zip(starts, expected, strict=True):
        assert abs(a["start"] - e["start"]) <= TIME_TOL_S
    ends = {round(a["start"], 6): a["end"] for a in got if a["event"] == "end"}
    for e in expected:
        if e["end"] is not None:
            assert abs(ends[round(e["start"], 6)] - e["end"]) <= TIME_TOL_S


def _monitor_rospy_robot(master, bag: Path, tmp_path: Path, *argv: str) -> tuple[dict, list]:
    """Run listener + monitor + the rospy bag player; stop the monitor with SIGTERM."""
    heard = tmp_path / "heard.jsonl"
    listener = _node(master, "listen.py", str(heard))
    summary = tmp_path / "live.json"
    mon = _twin(master, "--source", f"ros1:{master}", *argv, "--rate", "1000",
                "--json", str(summary), "--out", str(tmp_path / "live.mcap"))  # fmt: skip
    robot = None
    try:
        assert _wait(lambda: any(s["state"] == "ready" for s in _lines(heard, "/twin/status")), 60)
        robot = _node(master, "publish_bag.py", str(bag), "--wait", "30")
        text, _ = robot.communicate(timeout=90)
        assert robot.returncode == 0 and "sent" in text, text
        done = _wait(lambda: any(s["samples"] >= N for s in _lines(heard, "/twin/status")), 20)
        last = _lines(heard, "/twin/status")[-1]
        assert done, ({k: last[k] for k in ("samples", "unpaired", "gaps", "backward")}, text)
        before = _system_state(master)
        mon.send_signal(signal.SIGTERM)
        out, _ = mon.communicate(timeout=30)
        assert mon.returncode == 0, out
        assert _wait(lambda: _lines(heard, "/twin/status")[-1]["state"] == "stopped", 10)
        after = _system_state(master)
        assert listener.poll() is None  # the lab's node keeps running
    finally:
        for p in (mon, robot):
            if p is not None and p.poll() is None:
                p.kill()
        listener.send_signal(signal.SIGINT)
        listener.wait(timeout=20)
    mine = "/twin_monitor_"
    ours = [n for kind in after for _t, nodes in kind for n in nodes if n.startswith(mine)]
    assert ours == [], after  # our node unregistered everything
    assert any(n.startswith("/twin_monitor_") for kind in before for _t, ns in kind for n in ns)
    status = _lines(heard, "/twin/status")
    running = [x for x in status if x["state"] in ("ok", "alarm", "stalled")]
    assert len(running) >= 10, len(running)  # the heartbeat (10 Hz) ran while the robot did
    for key in ("wall_ns", "samples"):
        assert [x[key] for x in status] == sorted(x[key] for x in status), key
    s = json.loads(summary.read_text())
    return s, _lines(heard, "/twin/alarm")


@needs_ros
def test_raven_ravenstate_at_1khz_alarms_equal_replay(master, raven_bag, tmp_path):
    expected = _replayed(raven_bag, tmp_path)
    rules = {e["reason"].split(" ", 1)[0].split("[")[0] for e in expected}
    assert "tracking_error" in rules and len(rules) >= 2, rules
    s, heard = _monitor_rospy_robot(master, raven_bag, tmp_path, "--robot", "raven2")
    assert s["samples"] == 4000 and s["received"] == 4000 and s["unpaired"] == 0, s
    _same_alarms(s["alarms"], expected)
    assert [(a["event"], a["start"]) for a in heard] == [
        (a["event"], a["start"]) for a in s["alarms"]
    ]  # what the rospy subscriber received is what the monitor decided
    assert s["first_latency_us"] is not None


@needs_ros
def test_crtk_two_psms_at_1khz_alarms_equal_replay(master, crtk_bag, tmp_path):
    expected = _replayed(crtk_bag, tmp_path)
    rules = {e["reason"].split(" ", 1)[0].split("[")[0] for e in expected}
    assert "tracking_error" in rules and len(rules) >= 2, rules
    argv = ("--robot", "dvrk_psm", "--arms", "PSM1=left,PSM2=right")
    s, heard = _monitor_rospy_robot(master, crtk_bag, tmp_path, *argv)
    assert s["samples"] == 4000 and s["received"] == 24000 and s["unpaired"] == 0, s
    _same_alarms(s["alarms"], expected)
    assert [(a["event"], a["start"]) for a in heard] == [
        (a["event"], a["start"]) for a in s["alarms"]
    ]


@needs_ros
def test_own_ros1_publisher_feeds_the_monitor(master, tmp_path):
    """`--source replay:LOG --ros1 --robot raven2` publishes ravenstate; SIGINT stops both."""
    from twin.logs import write_trajectory

    log = tmp_path / "r.mcap"
    write_trajectory(log, _demo("raven2", 100.0))
    summary = tmp_path / "live.json"
    mon = _twin(master, "--source", "ros1", "--robot", "raven2", "--rate", "100",
                "--json", str(summary))  # fmt: skip
    time.sleep(1.0)
    pub = _twin(master, "--source", f"replay:{log}", "--ros1", "--robot", "raven2",
                "--speed", "4", "--wait", "60")  # fmt: skip
    text, _ = pub.communicate(timeout=90)
    assert pub.returncode == 0 and "published 1001 of 1001" in text, text
    time.sleep(0.5)
    mon.send_signal(signal.SIGINT)
    out, _ = mon.communicate(timeout=30)
    assert mon.returncode == 0, out
    s = json.loads(summary.read_text())
    assert s["samples"] == 1001 and s["unpaired"] == 0 and s["bad_messages"] == {}, s
    left = [n for kind in _system_state(master) for _t, ns in kind for n in ns]
    assert not [n for n in left if n.startswith("/twin_")], left  # both unregistered


@needs_ros
def test_node_binds_and_advertises_ros_hostname(master, monkeypatch):
    """Without ROS_IP the node advertises ROS_HOSTNAME (what other nodes connect to) and
    binds it; it unregisters from the master when closed."""
    from twin.ros.ros1_client import STRING, definition, ros1_type
    from twin.ros.ros1_wire import Node

    monkeypatch.delenv("ROS_IP", raising=False)
    monkeypatch.setenv("ROS_HOSTNAME", "localhost")
    name = f"/twin_hosttest_{os.getpid()}"
    node = Node(name, master)
    try:
        assert node.uri.startswith("http://localhost:")
        text, md5 = definition(M.typestore(1), STRING)
        pub = node.advertise("/twin/hosttest", ros1_type(STRING), md5, text)
        assert pub._server.getsockname()[0] == "127.0.0.1"  # localhost: the loopback
        master_api = xmlrpc.client.ServerProxy(master)
        assert master_api.lookupNode("/test", name)[2] == node.uri
        reply = xmlrpc.client.ServerProxy(node.uri).requestTopic(
            "/test", "/twin/hosttest", [["TCPROS"]]
        )
        assert reply[2] == ["TCPROS", "localhost", pub.port]
    finally:
        node.close()
    assert master_api.lookupNode("/test", name)[0] != 1  # gone from the master


def test_no_master_is_one_line_exit_2(capsys):
    assert main(["monitor", "--source", "ros1:http://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no ROS master at http://127.0.0.1:9" in err[0]
