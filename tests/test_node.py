"""Foxglove's own TypeScript libraries check what the twin writes and serves (tests/node/):
@mcap/core opens the logs of `twin simulate` (write_trajectory), `twin replay --out` and
`twin import-rosbag` (CRCs validated), every message decodes (ROS 2 CDR with @foxglove/rosmsg2-
serialization), every foxglove.* message is valid against @foxglove/schemas' JSON Schemas,
every URDF link is a child frame on /tf; @foxglove/ws-protocol connects to `twin replay
--foxglove` under each subprotocol. Needs node (CI has it); the packages come from
tests/node/package-lock.json (`npm ci`, run here when node_modules is missing)."""

from __future__ import annotations

import json
import os
import shutil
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
pytestmark = pytest.mark.skipif(
    shutil.which("node") is None,
    reason="node is not installed (CI installs it): Foxglove's checks skipped",
)


@pytest.fixture(scope="module")
def node_modules() -> Path:
    if not (NODE_DIR / "node_modules").is_dir():
        npm = shutil.which("npm")
        assert npm, "node is installed but npm is not: cannot install tests/node's packages"
        subprocess.run(
            [npm, "ci", "--no-audit", "--no-fund"], cwd=NODE_DIR, check=True, timeout=600
        )
    return NODE_DIR / "node_modules"


def run_node(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["node", script, *args], cwd=NODE_DIR, capture_output=True, text=True, timeout=timeout
    )


def test_foxglove_reads_every_log_the_twin_writes(node_modules, sim_logs, tmp_path: Path) -> None:
    from test_rosbag import dvrk_bag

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
    logs = [sim_logs["faulty"], replayed, imported, lines]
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


def test_the_check_fails_on_an_invalid_foxglove_message(node_modules, tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    f = McapFile(path, library="test")
    schema = f.schema("foxglove.Log", "jsonschema", b'{"type": "object"}')
    cid = f.channel("/monitor/log", "json", schema)
    f.message(cid, 1, b'{"timestamp": {"sec": 0, "nsec": 0}, "message": "no level"}')
    f.finish()
    r = run_node("check_logs.mjs", str(path))
    assert r.returncode == 1
    assert "/monitor/log: not a valid Log" in json.loads(r.stdout)[str(path)]["problems"][0]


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
