"""Playback of a recorded log (`twin view`): the log's own labels, context and alarms shown in
the browser view, paced like a replay, with no monitor running."""

from __future__ import annotations

import time

import numpy as np

from viz.loops.replay_loop import POLL_S, LogSource, fault_targets, fault_text

# ---------------------------------------------------------------- playback of a recording


class Playback:
    """`twin view` without a model: the log's own labels, context and alarms, paced."""

    def __init__(self, source: LogSource, view, speed: float = 1.0) -> None:
        self.source, self.view = source, view
        self.view.playback.speed = speed
        lg = source.log
        self.alarms = sorted(lg.alarms, key=lambda a: a.get("t", 0.0))
        self.contexts = lg.contexts
        self._ctx_t = np.array([c.get("t", 0.0) for c in self.contexts])
        self._kin = lg.kinematics

    def frame(self, i: int, finished: bool = False):
        from viz.view import ViewFrame

        src, lg = self.source, self.source.log
        t = float(src.t[i])
        g, err, _, fault = src.labels(i)
        q = jaw = None
        if src.joints:
            tr = lg.trajectory
            q = {a: tr.arms[a].q[i] for a in tr.arms}
            jaw = {a: float(tr.arms[a].jaw[i]) for a in tr.arms}
        k = int(np.searchsorted(self._ctx_t, t, side="right")) - 1
        est = self.contexts[k].get("gesture", "") if k >= 0 else ""
        alarms = _recorded_alarms(self.alarms, t)
        active = [a for a in alarms if a.get("end") is None]
        parts = src.fault_parts(fault)
        kin = {a: K[i] for a, K in self._kin.arms.items()} if self._kin is not None else None
        return ViewFrame(
            t=t - float(src.t[0]),
            q=q,
            jaw=jaw or {},
            gesture=est,
            gesture_truth=g,
            p_unsafe=float(active[-1].get("score", 0.0)) if active else 0.0,
            alarm=bool(active),
            alarm_arms=frozenset({a.get("arm") for a in active if a.get("arm")} or src.arms)
            if active
            else frozenset(),
            alarms=alarms,
            fault=fault_text(parts),
            fault_targets=fault_targets(parts),
            erroneous=err,
            finished=finished,
            kin=kin,
        )

    def run(self, linger: float | None = None) -> None:
        """Play to the end, then serve the controls for `linger` s (None: until Ctrl-C);
        play at the end starts again from the beginning."""
        pb, t = self.view.playback, self.source.t
        last = len(t) - 1
        i, anchor, deadline, at_end = 0, None, None, False
        self.view.publish(self.frame(0))
        while deadline is None or time.perf_counter() < deadline:
            seek = pb.take_seek()
            if seek is not None:
                i = min(int(np.searchsorted(t, t[0] + seek)), last)
                self.view.clear_history(seek)
                self.view.publish(self.frame(i))
                anchor, at_end = None, False
            if pb.playing and at_end:
                i, at_end = 0, False
                self.view.clear_history()
            if i >= last and not at_end:
                at_end, pb.playing = True, False
                self.view.publish(self.frame(i, finished=True))
                if linger is not None:
                    deadline = time.perf_counter() + linger
            if not pb.playing:
                anchor = None
                time.sleep(POLL_S)
                continue
            now = time.perf_counter()
            if anchor is None or anchor[2] != pb.speed:
                anchor = (now, float(t[i]), pb.speed)
            target = anchor[1] + (now - anchor[0]) * anchor[2]
            i = max(min(int(np.searchsorted(t, target, side="right")) - 1, last), 0)
            self.view.publish(self.frame(i))
            time.sleep(1.0 / 60.0)


def _recorded_alarms(alarms: list[dict], t: float) -> list[dict]:
    """Alarms started by time t, as they stood at t (end None while still active)."""
    out: dict[tuple, dict] = {}
    for a in alarms:
        if a.get("t", 0.0) > t:
            break
        key = (a.get("start"), a.get("source"))
        d = dict(a)
        if d.get("end") is not None and d["end"] > t:
            d["end"] = None
        out[key] = d
    return list(out.values())
