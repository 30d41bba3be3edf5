"""The browser view: loopback-only servers, the dashboard's state and controls, seeking, and
a headless-Chromium test of the page while a faulty log replays."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import psutil
import pytest

from viz.loops.replay_loop import LogSource, Replay
from viz.view import View

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "tests" / "artifacts"
RATE = 100.0
WINDOW = (1280, 800)
SCENE = (0, 0, WINDOW[0] - 340, WINDOW[1] - 150)  # the iframe's box in dashboard.html's grid
LOOPBACK = {"127.0.0.1", "::1"}


@pytest.fixture(scope="module")
def logs(sim_logs):
    return sim_logs


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def _post(url: str, action: str, value=None) -> int:
    body = json.dumps({"action": action, "value": value}).encode()
    req = urllib.request.Request(url + "control", data=body, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def _wait(cond, timeout=30.0, what="condition"):
    end = time.time() + timeout
    while time.time() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _listening(proc: psutil.Process) -> list[tuple[int, str, int]]:
    """(pid, address, port) of every listening TCP socket of proc and its children."""
    out = []
    for p in [proc, *proc.children(recursive=True)]:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN:
                    out.append((p.pid, c.laddr.ip, c.laddr.port))
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture
def view(logs):
    source = LogSource.open(logs["faulty"])
    meta = dict(source.meta) | {"duration": 12.0}
    v = View(source.robots, meta, port=0, arms=source.arms)
    yield v, source
    v.close()


def test_view_servers_listen_on_loopback_only(view):
    v, _ = view
    socks = _wait(lambda: _listening(psutil.Process()), what="listening sockets")
    ports = {port for _, _, port in socks}
    web = int(v.meshcat.web_url.split(":")[2].split("/")[0])
    assert v.dashboard.httpd.server_address[1] in ports and web in ports
    assert {a for _, a, _ in socks} <= LOOPBACK, socks


def test_dashboard_state_and_controls(clean_envelope_monitor, view, logs):
    v, source = view
    replay = Replay(source, clean_envelope_monitor, fast=True, view=v)
    th = threading.Thread(target=replay.run, kwargs={"linger": None}, daemon=True)
    th.start()
    try:
        s = _wait(lambda: (st := _get(v.url + "state"))["finished"] and st, what="the end")
        assert s["t"] == pytest.approx(12.0) and s["playback"]["duration"] == 12.0
        assert any(a["gesture"] == "G5" for a in s["alarms"])
        page = urllib.request.urlopen(v.url, timeout=5).read().decode()
        assert v.meshcat.web_url in page and 'id="alarms"' in page
        assert _post(v.url, "pause") == 200 and _post(v.url, "speed", 2) == 200
        assert _post(v.url, "jump") == 400
        g5 = next(a for a in s["alarms"] if a["gesture"] == "G5")
        target = g5["start"] + 0.2
        assert _post(v.url, "seek", target) == 200  # back: the monitor restarts, then runs on
        s = _wait(
            lambda: (st := _get(v.url + "state"))["t"] == pytest.approx(target, abs=0.02) and st,
            what="the seek",
        )
        assert s["alarm"] and s["fault"] == "grasper_angle (left)" and s["erroneous"]
        assert all(a["start"] <= target for a in s["alarms"])
        assert s["playback"] == {"playing": False, "speed": 2.0, "duration": 12.0}
    finally:
        replay.stop()
        th.join(timeout=10)
    assert not th.is_alive()


def test_replay_cli_with_view_listens_on_loopback_only(logs, tmp_path):
    out = tmp_path / "o.mcap"
    cmd = [sys.executable, "-m", "twin.cli", "replay", str(logs["faulty"]), "--fast", "--view"]
    cmd += ["--port", "0", "--linger", "60", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        url = ""
        while not url:
            line = proc.stdout.readline().decode()
            assert line, proc.stderr.read().decode()
            if line.startswith("view: "):
                url = line.split()[1]
        assert url.startswith("http://127.0.0.1:")
        _wait(lambda: _get(url + "state")["finished"], what="the end of the replay")
        socks = _listening(psutil.Process(proc.pid))
        assert len(socks) >= 3, socks  # dashboard, meshcat web server, meshcat zmq
        assert {a for _, a, _ in socks} <= LOOPBACK, socks
    finally:
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, stdout
    assert out.exists() and b"alarms:" in stdout


def _chromium(url: str, *extra: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        cmd = [
            "chromium", "--headless", "--no-sandbox", "--disable-gpu",
            "--enable-unsafe-swiftshader", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run",
            f"--user-data-dir={profile}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
            "--virtual-time-budget=8000", *extra, url,
        ]  # fmt: skip
        return subprocess.run(cmd, capture_output=True, timeout=90, text=True)


@pytest.mark.skipif(
    shutil.which("chromium") is None,
    reason="the browser test needs Debian's chromium (apt-get install chromium; .ci/run does)",
)
def test_browser_shows_the_alarm_in_the_scene_and_the_list(clean_envelope_monitor, view, logs):
    from html.parser import HTMLParser

    from PIL import Image

    v, source = view
    replay = Replay(source, clean_envelope_monitor, speed=4.0, view=v)
    th = threading.Thread(target=replay.run, kwargs={"linger": None}, daemon=True)
    th.start()
    try:
        # while it replays: pause at the first alarm, then seek into the grasper fault (G5)
        _wait(lambda: _get(v.url + "state")["alarm"], what="an alarm", timeout=30)
        _post(v.url, "pause")
        state = _seek_to_g5(v)
        assert state["alarm"]
        assert state["gesture_truth"] == "G5"
        dom = _chromium(v.url, "--dump-dom").stdout
        shot = ARTIFACTS / "dashboard.png"
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        _chromium(v.url, f"--screenshot={shot}")
    finally:
        replay.stop()
        th.join(timeout=10)

    class Items(HTMLParser):
        alarms: list[dict] = []

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "li" and "data-source" in a:
                self.alarms.append(a)

    items = Items()
    items.feed(dom)
    assert any(
        a["data-gesture"] == "G5" and a["data-source"] == "envelope" for a in items.alarms
    ), items.alarms
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape[:2] == (WINDOW[1], WINDOW[0])
    x0, y0, x1, y1 = SCENE
    scene = img[y0:y1, x0:x1]
    assert scene.std() > 10, "the scene is blank"
    r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
    red = (r > 150) & (g < 70) & (b < 70)  # ALARM_RGBA under the scene's lights
    assert red.sum() > 200, f"alarm colour in the scene: {red.sum()} pixels"


def _seek_to_g5(v) -> dict:
    """Seek to 6.4 s: 0.5 s into the grasper fault, the G5 envelope alarm is on."""
    _post(v.url, "seek", 6.4)
    return _wait(
        lambda: (st := _get(v.url + "state"))["t"] == pytest.approx(6.4, abs=0.02) and st,
        what="the seek into G5",
    )


def test_dashboard_control_refuses_other_origins():
    import json
    import urllib.error
    import urllib.request

    from viz.dashboard import DashboardServer, DashboardState, Playback

    playback = Playback(duration=10.0)
    server = DashboardServer(DashboardState(), playback, "about:blank").start()
    try:

        def post(body: bytes, origin: str | None) -> int:
            req = urllib.request.Request(server.url + "control", data=body, method="POST")
            if origin:
                req.add_header("Origin", origin)
            try:
                return urllib.request.urlopen(req, timeout=5).status
            except urllib.error.HTTPError as exc:
                return exc.code

        pause = json.dumps({"action": "pause"}).encode()
        assert post(pause, "http://evil.example") == 403 and playback.playing
        assert post(b"[1, 2]", None) == 400
        assert post(pause, server.url.rstrip("/")) == 200 and not playback.playing
    finally:
        server.stop()
