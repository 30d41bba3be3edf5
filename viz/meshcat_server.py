"""A meshcat server that listens on the loopback interface only.

meshcat 0.3.2's `ZMQWebSocketBridge` binds its ZeroMQ socket to 127.0.0.1 but starts its
tornado web server with `app.listen(port)`, i.e. on every interface. Here the bridge's app is
made to listen on 127.0.0.1 before the bridge starts, in a child process of its own (so the
view never shares an event loop or a core's time slice with the monitor).

`start_server()` runs `python -m viz.meshcat_server` and returns the process with its zmq and
web URLs; the child prints them as meshcat's own server does. The child gets SIGTERM when
its parent dies (Linux `PR_SET_PDEATHSIG`), and `stop()` ends it within 2 s.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from dataclasses import dataclass

LOOPBACK = "127.0.0.1"


@dataclass
class MeshcatServer:
    """A running loopback meshcat server (child process)."""

    process: subprocess.Popen
    zmq_url: str
    web_url: str

    def stop(self) -> None:
        """End the child and wait for it (its ports are closed when this returns)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=1.0)  # a shutdown has 2 s in all
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=1.0)


class ViewError(OSError):
    """The meshcat server could not be started (an OSError: the CLI reports it, exit 2)."""


def start_server(timeout: float = 20.0) -> MeshcatServer:
    """Start the loopback meshcat server and wait (at most `timeout` s) for its URLs."""
    import threading

    proc = subprocess.Popen(
        [sys.executable, "-m", "viz.meshcat_server"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        start_new_session=True,  # a terminal's Ctrl-C reaches the view, which ends us in order
    )
    urls: dict[str, str] = {}

    def read() -> None:
        for line in proc.stdout:
            key, _, value = line.strip().partition("=")
            if key in ("zmq_url", "web_url"):
                urls[key] = value
            if len(urls) == 2:
                return

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout)
    if len(urls) < 2:
        proc.kill()
        raise ViewError(f"meshcat server did not start within {timeout:g} s (rc {proc.poll()})")
    return MeshcatServer(proc, urls["zmq_url"], urls["web_url"])


def _die_with_parent() -> None:
    """In the child before exec: the kernel sends SIGTERM when the parent dies, however it
    dies (even SIGKILL), so no server outlives the view that started it."""
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _serve() -> None:
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LoopbackBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            app.listen = functools.partial(app.listen, address=LOOPBACK)  # the fix
            return app

    bridge = LoopbackBridge(host=LOOPBACK)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    _serve()
