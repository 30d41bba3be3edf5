"""The browser view: meshcat scene + alarm dashboard, updated from its own thread.

The replay loop calls `View.publish(frame)` for every sample; that only swaps a reference,
so the monitor never waits for the view. A daemon thread picks up the newest frame at most
60 times a second, moves the arms in meshcat and publishes the dashboard snapshot.
Everything listens on 127.0.0.1 only: the meshcat server (viz.meshcat_server) and the
dashboard (viz.dashboard).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from viz.dashboard import DashboardServer, DashboardState, Playback
from viz.meshcat_server import start_server
from viz.scene import TwinScene

MAX_RATE_HZ = 60.0


@dataclass
class ViewFrame:
    """What the view shows at one instant (built by the replay loop, read by the view)."""

    t: float
    q: Mapping[str, np.ndarray]
    jaw: Mapping[str, float]
    gesture: str = ""
    gesture_truth: str = ""
    p_unsafe: float = 0.0
    alarm: bool = False
    alarm_arms: frozenset = frozenset()
    rules: Sequence[dict] = ()
    alarms: Sequence = field(default_factory=list)  # Alarm events (shared list, read-only here)
    fault: str = ""
    fault_targets: Mapping[str, str] = field(default_factory=dict)  # arm -> fault target


class View:
    """Starts the servers and the update thread; `url` is the dashboard's address."""

    def __init__(
        self, robots_by_arm: Mapping[str, str], meta: Mapping | None = None, port: int = 0
    ):
        meta = dict(meta or {})
        self.meshcat = start_server()
        bases = {a: np.asarray(T) for a, T in meta["bases"].items()} if "bases" in meta else None
        objects = {k: meta[k] for k in ("block", "receptacle") if k in meta}
        self.scene = TwinScene(self.meshcat.zmq_url, robots_by_arm, bases, objects)
        self.state = DashboardState({k: meta.get(k) for k in ("robot", "task", "subject", "trial")})
        self.playback = Playback(duration=float(meta.get("duration", 0.0)))
        self.dashboard = DashboardServer(
            self.state, self.playback, self.meshcat.web_url, port
        ).start()
        self._latest: ViewFrame | None = None
        self._stop = threading.Event()
        self.updates = 0
        self._thread = threading.Thread(target=self._loop, name="view", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return self.dashboard.url

    def publish(self, frame: ViewFrame) -> None:
        """Hand the newest frame to the view thread (a reference swap; never blocks)."""
        self._latest = frame

    def _loop(self) -> None:
        period = 1.0 / MAX_RATE_HZ
        shown = None
        while not self._stop.is_set():
            start = time.perf_counter()
            frame = self._latest
            if frame is not None and frame is not shown:
                self._show(frame)
                shown = frame
                self.updates += 1
            self._stop.wait(max(0.0, period - (time.perf_counter() - start)))

    def _show(self, f: ViewFrame) -> None:
        self.scene.update(f.q, f.jaw, set(f.alarm_arms), f.fault_targets)
        alarms = [a.to_dict() if hasattr(a, "to_dict") else dict(a) for a in list(f.alarms)[-30:]]
        self.state.publish(
            {
                "t": f.t,
                "gesture": f.gesture,
                "gesture_truth": f.gesture_truth,
                "p_unsafe": float(f.p_unsafe),
                "alarm": bool(f.alarm),
                "rules": list(f.rules),
                "alarms": alarms,
                "fault": f.fault,
            }
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.dashboard.stop()
        self.meshcat.stop()
