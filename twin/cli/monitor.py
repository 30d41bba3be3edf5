"""`twin monitor`: live monitoring on ROS 2 (`--source ros2[:DOMAIN]`) or ROS 1
(`--source ros1[:MASTER_URI]`): CRTK topics or Raven II's ravenstate in, alarms on
/twin/alarm and /twin/status out; and the robot stand-in (`--source replay:LOG.mcap`, with
`--ros1` on ROS 1): a log published as the robot would at its recorded rate. docs/live.md."""

from __future__ import annotations

import argparse
import signal
import threading
import time
from pathlib import Path

from monitors.alarms.fusion import SETUPS, USES_TRUTH
from robots.errors import InputError
from twin.cli.args import (
    add_advanced,
    add_command,
    add_json,
    add_speed,
    add_threads,
    check_speed,
    pose_rate,
    write_json,
)
from twin.ros.bag import RAVEN_ARMS, RAVEN_ROBOTS, parse_arms
from twin.ros.dds import parse_domain, participant
from twin.ros.ros1_wire import master_uri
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
        help="ros2[:DOMAIN] (the robot's CRTK topics on ROS 2; domain default ROS_DOMAIN_ID "
        "or 0), ros1[:MASTER_URI] (CRTK or ravenstate on ROS 1; default ROS_MASTER_URI, else "
        "http://127.0.0.1:11311) or replay:LOG.mcap (publish a log, a robot stand-in)",
    )
    p.add_argument(
        "--ros1",
        nargs="?",
        const="ros1",
        metavar="MASTER_URI",
        help="replay: publish on ROS 1 (the master: ROS_MASTER_URI, else http://127.0.0.1:11311)",
    )
    p.add_argument("--domain", type=int, help="DDS domain of replay: (default ROS_DOMAIN_ID or 0)")
    p.add_argument(
        "--robot", choices=("dvrk_psm", "raven2"), default="dvrk_psm", help="the arms' robot"
    )
    p.add_argument(
        "--arms",
        metavar="NS=ARM,...",
        help="topic namespace of each twin arm (default PSM1=left,PSM2=right; ROS 1 Raven II: "
        "gold=left,green=right, read from /ravenstate)",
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
    p.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        metavar="PORT",
        help="serve the monitored stream to Foxglove over WebSocket on 127.0.0.1:PORT "
        "(default 8765; 0: any free port)",
    )
    add_advanced(
        p,
        "--pose-rate",
        type=pose_rate,
        default=100.0,
        metavar="HZ",
        help="rate of the tool poses and links on /tf in --out and --foxglove ('all': every "
        "sample)",
    )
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
        help="stream_stalled when no measured_js arrives for N input periods (and --stall-floor)",
    )
    p.add_argument(
        "--stall-floor",
        type=float,
        default=20.0,
        metavar="MS",
        help="stream_stalled only after at least MS ms of silence (publisher jitter is no stall)",
    )
    add_json(p)
    add_threads(p)


def _namespaces(spec: str | None, default: dict[str, str] = DVRK_DEFAULT_ARMS) -> dict[str, str]:
    mapping = parse_arms(spec) or dict(default)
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
    if args.wait < 0 or not args.stall_periods > 0 or not args.stall_floor >= 0:
        raise InputError("--stall-periods must be > 0, --stall-floor >= 0, --wait >= 0")
    if kind == "replay":
        if not rest:
            raise InputError("--source replay:LOG.mcap needs a log")
        if args.foxglove is not None:
            raise InputError(
                "--foxglove serves a monitored stream (--source ros2|ros1); "
                f"to see the log in Foxglove: twin replay {rest} --foxglove"
            )
        if args.ros1:
            return publish_log_ros1(Path(rest), master_uri(args.ros1), args)
        domain = parse_domain(f"ros2:{'' if args.domain is None else args.domain}")
        return publish_log(Path(rest), domain, _namespaces(args.arms), args)
    if kind == "ros1":
        return monitor_live(args, ros1=master_uri(args.source))
    if kind != "ros2":
        raise InputError(
            f"--source {args.source}: ros2[:DOMAIN], ros1[:MASTER_URI] or replay:LOG.mcap"
        )
    return monitor_live(args, domain=parse_domain(args.source))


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


def _ros1_namespaces(args) -> dict[str, str]:
    """--arms on ROS 1: Raven II reads /ravenstate (gold/green) unless CRTK names are given."""
    from twin.ros.ros1_client import RAVEN_DEFAULT_ARMS

    default = RAVEN_DEFAULT_ARMS if args.robot == "raven2" else DVRK_DEFAULT_ARMS
    return _namespaces(args.arms, default)


def _ros1_robots(robot: str, namespaces: dict[str, str]) -> dict[str, str]:
    from twin.ros.ros1_client import is_raven

    if is_raven(namespaces):
        if robot != "raven2":
            raise InputError("--arms gold/green are Raven II arms: add --robot raven2")
        return {arm: RAVEN_ROBOTS[RAVEN_ARMS[src]] for src, arm in namespaces.items()}
    return arm_robots(robot, tuple(namespaces.values()))


