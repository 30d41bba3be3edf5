"""Progress of long steps: a redrawn tqdm bar on a terminal, one plain line per step
otherwise (a log file, a pipe, CI) or when the user asked for `--quiet`.

Every long loop in the project goes through `progress(...)`; the command line calls
`set_plain(True)` for `--quiet`. Lines go to stderr, so stdout keeps only results.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import TextIO, TypeVar

from tqdm import tqdm

T = TypeVar("T")
_PLAIN = {"forced": False}


def set_plain(plain: bool) -> None:
    """Force (or stop forcing) plain lines even on a terminal (the CLI's `--quiet`)."""
    _PLAIN["forced"] = bool(plain)


def plain_mode(stream: TextIO | None = None) -> bool:
    """True when progress prints plain lines: forced, or the stream is not a terminal."""
    stream = sys.stderr if stream is None else stream
    return _PLAIN["forced"] or not (hasattr(stream, "isatty") and stream.isatty())


def progress(
    items: Iterable[T],
    desc: str,
    unit: str = "step",
    total: int | None = None,
    enabled: bool = True,
    stream: TextIO | None = None,
) -> Iterator[T]:
    """Iterate `items`, showing progress on `stream` (default stderr) when `enabled`."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    if not enabled:
        yield from items
    elif plain_mode(stream):
        yield from _lines(items, desc, unit, total, stream or sys.stderr)
    else:
        yield from tqdm(items, desc=desc, unit=unit, total=total, file=stream)


def step_line(desc: str, unit: str, done: int, total: int | None, elapsed: float) -> str:
    """The plain line after `done` steps: `desc: done/total unit, elapsed s, ETA s`."""
    if not total:
        return f"{desc}: {done} {unit} done, {elapsed:.1f} s"
    eta = elapsed / done * (total - done) if done else float("nan")
    return f"{desc}: {done}/{total} {unit}, {elapsed:.1f} s, ETA {eta:.0f} s"


def _lines(
    items: Iterable[T], desc: str, unit: str, total: int | None, stream: TextIO
) -> Iterator[T]:
    t0 = time.perf_counter()
    done = 0
    for item in items:
        yield item
        done += 1
        print(step_line(desc, unit, done, total, time.perf_counter() - t0), file=stream, flush=True)


def values_text(values: dict[str, float | int]) -> str:
    """`epochs 8, loss 0.512`: what a step reports (integers as such, else 3 decimals)."""
    shown = (f"{k} {v}" if isinstance(v, int) else f"{k} {v:.3f}" for k, v in values.items())
    return ", ".join(shown)


class Meter:
    """Progress of a loop whose steps report numbers (training epochs with their loss): a
    tqdm bar with the numbers as postfix on a terminal, else one plain line per step
    (`step_line` followed by the numbers)."""

    def __init__(
        self,
        desc: str,
        total: int | None,
        unit: str = "epoch",
        enabled: bool = True,
        stream: TextIO | None = None,
    ) -> None:
        self.desc, self.total, self.unit, self.enabled = desc, total, unit, enabled
        self.stream = stream or sys.stderr
        self.done, self.t0 = 0, time.perf_counter()
        plain = plain_mode(self.stream)
        self._bar = None
        if enabled and not plain:
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.stream, leave=False)

    def step(self, **values: float | int) -> None:
        """One step done; `values` (e.g. loss=0.5) are shown with it."""
        self.done += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(values_text(values), refresh=False)
            self._bar.update(1)
            return
        line = step_line(self.desc, self.unit, self.done, self.total, self.elapsed())
        extra = values_text(values)
        print(f"{line}, {extra}" if extra else line, file=self.stream, flush=True)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def close(self) -> None:
        """End the bar (a loop that stops early, e.g. early stopping, ends it here)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
