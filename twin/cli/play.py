"""`twin replay` (a log through the twin and the monitor, paced; alarms to MCAP) and
`twin view` (a log in the browser view)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from monitors.alarms.fusion import SETUPS
from robots.errors import InputError
from twin.cli.args import (
    add_command,
    add_json,
    add_quiet,
    add_speed,
    add_threads,
    check_speed,
    pose_rate,
    write_json,
)
from twin.cli.bagged import as_log, jaw_skipped
from twin.cli.fallback import add_fallback, replay_monitor
from viz.loops.replay_loop import (
    LogSource,
    Replay,
    ReplayWriter,
    StatusLine,
    envelope_monitor,
    summarize,
    summary_lines,
)
from viz.playback import Playback
from viz.view import View


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "replay", cmd_replay)
    _add_playback_args(p)
    pace = p.add_mutually_exclusive_group()
    add_speed(pace, "play the log")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    p.add_argument("--view", action="store_true", help="open the browser view (dashboard)")
    p.add_argument("--out", metavar="OUT.mcap", help="write the input + monitor topics here")
    p.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        metavar="PORT",
        help="serve the live replay to Foxglove over WebSocket on 127.0.0.1:PORT "
        "(default 8765; 0: any free port)",
    )
    p.add_argument(
        "--pose-rate",
        type=pose_rate,
        default=100.0,
        metavar="HZ",
        help="rate of /robot/<arm>/tool_pose in --out (default 100 Hz, a display rate; "
        "0 or 'all': every sample)",
    )
    add_json(p)
    add_quiet(p)
    add_threads(p)
    p = add_command(sub, "view", cmd_view)
    _add_playback_args(p)
    add_speed(p, "play the log")
    add_threads(p)


def _add_playback_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log", metavar="LOG", help="an MCAP log (joint- or kinematics-level) or a ROS bag"
    )
    p.add_argument("--models", metavar="MODELS", help="a model folder (twin train)")
    p.add_argument(
        "--setup", choices=SETUPS, help="monitor setup of the model (default: the model's)"
    )
    p.add_argument(
        "--backend",
        choices=("fast", "onnx", "torch"),
        default="fast",
        help="how the model's learned parts run (default fast: numpy TCN, onnxruntime "
        "detectors where the folder has ONNX files; see docs/performance.md)",
    )
    add_fallback(p)
    p.add_argument("--port", type=int, default=8765, help="dashboard port on 127.0.0.1 (0: any)")
    p.add_argument(
        "--linger",
        type=float,
        metavar="S",
        help="keep the view up S seconds after the end (default: until Ctrl-C)",
    )


def _check_playback_args(args: argparse.Namespace) -> None:
    if not 0 <= args.port <= 65535:
        raise InputError(f"--port must be in 0..65535, got {args.port}")
    check_speed(args.speed)
    if args.linger is not None and args.linger < 0:
        raise InputError(f"--linger must be >= 0 s, got {args.linger}")


def _open_view(source: LogSource, port: int, info: dict) -> View:
    """The browser view of a log on 127.0.0.1:port; prints its URL."""
    meta = dict(source.meta) | {"duration": float(source.t[-1] - source.t[0])}
    info = {"log": source.path.name, "t0": float(source.t[0])} | info
    try:
        view = View(source.robots, meta, port=port, arms=source.arms, info=info)
    except OSError as exc:
        raise InputError(f"--port {port}: cannot serve the view there ({exc})") from None
    print(f"view: {view.url}  (Ctrl-C to stop)", flush=True)
    return view


def _replay_monitor(
    source: LogSource, models, setup: str | None, backend: str, fallback=None, cmd="replay"
):
    """The model folder's monitor, or (no folder) the robot envelope rules only."""
    if models:
        return replay_monitor(source, models, setup, backend, fallback, cmd)
    if setup not in (None, "envelope"):
        raise InputError(f"--setup {setup} needs --models (without it: envelope rules only)")
    print(
        "no --models: robot envelope rules only (no gesture estimate, no learned detector)",
        flush=True,
    )
    return envelope_monitor(source)


