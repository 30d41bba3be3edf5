"""`twin replay --foxglove`: a real replay process serving Foxglove's WebSocket protocol on
127.0.0.1, checked with a real WebSocket client (tornado's). The client asks for
each subprotocol name in turn: `foxglove.sdk.v1` (foxglove-sdk's own) and
`foxglove.websocket.v1` (Foxglove's published client library and older apps), which the
relay in front of the SDK server (viz/loops/ws_proxy.py) accepts too."""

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

from twin.logs.cdr import parse_frame_transforms

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


async def _handshake(url: str, protocol: str) -> tuple[dict, list[dict], list]:
    """serverInfo, the advertised channels (until the replay's are in), and the frames of
    the first /tf message after subscribing to it."""
    conn = await websocket_connect(url, subprotocols=[protocol])
    assert conn.selected_subprotocol == protocol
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
                return info, channels, parse_frame_transforms(msg[13:])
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
        for protocol in PROTOCOLS:
            info, channels, frames = asyncio.run(_handshake(url, protocol))
            assert ("left_base", "left_tool") in frames or ("right_base", "right_tool") in frames
            assert ("left/base", "left/shoulder_link") in frames or (
                "right/base", "right/shoulder_link") in frames  # fmt: skip
        assert info["op"] == "serverInfo" and info["name"] == "surgical-twin replay"
        schemas = {c["topic"]: (c["schemaName"], c["encoding"]) for c in channels}
        assert schemas["/tf"] == ("foxglove_msgs/msg/FrameTransforms", "cdr")
        assert schemas["/robot/left/tool_pose"] == ("foxglove_msgs/msg/PoseInFrame", "cdr")
        assert schemas["/robot/right/tool_pose"] == ("foxglove_msgs/msg/PoseInFrame", "cdr")
        assert schemas["/robot/joint_states"] == ("twin_msgs/msg/JointStates", "cdr")
        assert schemas["/monitor/context"] == ("twin.Context", "json")
        assert schemas["/monitor/alarm"] == ("twin.Alarm", "json")
        assert schemas["/monitor/log"] == ("foxglove.Log", "json")
        socks = _listening(proc.pid)
        assert (("127.0.0.1", port) in socks) and {ip for ip, _ in socks} == {"127.0.0.1"}, socks
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # closed on exit: nothing listens on the port any more
    with pytest.raises(OSError):
        asyncio.run(_handshake(url, PROTOCOLS[0]))
