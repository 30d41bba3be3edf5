"""SIGTERM ends a command as Ctrl-C does (a service manager's or a container's stop), fast.

Python turns SIGINT into KeyboardInterrupt, so every command's `finally` closes what it
opened: the replay's output file, the view's servers and meshcat child, a campaign's worker
pool, a Dask cluster. SIGTERM's default kills the process at once and leaves those children
running and listening; `install()` makes it raise `Terminated` (a KeyboardInterrupt) in the
main thread instead, once: a second SIGTERM during the clean-up is ignored, so the clean-up
runs to its end (each part is bounded by its own timeout).

After a signal, `finish(rc)` ends the process with `os._exit` once the command has closed
everything: the interpreter's own teardown (torch's above all) took 3.5 s on a loaded
machine, which would break the promise of a stop within 2 s, and it has nothing left to save.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from typing import Any

_received: list[int] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (exit status 143 = 128 + SIGTERM, as a shell reports it)."""


def _on_term(signum: int, frame: Any) -> None:
    _received.append(signum)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: let the clean-up finish
    raise Terminated(f"signal {signum}")


def _on_int(signum: int, frame: Any) -> None:
    _received.append(signum)
    raise KeyboardInterrupt


def install() -> dict:
    """SIGTERM -> Terminated, SIGINT -> KeyboardInterrupt (as Python's own, unless the process
    was started with SIGINT ignored), both noted for `finish`; main thread only. Returns the
    handlers replaced, for `finish` to put back."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {signal.SIGTERM: signal.signal(signal.SIGTERM, _on_term)}
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        old[signal.SIGINT] = signal.signal(signal.SIGINT, _on_int)
    return old


def finish(rc: int, old: dict) -> int:
    """`rc` with the old handlers back, or — after a signal — exit now with it (streams
    flushed, no interpreter teardown; 143 for SIGTERM where the command said 130)."""
    if not _received:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        return rc
    if rc == 130 and _received[0] == signal.SIGTERM:
        rc = 143
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(rc)