def publish_log_ros1(path: Path, master: str, args) -> int:
    """The log on ROS 1: CRTK JointStates, or ravenstate for --robot raven2."""
    from twin.ros.ros1_client import Ros1LogPublisher, node_name
    from twin.ros.ros1_wire import Node

    if not path.is_file():
        raise InputError(f"--source replay:{path}: no such file")
    namespaces = _ros1_namespaces(args)
    stop = _stop_on_signals()
    node = Node(node_name("replay"), master)
    try:
        pub = Ros1LogPublisher(node, path, namespaces, args.speed)
        if args.wait and not pub.wait_subscribers(args.wait, stop):
            print(f"no subscriber on every topic after {args.wait:g} s: publishing anyway",
                  flush=True)  # fmt: skip
        n = len(pub.traj.t)
        topics = ", ".join(p.topic for p in pub.publications)
        print(f"publishing {path.name} on ROS 1 ({master}): {n} samples, {topics}", flush=True)
        t0 = time.perf_counter()
        sent = pub.run(stop)
        wall = time.perf_counter() - t0
    finally:
        node.close()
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
    return envelope_monitor(LiveSource(Path("live"), robots_by_arm, arms, rate)), rate


def monitor_live(args, domain: int | None = None, ros1: str | None = None) -> int:
    """Monitor the robot on ROS 2 (DDS `domain`) or ROS 1 (the master at `ros1`)."""
    from viz.loops.live_loop import LiveMonitor, LiveSource, live_summary, summary_lines

    namespaces = _ros1_namespaces(args) if ros1 else _namespaces(args.arms)
    arms = tuple(namespaces.values())
    robots_by_arm = _ros1_robots(args.robot, namespaces) if ros1 else arm_robots(args.robot, arms)
    if args.rate is not None and not args.rate > 0:
        raise InputError(f"--rate must be > 0, got {args.rate}")
    monitor, rate = _monitor(args, robots_by_arm, arms)
    where = f"ros1:{ros1}" if ros1 else f"ros2:{domain}"
    meta = {"robot": args.robot, "task": "", "rate_hz": rate, "source": where}
    source = LiveSource(Path(where), robots_by_arm, arms, rate, meta)
    stop = _stop_on_signals()
    fox = _foxglove(args, source)  # a bad --foxglove before anything connects
    sub = None
    try:
        sub, alarm_pub, status_pub = _connect(namespaces, robots_by_arm, domain, ros1)
        view = _view(robots_by_arm, arms, args, monitor) if args.view else None
    except BaseException:
        if fox is not None:
            fox.close()
        if sub is not None:
            sub.close()
        raise
    loop = LiveMonitor(
        monitor, sub, alarm_pub, status_pub, source, out=args.out, view=view,
        stall_periods=args.stall_periods, stall_floor_s=args.stall_floor * 1e-3,
        pose_rate_hz=args.pose_rate, foxglove=fox,
    )  # fmt: skip
    topics = ", ".join(sorted({sub.topics[(a, "js")] for a in arms}))
    bus = f"ROS 1 ({ros1})" if ros1 else f"ROS 2 domain {domain}"
    print(f"monitoring {bus}: {topics} ({monitor.describe()}); alarms on /twin/alarm",
          flush=True)  # fmt: skip
    if args.duration:
        threading.Timer(args.duration, stop.set).start()
    t0 = time.perf_counter()
    try:
        loop.run(stop)
    finally:
        if view is not None:
            view.close()
        if fox is not None:
            fox.close()
        sub.close()
    s = live_summary(loop, time.perf_counter() - t0)
    print("\n".join(summary_lines(s)), flush=True)
    write_json(args.json, s)
    return 0


def _connect(namespaces, robots_by_arm, domain: int | None, ros1: str | None):
    """(subscriber, alarm publisher, status publisher) on ROS 1 or ROS 2."""
    if ros1:
        from twin.ros.ros1_client import Ros1JsonPublisher, Ros1Subscriber, node_name
        from twin.ros.ros1_wire import Node

        node = Node(node_name("monitor"), ros1)
        alarm_pub, status_pub = (
            Ros1JsonPublisher(node, "/twin/alarm"),
            Ros1JsonPublisher(node, "/twin/status"),
        )
        return Ros1Subscriber(node, namespaces, robots_by_arm), alarm_pub, status_pub
    dp = participant(domain)
    sub = CrtkSubscriber(dp, namespaces, robots_by_arm)
    return sub, JsonPublisher(dp, "/twin/alarm"), JsonPublisher(dp, "/twin/status")


def _foxglove(args, source):
    """The Foxglove WebSocket server of --foxglove (None without it), serving from now on."""
    if args.foxglove is None:
        return None
    from viz.loops.foxglove_server import live_sink

    fox = args.foxglove
    if not 0 <= fox <= 65535:
        raise InputError(f"--foxglove must be a port in 0..65535, got {fox}")
    if args.view and fox == args.port and fox:
        raise InputError(f"--foxglove {fox}: the view's --port uses it; pick another")
    sink = live_sink(fox, source)
    print(f"foxglove: ws://127.0.0.1:{sink.port}  (open it in Foxglove: Open connection)",
          flush=True)  # fmt: skip
    return sink


def _view(robots_by_arm, arms, args, monitor):
    from viz.view import View

    info = {"log": "live", "monitor": monitor.describe()}
    try:
        view = View(robots_by_arm, {"robot": args.robot}, port=args.port, arms=arms, info=info)
    except OSError as exc:
        raise InputError(f"--port {args.port}: cannot serve the view there ({exc})") from None
    print(f"view: {view.url}", flush=True)
    return view
