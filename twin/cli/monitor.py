"""`twin monitor`: live monitoring on ROS 2 (`--source ros2[:DOMAIN]`: CRTK topics in, alarms
on /twin/alarm and /twin/status out) and the robot stand-in (`--source replay:LOG.mcap`:
a log published as CRTK topics at its recorded rate). docs/live.md."""

from __future__ import annotations

import argparse
import signal
import threading
import time
from pathlib import Path

from monitors.alarms.fusion import SETUPS, USES_TRUTH
from robots.errors import InputError
from twin.cli.args import add_command, add_json, add_speed, add_threads, check_speed, write_json
from twin.ros.bag import parse_arms
from twin.ros.dds import parse_domain, participant
from twin.ros.ros2_client import (
    DVRK_DEFAULT_ARMS,
    CrtkSubscriber,
    JsonPublisher,
    LogPublisher,
    arm_robots,
    wait_matched,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "monitor", cmd_monitor)
    p.add_argument(
        "--source",
        required=True,
        metavar="SRC",
        help="ros2[:DOMAIN] (monitor the robot's CRTK topics; domain default ROS_DOMAIN_ID "
        "or 0) or replay:LOG.mcap (publish a log as CRTK topics, a robot stand-in)",
    )
    p.add_argument("--domain", type=int, help="DDS domain of replay: (default ROS_DOMAIN_ID or 0)")
    p.add_argument(
        "--robot", choices=("dvrk_psm", "raven2"), default="dvrk_psm", help="the arms' robot"
    )
    p.add_argument(
        "--arms",
        metavar="NS=ARM,...",
        help="topic namespace of each twin arm (default PSM1=left,PSM2=right)",
    )
    p.add_argument("--models", metavar="MODELS", help="a model folder (default: envelope only)")
    p.add_argument(
        "--setup",
        choices=SETUPS,
        help="setup of the model (default: the model's); not "
        f"{', '.join(sorted(USES_TRUTH))}, which needs the true gesture",
    )
    p.add_argument(
        "--backend", choices=("fast", "onnx", "torch"), default="fast", help="model backend"
    )
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="the robot's publishing rate, for the envelope (default: the model's input rate, "
        "else 1000)",
    )
    p.add_argument("--out", metavar="LOG.mcap", help="write the stream + monitor topics here")
    p.add_argument("--view", action="store_true", help="open the browser view (dashboard)")
    p.add_argument("--port", type=int, default=8765, help="dashboard port on 127.0.0.1 (0: any)")
    add_speed(p, "replay: publish the log (stamps keep its timeline)")
    p.add_argument(
        "--wait",
        type=float,
        default=0.0,
        metavar="S",
        help="replay: wait up to S s for a subscriber on every topic before publishing",
    )
    p.add_argument(
        "--duration", type=float, metavar="S", help="ros2: stop after S s (default: until a signal)"
    )
    p.add_argument(
        "--stall-periods",
        type=float,
        default=3.0,
        metavar="N",
        help="ros2: stream_stalled when no measured_js arrives for N input periods",
    )
    add_json(p)
    add_threads(p)


def _namespaces(spec: str | None) -> dict[str, str]:
    mapping = parse_arms(spec) or dict(DVRK_DEFAULT_ARMS)
    arms = list(mapping.values())
    if len(set(arms)) != len(arms):
        raise InputError(f"--arms {spec}: an arm is named twice")
    return mapping


