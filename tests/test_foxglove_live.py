"""`twin replay --foxglove`: a real replay process serving Foxglove's WebSocket protocol on
127.0.0.1, checked with a real WebSocket client (tornado's). The client offers both
subprotocol names, as the Foxglove app does: foxglove-sdk 0.30 accepts `foxglove.sdk.v1`
(the successor of `foxglove.websocket.v1`, which alone it refuses with HTTP 400)."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
from tornado.websocket import websocket_connect

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


async def _handshake(url: str) -> tuple[dict, list[dict], dict]:
    """serverInfo, the advertised channels (until the replay's are in), and the first /tf
    message after subscribing to it."""
    conn = await websocket_connect(url, subprotocols=PROTOCOLS)
    assert conn.selected_subprotocol in PROTOCOLS
    try:
        info = json.loads(await conn.read_message())
        channels: list[dict] = []
        while len(channels) < 7:
            msg = await asyncio.wait_for(conn.read_message(), 10)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels += json.loads(msg)["channels"]
        tf = next(c["id"] for c in channels if c["topic"] == "/tf")
        sub = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": tf}]}
        await conn.write_message(json.dumps(sub))
        while True:
            msg = await asyncio.wait_for(conn.read_message(), 10)
            if isinstance(msg, bytes) and msg[0] == 1:  # messageData: op, sub id, time, data
                assert int.from_bytes(msg[1:5], "little") == 7
                return info, channels, json.loads(msg[13:])
    finally:
        conn.close()


def _listening(pid: int) -> list[tuple[str, int]]:
    return [
        (c.laddr.ip, c.laddr.port)
        for c in psutil.Process(pid).net_connections(kind="inet")
        if c.status == psutil.CONN_LISTEN
    ]


def test_replay_serves_foxglove_on_loopback_and_closes(sim_logs):
    env = os.environ | {"PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(sim_logs["faulty"])]
    cmd += ["--foxglove", "0", "--speed", "4", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = ""
        while not line.startswith("foxglove:"):
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
        url = line.split()[1]
        port = int(url.rsplit(":", 1)[1])
        info, channels, tf = asyncio.run(_handshake(url))
        frames = {(x["parent_frame_id"], x["child_frame_id"]) for x in tf["transforms"]}
        assert ("left_base", "left_tool") in frames or ("right_base", "right_tool") in frames
        assert info["op"] == "serverInfo" and info["name"] == "surgical-twin replay"
        schemas = {c["topic"]: c["schemaName"] for c in channels}
        assert schemas["/tf"] == "foxglove.FrameTransforms"
        assert schemas["/robot/left/tool_pose"] == "foxglove.PoseInFrame"
        assert schemas["/robot/right/tool_pose"] == "foxglove.PoseInFrame"
        assert schemas["/robot/joint_states"] == "twin.JointStates"
        assert schemas["/monitor/context"] == "twin.Context"
        assert schemas["/monitor/alarm"] == "twin.Alarm"
        assert schemas["/monitor/log"] == "foxglove.Log"
        assert all(c["encoding"] == "json" for c in channels)
        socks = _listening(proc.pid)
        assert (("127.0.0.1", port) in socks) and {ip for ip, _ in socks} == {"127.0.0.1"}, socks
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # closed on exit: nothing listens on the port any more
    with pytest.raises(OSError):
        asyncio.run(_handshake(url))
