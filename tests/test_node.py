"""Foxglove's own TypeScript libraries check what the twin writes and serves (tests/node/):
@mcap/core opens the logs of `twin simulate` (write_trajectory), `twin replay --out` and
`twin import-rosbag` (CRCs validated), every message decodes (ROS 2 CDR with @foxglove/rosmsg2-
serialization), every foxglove.* message is valid against @foxglove/schemas' JSON Schemas,
every URDF link is a child frame on /tf; every topic, message path and frame that
viz/foxglove_layout.json names is in the replay's output (check_layout.mjs);
@foxglove/ws-protocol connects to `twin replay --foxglove` and to `twin monitor --foxglove`
(a ROS 2 stream over DDS on the loopback) under each subprotocol. Needs node (.ci/run
installs it, and with CI set a missing node fails instead of skipping); the packages come
from tests/node/package-lock.json (`npm ci`, run here when node_modules is missing)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twin.cli import main
from twin.logs import LogWriter
from twin.logs.mcap_file import McapFile

ROOT = Path(__file__).resolve().parents[1]
NODE_DIR = ROOT / "tests" / "node"
LAYOUT = ROOT / "viz" / "foxglove_layout.json"
REQUIRED = bool(os.environ.get("TWIN_REQUIRE_NODE"))  # .ci/run sets it: no silent skip there
pytestmark = pytest.mark.skipif(
    shutil.which("node") is None and not REQUIRED,
    reason="node is not installed (.ci/run installs it): Foxglove's checks skipped",
)


def install_node_modules() -> Path:
    """tests/node/node_modules (`npm ci` when missing); node must be installed."""
    assert shutil.which("node"), "TWIN_REQUIRE_NODE is set but node is not installed"
    if not (NODE_DIR / "node_modules").is_dir():
        npm = shutil.which("npm")
        assert npm, "node is installed but npm is not: cannot install tests/node's packages"
        subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund"], cwd=NODE_DIR, check=True, timeout=600
        )
    return NODE_DIR / "node_modules"


@pytest.fixture(scope="module")
def node_modules() -> Path:
    return install_node_modules()


def check_layout(*logs: Path, layout: Path = LAYOUT) -> dict | None:
    """check_layout.mjs: per log the layout's references found and missing (None where node
    is absent and not required: the caller's other checks still run)."""
    if shutil.which("node") is None and not REQUIRED:
        return None
    install_node_modules()
    r = run_node("check_layout.mjs", str(layout), *map(str, logs))
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout)


def run_node(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["node", script, *args], cwd=NODE_DIR, capture_output=True, text=True, timeout=timeout
    )


def test_foxglove_reads_every_log_the_twin_writes(node_modules, sim_logs, tmp_path: Path) -> None:
    from test_rosbag import dvrk_bag

    sim = tmp_path / "sim"
    argv = ["simulate", "--robot", "dvrk_psm", "--subjects", "1", "--demos", "1", "--rate", "100"]
    assert main([*argv, "--duration", "10", "--out", str(sim), "--quiet"]) == 0
    (simulated,) = sim.glob("*.mcap")  # `twin simulate` itself (sim_logs: its writer, Raven II)
    replayed = tmp_path / "replayed.mcap"
    assert (
        main(["replay", str(sim_logs["faulty"]), "--fast", "--quiet", "--out", str(replayed)]) == 0
    )
    bag = dvrk_bag(tmp_path / "psm2", "ros1", seconds=1.0)[0]
    imported = tmp_path / "imported.mcap"
    assert main(["import-rosbag", str(bag), "--out", str(imported)]) == 0
    lines = tmp_path / "lines.mcap"  # alarm lines as a replay with alarms writes them
    with LogWriter(lines, {}, pose_hz=100.0) as w:
        for i in range(30):
            w.joint_states(i * 1e-3, {"left": np.zeros(6)}, {"left": 0.1}, {"left": "raven2_left"})
        w.log(0.01, "warning", "alarm start: envelope in G5: jaw_angle")
        w.scene(0.01, "left", "alarm", "envelope: jaw_angle (G5)")
    logs = [simulated, sim_logs["faulty"], replayed, imported, lines]
    r = run_node("check_logs.mjs", *map(str, logs))
    assert r.returncode == 0, r.stdout + r.stderr
    result = json.loads(r.stdout)
    for path in logs:
        got = result[str(path)]
        assert got["problems"] == []
        assert got["validated"]["FrameTransforms"] > 0 and got["validated"]["PoseInFrame"] > 0
        assert got["links"] > 0 and got["urdfs"], path  # every link checked on /tf
    assert result[str(lines)]["validated"]["Log"] == 1
    assert result[str(lines)]["validated"]["SceneUpdate"] == 1
    assert len(result[str(imported)]["urdfs"]) == 1  # the one PSM arm of the bag
    for path in (simulated, sim_logs["faulty"], replayed):  # both arms, prefixed apart
        assert sorted(result[str(path)]["urdfs"]) == ["left.urdf", "right.urdf"]
    assert result[str(replayed)]["validated"]["SceneUpdate"] > 0  # the markers and paths