def cmd_replay(args: argparse.Namespace) -> int:
    """A log through the twin and Monitor.step, paced; alarms to MCAP, status, summary."""
    _check_playback_args(args)
    summary, complete = replay_log(
        args.log, args.models, args.setup, args.backend, out=args.out, pose_rate=args.pose_rate,
        speed=args.speed, fast=args.fast, port=args.port if args.view else None,
        linger=args.linger, quiet=args.quiet, foxglove=args.foxglove, fallback=args.fallback,
    )  # fmt: skip
    write_json(args.json, summary)
    return 0 if complete else 130


def replay_log(
    log: str | Path,
    models: str | Path | None = None,
    setup: str | None = None,
    backend: str = "fast",
    out: str | Path | None = None,
    pose_rate: float = 100.0,
    speed: float = 1.0,
    fast: bool = False,
    port: int | None = None,
    linger: float | None = None,
    quiet: bool = False,
    foxglove: int | None = None,
    fallback: str | None = None,
) -> tuple[dict, bool]:
    """Replay `log` through a monitor (the model folder's, else envelope rules), with the
    browser view on `port` and the Foxglove WebSocket server on `foxglove` when given; prints
    the alarm events (with a redrawn status line on a terminal, unless `quiet`) and the
    summary. Returns (summary, complete)."""
    if out and Path(out).resolve() == Path(log).resolve():
        raise InputError(f"--out {out}: must differ from the input log")
    with as_log(log) as (path, _imported):  # a ROS bag: imported to a temporary log
        args = (models, setup, backend, out, pose_rate, speed, fast, port, linger, quiet)
        return _replay(path, *args, foxglove, fallback)


def _replay(log, models, setup, backend, out, pose_rate, speed, fast, port, linger, quiet, fox,
            fallback):  # fmt: skip
    source = LogSource.open(log)
    monitor = _replay_monitor(source, models, setup, backend, fallback)
    view = None if port is None else _open_view(source, port, {"monitor": monitor.describe()})
    try:
        writer = ReplayWriter(out, source, monitor, pose_rate) if out else None
        if fox is not None:
            writer = _foxglove_writer(fox, port, source, monitor, pose_rate, writer)
        status = StatusLine(redraw=not quiet)  # --quiet: alarm lines stay, no redrawn status
        replay = Replay(
            source, monitor, speed=speed, fast=fast, writer=writer, status=status, view=view
        )
        result = replay.run(linger=linger)
    finally:
        if view is not None:
            view.close()
    s = summarize(result)
    arms = source.log.trajectory.arms if source.log.trajectory is not None else {}
    s["skipped"] = jaw_skipped({a: j.jaw_known for a, j in arms.items()})
    print("\n".join(summary_lines(s) + s["skipped"]))
    return s, result.complete


def _foxglove_writer(fox: int, port: int | None, source, monitor, pose_rate, writer):
    """The live Foxglove output (beside --out's file when both are asked for)."""
    from viz.loops.foxglove_server import FoxgloveReplayWriter, Writers

    if not 0 <= fox <= 65535:
        raise InputError(f"--foxglove must be a port in 0..65535, got {fox}")
    if port is not None and fox == port and fox:
        raise InputError(f"--foxglove {fox}: the view's --port uses it; pick another")
    live = FoxgloveReplayWriter(fox, source, monitor, pose_rate)
    print(f"foxglove: {live.url}  (open it in Foxglove: Open connection)", flush=True)
    return live if writer is None else Writers(writer, live)


def cmd_view(args: argparse.Namespace) -> int:
    """The browser view of a log: its recorded labels and alarms (or a monitor's, --models)."""
    _check_playback_args(args)
    source = LogSource.open(args.log)
    for w in source.warnings:
        print(f"twin view: warning: {w}", file=sys.stderr)
    monitor = (
        _replay_monitor(source, args.models, args.setup, args.backend, args.fallback, "view")
        if args.models
        else None
    )
    what = monitor.describe() if monitor else source.meta.get("replay", {}).get("monitor", "")
    view = _open_view(source, args.port, {"monitor": what or "recorded labels and alarms"})
    try:
        if monitor is None:
            n = len(source.log.alarms)
            print(f"playing {source.path.name}: recorded labels, {n} alarm messages")
            Playback(source, view, speed=args.speed).run(linger=args.linger)
        else:
            Replay(source, monitor, speed=args.speed, view=view).run(linger=args.linger)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0
