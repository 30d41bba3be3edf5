"""The alarm dashboard: a small HTTP server on 127.0.0.1 serving the page, its state and its
playback controls.

- `GET /` the page (viz/static/dashboard.html) with the meshcat scene embedded (iframe);
- `GET /state` JSON: time, gestures (truth and estimated), p_unsafe, active envelope rules,
  the alarm list, the fault, a short history for the timeline, and the playback state;
- `POST /control` JSON {"action": "play" | "pause" | "speed" | "seek", "value": x}.

The monitor side never waits on this server: `DashboardState.publish` swaps one reference
under a lock held for microseconds, and the server thread serialises whatever is newest.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

STATIC = Path(__file__).parent / "static"
HISTORY = 600  # timeline points kept for the page


@dataclass
class Playback:
    """Play/pause/speed/seek requests from the page, read by the replay loop."""

    playing: bool = True
    speed: float = 1.0
    seek_to: float | None = None
    duration: float = 0.0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def apply(self, action: str, value: Any) -> None:
        with self._lock:
            if action == "play":
                self.playing = True
            elif action == "pause":
                self.playing = False
            elif action == "speed":
                self.speed = max(0.05, min(float(value), 100.0))
            elif action == "seek":
                self.seek_to = max(0.0, min(float(value), self.duration))
            else:
                raise ValueError(f"unknown action {action!r}")

    def take_seek(self) -> float | None:
        with self._lock:
            s, self.seek_to = self.seek_to, None
            return s

    def to_dict(self) -> dict:
        return {"playing": self.playing, "speed": self.speed, "duration": self.duration}


class DashboardState:
    """The newest monitor snapshot plus a short history, shared with the server thread."""

    def __init__(self, meta: dict | None = None) -> None:
        self._lock = threading.Lock()
        self._snapshot: dict = {
            "t": 0.0,
            "gesture": "",
            "gesture_truth": "",
            "p_unsafe": 0.0,
            "alarm": False,
            "alarm_arms": [],
            "rules": [],
            "alarms": [],
            "n_alarms": 0,
            "fault": "",
            "erroneous": False,
            "finished": False,
        }
        self._history: deque = deque(maxlen=HISTORY)
        self._error = ""
        self.meta = dict(meta or {})

    def publish(self, snapshot: dict) -> None:
        """Called by the view thread (<= 60 Hz): O(1), never blocks for long."""
        with self._lock:
            self._snapshot = snapshot
            self._history.append(
                (
                    round(snapshot.get("t", 0.0), 4),
                    round(snapshot.get("p_unsafe", 0.0), 4),
                    bool(snapshot.get("alarm")),
                    bool(snapshot.get("erroneous")),
                )
            )

    def clear_history(self, after: float = -1.0) -> None:
        """After a seek back to `after`: forget the timeline from there on."""
        with self._lock:
            while self._history and self._history[-1][0] > after:
                self._history.pop()

    def set_error(self, text: str) -> None:
        """A problem of the view itself, shown on the page (the replay goes on)."""
        with self._lock:
            self._error = text

    def to_json(self, playback: Playback) -> bytes:
        with self._lock:
            snap, hist = dict(self._snapshot), list(self._history)
            error = self._error
        snap["history"] = hist
        snap["view_error"] = error
        snap["playback"] = playback.to_dict()
        snap["meta"] = self.meta
        return json.dumps(snap).encode()


class DashboardServer:
    """Serves the dashboard on 127.0.0.1:port (0 = any free port) in a daemon thread."""

    def __init__(self, state: DashboardState, playback: Playback, scene_url: str, port: int = 0):
        self.state, self.playback, self.scene_url = state, playback, scene_url
        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), self._handler())
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> DashboardServer:
        self.thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()

    def _handler(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep the terminal for the status line
                pass

            def _send(self, code: int, body: bytes, ctype: str) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Cache-Control", "no-store")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                if self.path in ("/", "/index.html"):
                    page = (STATIC / "dashboard.html").read_text()
                    page = page.replace("{{SCENE_URL}}", server.scene_url)
                    self._send(200, page.encode(), "text/html; charset=utf-8")
                elif self.path.startswith("/state"):
                    self._send(200, server.state.to_json(server.playback), "application/json")
                else:
                    self._send(404, b"not found", "text/plain")

            def do_POST(self):
                if self.path != "/control":
                    return self._send(404, b"not found", "text/plain")
                origin = self.headers.get("Origin")
                port = server.httpd.server_address[1]
                own = {f"http://127.0.0.1:{port}", f"http://localhost:{port}"}
                if origin is not None and origin.rstrip("/") not in own:
                    # another page in the same browser must not drive the playback
                    return self._send(403, b"cross-origin control refused", "text/plain")
                try:
                    n = int(self.headers.get("Content-Length", "0"))
                    req = json.loads(self.rfile.read(n) or b"{}")
                    if not isinstance(req, dict):
                        raise ValueError("expected a JSON object")
                    server.playback.apply(req.get("action", ""), req.get("value"))
                except (ValueError, TypeError) as exc:
                    return self._send(400, str(exc).encode(), "text/plain")
                self._send(200, json.dumps(server.playback.to_dict()).encode(), "application/json")

        return Handler
