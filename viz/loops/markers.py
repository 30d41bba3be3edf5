"""The alarm markers of a replay's output: per arm, the state (ok / alarm / stream stalled)
and the text (the active rule, else the gesture) that `LogWriter.scene` draws at the tool tip
in Foxglove's 3D panel, written at `MARKER_HZ` on the log's clock and at every change, with
the tool's recent path (`ToolPaths`: `PATH_S` seconds sampled at `PATH_HZ`) beside it; and
the clock of the envelope margin's plot (`MARGIN_HZ`)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import numpy as np

MARKER_HZ = 5.0  # a modest display rate
PATH_HZ, PATH_S = 20.0, 10.0  # the tool path drawn: the last 10 s at 20 Hz (200 points)
MARGIN_HZ = 20.0  # /monitor/envelope (plotted)


def _arms_of(alarm: Any, arms: list[str]) -> list[str]:
    """The arms an alarm is on ('' or several joined with ',' / '+': as named; none: all)."""
    named = [a for a in str(getattr(alarm, "arm", "") or "").replace("+", ",").split(",") if a]
    return [a for a in arms if a in named] or list(arms)


class AlarmMarkers:
    """Which alarms are active on which arm, and when the markers are due."""

    def __init__(self, arms: list[str]) -> None:
        self.arms = list(arms)
        self.active: dict[int, Any] = {}  # id(alarm) -> alarm
        self._next = -math.inf

    def start(self, alarm: Any) -> None:
        self.active[id(alarm)] = alarm

    def end(self, alarm: Any) -> None:
        self.active.pop(id(alarm), None)

    def due(self, t: float, changed: bool = False) -> bool:
        """A marker update at t? (every 1 / MARKER_HZ s of log, and on a change)"""
        if changed or t >= self._next:
            self._next = t + 1.0 / MARKER_HZ
            return True
        return False

    def states(self, gesture: str) -> dict[str, tuple[str, str]]:
        """Per arm (state, text): the newest active alarm on it, else ok with the gesture."""
        out = {a: ("ok", f"ok  {gesture}" if gesture else "ok") for a in self.arms}
        for alarm in self.active.values():  # in start order: the newest wins
            stalled = "stall" in f"{alarm.source} {alarm.reason}"
            state = "stalled" if stalled else "alarm"
            text = f"{alarm.source}: {alarm.reason}" + (
                f" ({alarm.gesture})" if alarm.gesture else ""
            )
            for a in _arms_of(alarm, self.arms):
                out[a] = (state, text)
        return out


class Clock:
    """Due every 1 / hz s of log time (the first call is due)."""

    def __init__(self, hz: float) -> None:
        self.period = 1.0 / hz
        self._next = -math.inf

    def due(self, t: float) -> bool:
        if t >= self._next:
            self._next = t + self.period
            return True
        return False


class ToolPaths:
    """Per arm the recent tool positions (in its base frame) for the marker's path."""

    def __init__(self, arms: list[str], hz: float = PATH_HZ, seconds: float = PATH_S) -> None:
        n = max(2, int(round(hz * seconds)))
        self.paths: dict[str, deque] = {a: deque(maxlen=n) for a in arms}
        self.clock = Clock(hz)

    def push(self, t: float, kin: Mapping[str, Any]) -> None:
        """The tool positions of one sample (kin: {arm: the 19 variables}) when one is due."""
        if self.clock.due(t):
            for arm, k in kin.items():
                if arm in self.paths:
                    p = np.asarray(k[:3], dtype=float)
                    if np.isfinite(p).all():
                        self.paths[arm].append(p.tolist())

    def points(self, arm: str) -> list[list[float]] | None:
        path = self.paths.get(arm)
        return list(path) if path and len(path) >= 2 else None
