"""When a stream's model ticks run and when their results are used: the slow loop beside the
per-sample path (`MonitorStream` owns one `TickSchedule`).

A model tick is a generator (`MonitorStream._tick_job`): each `next` runs one piece of it
(the features, a few TCN layers, the gesture prior, the detector) and its return value is
the tick's result. Two schedules:

- **inline** (`handover` 0): the whole tick runs in its own sample and its result is used
  there (the low-rate presets, e.g. JIGSAWS at 30 Hz, where a sample has 33 ms);
- **spread** (`handover` D > 0): the tick's sample takes the tick's inputs, the tick runs
  one piece at the end of each of the next samples, and its result is handed over at the
  start of sample i + D, fixed by the model's structure, never by how long a piece took
  (a logical execution time, as in time-triggered controllers). So the per-sample path
  (twin, envelope, fusion with the newest model outputs) never waits for a whole tick, and
  `monitors.trace.trace(..., handover=D)` gives the same numbers offline (tested). A piece
  not run by the handover (more pieces than D) runs there: the result is never late.

Overload (live streams: `overload_s`, e.g. `OVERLOAD_S`; None never skips, the default of
`Monitor.stream`, so that replays and tests do not depend on the machine's load): when a
tick is due while the stream is behind its input by more than `overload_s`, the tick is
skipped: the models hold their last output and the envelope still runs on every sample.
Behind is how long the tick's sample has waited since it arrived, where the caller says when
that was (`received`, the live loop's receive time), else the wall clock minus the sample
time over the smallest such lag seen (a stream fed faster than real time, e.g. `replay
--fast`, is never behind). `skipped` counts them; a stream that skipped nothing agrees
exactly with the trace.
"""

from __future__ import annotations

import math
import time
from collections.abc import Generator
from typing import Any

OVERLOAD_S = 0.02  # skip model ticks while the stream is this far behind its input's clock

TickJob = Generator[None, None, Any]


class TickSchedule:
    """One stream's model ticks: start, run piece by piece, hand over, or skip."""

    def __init__(self, handover: int, overload_s: float | None = None) -> None:
        if handover < 0:
            raise ValueError(f"handover must be >= 0 samples, not {handover}")
        self.handover = int(handover)
        self.overload_s = overload_s
        self.run = 0  # ticks started
        self.skipped = 0  # ticks skipped under overload
        self.max_behind_s = 0.0  # the largest lag behind the input's clock seen at a tick
        self._job: TickJob | None = None
        self._done = False
        self._result: Any = None
        self._early: Any = None  # a result handed over before its time (see `start`)
        self._due = -1  # the sample whose start takes the pending result
        self._base = math.inf  # smallest (wall clock - sample time) seen at a tick

    def behind(self, t: float, received: float | None = None) -> float:
        """Seconds this stream is behind its input now (0 when keeping up): since the
        sample arrived (`received`, perf_counter seconds), else against the input's clock."""
        now = time.perf_counter()
        if received is not None:
            behind = max(0.0, now - received)
        else:
            lag = now - t
            self._base = min(self._base, lag)
            behind = lag - self._base
        self.max_behind_s = max(self.max_behind_s, behind)
        return behind

    def start(self, n: int, t: float, job: TickJob, received: float | None = None) -> bool:
        """A tick at sample n (time t, arrived at `received` if known): run it inline,
        schedule it, or skip it under overload (False). A tick still pending from before is
        finished first."""
        if self.overload_s is not None and self.behind(t, received) > self.overload_s:
            self.skipped += 1
            job.close()
            return False
        self.run += 1
        if self._job is not None:  # only when ticks come closer than the handover:
            self._finish()  # the older result is handed over now
            self._early = self._result
        self._job, self._done, self._due = job, False, n + self.handover
        if self.handover == 0:
            self._finish()
        return True

    def take(self, n: int) -> tuple[bool, Any]:
        """At the start of sample n: (True, result) when a tick's result is handed over
        here (its pieces not yet run are run now), else (False, None)."""
        if self._job is None or n < self._due:
            early, self._early = self._early, None
            return early is not None, early
        if not self._done:
            self._finish()
        result, self._job, self._result, self._early = self._result, None, None, None
        return True, result

    def advance(self) -> None:
        """At the end of a sample: one piece of the pending tick."""
        if self._job is None or self._done:
            return
        try:
            next(self._job)
        except StopIteration as stop:
            self._done, self._result = True, stop.value

    def _finish(self) -> None:
        while not self._done:
            self.advance()

    def stats(self) -> dict[str, Any]:
        """Counts for status lines and summaries."""
        return {
            "ticks_run": self.run,
            "ticks_skipped": self.skipped,
            "handover_samples": self.handover,
            "max_behind_ms": round(1e3 * self.max_behind_s, 3),
        }
