"""The loops that run a monitor beside its sinks: replay of a log and live monitoring.

replay_loop.py      Replay: a log through the twin and the monitor, paced (twin replay)
live_loop.py        LiveMonitor: CRTK samples from a robot through the monitor (twin monitor)
outputs.py          what a loop writes and shows: the output MCAP, status lines, summary
foxglove_server.py  the Foxglove WebSocket sink of twin replay --foxglove
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "replay_loop": ["LogSource", "Replay", "ReplayResult"],
        "live_loop": ["LiveMonitor"],
        "outputs": ["ReplayWriter"],
    },
)
