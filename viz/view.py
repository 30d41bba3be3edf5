"""The browser view: meshcat scene + alarm dashboard, updated from its own thread.

The replay loop calls `View.publish(frame)`; that only swaps a reference, so the monitor
never waits for the view. A daemon thread picks up the newest frame at most 60 times a
second, moves the arms in meshcat and publishes the dashboard snapshot. Everything listens on
127.0.0.1 only: the meshcat server (viz.meshcat_server, a child process) and the dashboard
(viz.dashboard, a thread of this process).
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
ALARMS_SHOWN = 30


@dataclass
class ViewFrame:
    """What the view shows at one instant (built by the replay loop, read by the view)."""

    t: float  # s since the start of the log
    q: Mapping[str, np.ndarray] | None  # None: kinematics-level log (tool tips only)
    jaw: Mapping[str, float]
    gesture: str = ""
    gesture_truth: str = ""
    p_unsafe: float = 0.0
    alarm: bool = False
    alarm_arms: frozenset = frozenset()
    rules: Sequence[dict] = ()
    alarms: Sequence[dict] = field(default_factory=list)  # Alarm.to_dict() + gesture_truth
    fault: str = ""  # e.g. "grasper_angle (left)"
    fault_targets: Mapping[str, str] = field(default_factory=dict)  # arm -> fault target
    erroneous: bool = False  # the log's label at this time
    finished: bool = False  # the end of the log
    kin: Mapping[str, np.ndarray] | None = None  # {arm: 19 variables}, base frames


class View:
    """Starts the servers and the update thread; `url` is the dashboard's address."""

    def __init__(
        self,
        robots_by_arm: Mapping[str, str],
        meta: Mapping | None = None,
        port: int = 0,
        arms: Sequence[str] = (),
        info: Mapping | None = None,
    ):
        meta = dict(meta or {})
        self.meshcat = start_server()
        try:
            bases = (
                {a: np.asarray(T) for a, T in meta["bases"].items()} if "bases" in meta else None
            )
            self.scene = TwinScene(
                self.meshcat.zmq_url, robots_by_arm, bases, meta, arms=arms or tuple(robots_by_arm)
            )
            header = {k: meta.get(k) for k in ("robot", "task", "subject", "trial")}
            self.state = DashboardState(header | dict(info or {}))
            self.playback = Playback(duration=float(meta.get("duration", 0.0)))
            self.dashboard = DashboardServer(
                self.state, self.playback, self.meshcat.web_url, port
            ).start()
        except BaseException:
            self.meshcat.stop()
            raise
        self._latest: ViewFrame | None = None
        self._clear: float | None = None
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

    def clear_history(self, after: float = -1.0) -> None:
        """Forget the timeline after time `after` (a seek back); done by the view thread."""
        self._clear = after

    def _loop(self) -> None:
        period = 1.0 / MAX_RATE_HZ
        shown = None
        while not self._stop.is_set():
            start = time.perf_counter()
            frame = self._latest
            if frame is not None and frame is not shown:
                try:
                    self._show(frame)
                except Exception as exc:  # a view problem must never stop the replay
                    self.state.set_error(f"view: {type(exc).__name__}: {exc}")
                shown = frame
                self.updates += 1
            self._stop.wait(max(0.0, period - (time.perf_counter() - start)))

    def _show(self, f: ViewFrame) -> None:
        if self._clear is not None:
            self.state.clear_history(self._clear)
            self._clear = None
            self.scene.clear_trails()
        self.scene.update(f.t, f.q, f.jaw, set(f.alarm_arms), f.fault_targets, f.kin)
        self.state.publish(
            {
                "t": f.t,
                "gesture": f.gesture,
                "gesture_truth": f.gesture_truth,
                "p_unsafe": float(f.p_unsafe),
                "alarm": bool(f.alarm),
                "alarm_arms": sorted(f.alarm_arms),
                "rules": list(f.rules),
                "alarms": list(f.alarms)[-ALARMS_SHOWN:],
                "n_alarms": len(f.alarms),
                "fault": f.fault,
                "erroneous": bool(f.erroneous),
                "finished": bool(f.finished),
            }
        )

    def close(self) -> None:
        """Stop the update thread, the dashboard and the meshcat child (its ports closed)
        within about 2 s, whatever stopped the view (the end, Ctrl-C, SIGTERM)."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.dashboard.stop()
        self.scene.close()
        self.meshcat.stop()