def test_the_check_fails_on_an_invalid_foxglove_message(node_modules, tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    f = McapFile(path, library="test")
    schema = f.schema("foxglove.Log", "jsonschema", b'{"type": "object"}')
    cid = f.channel("/monitor/log", "json", schema)
    f.message(cid, 1, b'{"timestamp": {"sec": 0, "nsec": 0}, "message": "no level"}')
    f.finish()
    twins = tmp_path / "twins.mcap"  # two URDFs with the same link names: caught
    f = McapFile(twins, library="test")
    for arm in ("left", "right"):
        f.attachment(f"{arm}.urdf", "application/xml", b'<robot><link name="base"/></robot>', 0)
    f.finish()
    r = run_node("check_logs.mjs", str(path), str(twins))
    assert r.returncode == 1
    got = json.loads(r.stdout)
    assert "/monitor/log: not a valid Log" in got[str(path)]["problems"][0]
    assert "right.urdf: link base is in left.urdf too" in got[str(twins)]["problems"]


def test_foxglove_client_connects_under_each_subprotocol(node_modules, sim_logs) -> None:
    env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(sim_logs["faulty"])]
    cmd += ["--foxglove", "0", "--speed", "1", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = ""
        while not line.startswith("foxglove:"):
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
        url = line.split()[1]
        r = run_node("check_live.mjs", url, "foxglove.websocket.v1", "foxglove.sdk.v1", timeout=90)
        assert r.returncode == 0, r.stdout + r.stderr
        results = [json.loads(x) for x in r.stdout.splitlines()]
        assert [x["selected"] for x in results] == ["foxglove.websocket.v1", "foxglove.sdk.v1"]
        for x in results:
            assert x["valid"]
            arm = x["frames"][0][1].removesuffix("_base")
            assert [f"{arm}_base", f"{arm}_tool"] in x["frames"]
            assert [f"{arm}/base", f"{arm}/shoulder_link"] in x["frames"]  # the links, live
    finally:
        proc.kill()
        proc.wait()


def _live_url(proc: subprocess.Popen) -> str:
    """The ws:// URL a `--foxglove 0` command prints first."""
    line = ""
    while not line.startswith("foxglove:"):
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else "no foxglove: line"
    return line.split()[1]


def test_foxglove_client_connects_to_the_live_monitor(node_modules, sim_logs, tmp_path) -> None:
    """`twin monitor --source ros2 --foxglove 0` on the stream that `--source replay:` publishes
    over DDS: Foxglove's client under each subprotocol gets /tf with every link of both arms;
    the monitor's --out log passes the same checks as the replay's."""
    env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    dom = str(random.randint(201, 230))  # a DDS domain of its own
    arms = ["--robot", "raven2", "--arms", "PSM1=left,PSM2=right"]
    out = tmp_path / "live.mcap"
    twin = [sys.executable, "-m", "twin.cli", "monitor"]
    mon = subprocess.Popen(
        [*twin, "--source", f"ros2:{dom}", *arms, "--rate", "100", "--foxglove", "0"]
        + ["--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    pub = None
    try:
        url = _live_url(mon)
        pub = subprocess.Popen(
            [*twin, "--source", f"replay:{sim_logs['faulty']}", "--domain", dom, *arms[2:]]
            + ["--speed", "1", "--wait", "30"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        r = run_node("check_live.mjs", url, "foxglove.websocket.v1", "foxglove.sdk.v1", timeout=90)
        assert r.returncode == 0, r.stdout + r.stderr
        results = [json.loads(x) for x in r.stdout.splitlines()]
        assert [x["selected"] for x in results] == ["foxglove.websocket.v1", "foxglove.sdk.v1"]
        for x in results:
            assert x["valid"]
            arm = x["frames"][0][1].removesuffix("_base")
            assert arm in ("left", "right") and [f"{arm}_base", f"{arm}_tool"] in x["frames"]
            assert [f"{arm}/base", f"{arm}/shoulder_link"] in x["frames"]  # the links, live
            topics = {c[0] for c in x["channels"]}
            assert {"/robot/left/robot_description", "/monitor/right/scene"} <= topics
    finally:
        for p in (pub, mon):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        text = mon.communicate(timeout=30)[0]
        if pub is not None:
            pub.communicate(timeout=30)
    assert mon.returncode == 0, text
    r = run_node("check_logs.mjs", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads(r.stdout)[str(out)]
    assert sorted(got["urdfs"]) == ["left.urdf", "right.urdf"] and got["links"] > 0
    assert got["validated"]["FrameTransforms"] > 0 and got["validated"]["SceneUpdate"] > 0


MODEL_ONLY = {"/monitor/context.p_unsafe", "/monitor/context.gesture"}  # need --models


def test_the_layout_finds_what_it_names_in_the_logs(
    node_modules, sim_logs, clean_envelope_monitor, tmp_path: Path
) -> None:
    """Every topic, message path and frame of viz/foxglove_layout.json is in a replay's
    output (the gesture estimate and p_unsafe need a model: tests/test_cli_surface.py checks
    those); the 3D panel's are in the simulated log too; a misspelt path is reported."""
    from viz.loops.outputs import ReplayWriter
    from viz.loops.replay_loop import LogSource, Replay

    source = LogSource.open(sim_logs["faulty"])  # alarms from the learned envelope bounds
    replayed = tmp_path / "replayed.mcap"
    writer = ReplayWriter(replayed, source, clean_envelope_monitor)
    Replay(source, clean_envelope_monitor, fast=True, writer=writer).run()
    bad = json.loads(LAYOUT.read_text())
    bad["configById"]["Plot!twin-p-unsafe"]["paths"][1]["value"] = "/monitor/envelope.margn"
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    got = check_layout(replayed, sim_logs["faulty"])
    assert set(got[str(replayed)]["missing"]) == MODEL_ONLY, got[str(replayed)]
    found = set(got[str(replayed)]["found"])
    assert {"/monitor/alarm.score", "/monitor/log", "/monitor/envelope.margin"} <= found
    assert {"frame left_tool (a SceneUpdate entity)", "frame world (display frame)"} <= found
    sim = got[str(sim_logs["faulty"])]
    assert "/robot/left/robot_description.data" in sim["found"] and "/tf" in sim["found"]
    assert "frame world (display frame)" in sim["found"]
    wrong = check_layout(replayed, layout=tmp_path / "bad.json")[str(replayed)]
    assert "/monitor/envelope.margn" in wrong["missing"]