def _stop_on_signals() -> threading.Event:
    """SIGINT and SIGTERM set the returned event (the loops then finish their files)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def cmd_monitor(args: argparse.Namespace) -> int:
    """Monitor a live ROS 2 stream, or publish a log onto ROS 2."""
    kind, _, rest = args.source.partition(":")
    _check_live_setup(args.setup, "--setup")
    check_speed(args.speed)
    if args.wait < 0 or not args.stall_periods > 0:
        raise InputError("--stall-periods must be > 0, --wait >= 0")
    if kind == "replay":
        if not rest:
            raise InputError("--source replay:LOG.mcap needs a log")
        domain = parse_domain(f"ros2:{'' if args.domain is None else args.domain}")
        return publish_log(Path(rest), domain, _namespaces(args.arms), args)
    if kind != "ros2":
        raise InputError(f"--source {args.source}: ros2[:DOMAIN] or replay:LOG.mcap")
    return monitor_ros2(parse_domain(args.source), args)


def _check_live_setup(setup: str | None, what: str) -> None:
    """A live stream has no true gesture: the evaluation-only setups (USES_TRUTH) are refused
    before anything is connected."""
    if setup in USES_TRUTH:
        raise InputError(
            f"{what} {setup} acts on the true gesture, which a live stream does not have "
            "(evaluation only: twin evaluate, or twin replay of a labelled log)"
        )


def publish_log(path: Path, domain: int, namespaces: dict[str, str], args) -> int:
    if not path.is_file():
        raise InputError(f"--source replay:{path}: no such file")
    stop = _stop_on_signals()
    dp = participant(domain)
    pub = LogPublisher(dp, path, namespaces, args.speed)
    if args.wait and not wait_matched(pub.writers, args.wait, stop):
        print(f"no subscriber on every topic after {args.wait:g} s: publishing anyway", flush=True)
    n = len(pub.traj.t)
    print(f"publishing {path.name} on ROS 2 domain {domain}: {n} samples, "
          f"{', '.join(f'/{ns}' for ns in namespaces)}", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    sent = pub.run(stop)
    wall = time.perf_counter() - t0
    print(f"published {sent} of {n} samples in {wall:.2f} s"
          + ("" if sent == n else " (stopped)"), flush=True)  # fmt: skip
    write_json(args.json, {"log": str(path), "published": sent, "samples": n, "wall_s": wall})
    return 0


def _monitor(args, robots_by_arm: dict[str, str], arms: tuple[str, ...]):
    """(monitor, input rate): the model folder's, else the robot envelope rules."""
    from monitors.monitor import Monitor
    from viz.loops.live_loop import LiveSource
    from viz.loops.replay_loop import envelope_monitor

    if args.models:
        import torch

        # one stream, small tensors: extra threads only spin (see
        # viz.loops.replay_loop.model_monitor)
        torch.set_num_threads(args.threads or 1)
        monitor = Monitor.load(args.models, args.setup, backend=args.backend)
        cfg = monitor.config
        _check_live_setup(cfg.setup, f"--models {args.models}: its default setup")
        if cfg.robots and dict(cfg.robots) != robots_by_arm:
            raise InputError(
                f"--models {args.models}: trained on {cfg.robots}, the stream is {robots_by_arm}"
            )
        return monitor, args.rate or cfg.input_rate_hz
    if args.setup not in (None, "envelope"):
        raise InputError(f"--setup {args.setup} needs --models (without it: envelope rules only)")
    rate = args.rate or 1000.0
    return envelope_monitor(LiveSource(Path("ros2"), robots_by_arm, arms, rate)), rate


def monitor_ros2(domain: int, args) -> int:
    from viz.loops.live_loop import LiveMonitor, LiveSource, live_summary, summary_lines

    namespaces = _namespaces(args.arms)
    arms = tuple(namespaces.values())
    robots_by_arm = arm_robots(args.robot, arms)
    if args.rate is not None and not args.rate > 0:
        raise InputError(f"--rate must be > 0, got {args.rate}")
    monitor, rate = _monitor(args, robots_by_arm, arms)
    meta = {"robot": args.robot, "task": "", "rate_hz": rate, "source": f"ros2:{domain}"}
    source = LiveSource(Path(f"ros2:{domain}"), robots_by_arm, arms, rate, meta)
    stop = _stop_on_signals()
    dp = participant(domain)
    sub = CrtkSubscriber(dp, namespaces, robots_by_arm)
    alarm_pub, status_pub = JsonPublisher(dp, "/twin/alarm"), JsonPublisher(dp, "/twin/status")
    view = _view(robots_by_arm, arms, args, monitor) if args.view else None
    loop = LiveMonitor(
        monitor, sub, alarm_pub, status_pub, source, out=args.out, view=view,
        stall_periods=args.stall_periods,
    )  # fmt: skip
    topics = ", ".join(f"/{ns}/measured_js" for ns in namespaces)
    print(f"monitoring ROS 2 domain {domain}: {topics} ({monitor.describe()}); "
          "alarms on /twin/alarm", flush=True)  # fmt: skip
    if args.duration:
        threading.Timer(args.duration, stop.set).start()
    t0 = time.perf_counter()
    try:
        loop.run(stop)
    finally:
        if view is not None:
            view.close()
    s = live_summary(loop, time.perf_counter() - t0)
    print("\n".join(summary_lines(s)), flush=True)
    write_json(args.json, s)
    return 0


def _view(robots_by_arm, arms, args, monitor):
    from viz.view import View

    info = {"log": "live", "monitor": monitor.describe()}
    try:
        view = View(robots_by_arm, {"robot": args.robot}, port=args.port, arms=arms, info=info)
    except OSError as exc:
        raise InputError(f"--port {args.port}: cannot serve the view there ({exc})") from None
    print(f"view: {view.url}", flush=True)
    return view
