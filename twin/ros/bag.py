"""Read ROS bags of real arms (dVRK CRTK topics, Raven II `ravenstate`) into the twin's types.

ROS 1 .bag, ROS 2 .db3 and ROS 2 .mcap bags are read with rosbags' AnyReader (no ROS install;
types from twin/ros/messages.py where a bag does not embed them) and converted at the edge to
SI units and the twin's joint conventions (docs/rosbag.md):

- dVRK: `/<ARM>/measured_js` is the timeline of each arm (its header stamps); jaw, setpoint
  and Cartesian topics are paired to it by the nearest header stamp within one period
  (real bags have jitter, and the topics are not stamped in the same cycle). Several arms are
  paired onto the first arm's timeline; samples without a partner are dropped and counted.
- Raven II: one `ravenstate` message per 1 kHz cycle; joint fields are degrees (insertion:
  metres x 180/pi, the Raven publishes every `jpos` with RAD2DEG), `pos` micrometres.

A recording without a jaw topic marks the arm's jaw unknown (`ArmJoints.jaw_known = False`;
the jaw column holds a placeholder 0.0 that nothing may read as a measurement). Bad bags raise
`BagError` with one message naming the bag and the topic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import robots
from twin.ros import messages as M
from twin.ros.bag_io import (
    Bag,
    BagError,
    check_finite,
    increasing,
    joint_rows,
    pair_nearest,
    pose_matrix,
    take,
)
from twin.types import ArmJoints, Trajectory

__all__ = [
    "ArmRecord",
    "BagError",
    "BagRecording",
    "detect_robot",
    "is_rosbag",
    "parse_arms",
    "read_bag",
]

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped")
STRING = "std_msgs/msg/String"
RAVEN_JOINTS = (0, 1, 2, 4, 5)  # shoulder, elbow, insertion, tool roll, wrist (3 is unused)
RAVEN_GRASP = (6, 7)  # grasp1, grasp2: grasper yaw = (g2 - g1) / 2, opening = g1 + g2
RAVEN_ARMS = {"gold": 0, "green": 1}
RAVEN_ROBOTS = ("raven2_left", "raven2_right")  # gold arm = left model, green = right


@dataclass(frozen=True)
class ArmRecord:
    """What a bag says about one arm beyond its joints, on the trajectory's timeline.

    Arrays are NaN where no message was paired with a sample; None when the bag lacks the
    topic. Poses are 4x4 in the robot's own base frame (SI units).
    """

    source: str  # dVRK namespace (e.g. PSM1) or Raven arm (gold/green)
    robot: str
    topics: dict[str, str]
    setpoint_q: np.ndarray | None = None
    measured_pose: np.ndarray | None = None
    measured_cp: tuple[np.ndarray, np.ndarray] | None = None  # dVRK: own stamps (s), poses
    setpoint_pose: np.ndarray | None = None


@dataclass(frozen=True)
class BagRecording:
    """A bag read into the twin: the trajectory plus per-arm robot data and text events."""

    path: Path
    format: str  # ros1 | ros2-sqlite3 | ros2-mcap
    trajectory: Trajectory
    arms: dict[str, ArmRecord]
    events: list[tuple[float, str, str, str]] = field(default_factory=list)  # t, level, name, text
    start_ns: int = 0
    dropped: int = 0
    notes: list[str] = field(default_factory=list)


# ---------------------------------------------------------------- public entry


def parse_arms(spec: str | None) -> dict[str, str]:
    """`PSM1=left,PSM2=right` -> {"PSM1": "left", "PSM2": "right"}."""
    if not spec:
        return {}
    out = {}
    for part in spec.split(","):
        src, sep, arm = part.partition("=")
        if not sep or not src.strip() or not arm.strip():
            raise BagError(f"--arms: {part!r} is not SOURCE=ARM (e.g. PSM1=left,PSM2=right)")
        out[src.strip()] = arm.strip()
    return out


def is_rosbag(path: str | Path) -> bool:
    """True for a ROS bag (a .bag, .db3, a ROS 2 bag folder, or an MCAP with a ROS profile);
    False for the project's own MCAP logs (empty profile) and anything else."""
    path = Path(path)
    if path.suffix in (".bag", ".db3") or (path.is_dir() and (path / "metadata.yaml").exists()):
        return True
    if path.suffix != ".mcap" or not path.is_file():
        return False
    with path.open("rb") as f:
        head = f.read(8 + 1 + 8 + 4 + 16)
    if len(head) < 21 or head[8] != 0x01:  # magic, then the Header record (opcode 1)
        return False
    n = int.from_bytes(head[17:21], "little")
    return head[21 : 21 + n].decode(errors="replace").startswith(("ros1", "ros2"))


def detect_robot(topics: set[str]) -> str | None:
    """'raven2' for a ravenstate topic, 'dvrk_psm' for CRTK/dVRK joint topics, else None."""
    if any(t.strip("/").split("/")[-1] == M.RAVEN_TOPIC for t in topics):
        return "raven2"
    return "dvrk_psm" if M.dvrk_namespaces(topics) else None


def read_bag(path: str | Path, robot: str | None = None, arms: str | None = None) -> BagRecording:
    """Read a ROS bag of dVRK PSMs or a Raven II into a `BagRecording` (see module doc).

    `robot`: dvrk_psm | raven2 (default: from the topics); `arms`: SOURCE=ARM pairs, e.g.
    `PSM1=left,PSM2=right` (dVRK default: PSM1=left, PSM2=right, others lower-cased) or
    `gold=left,green=right` (the Raven default).
    """
    path = Path(path)
    bag = Bag(path)
    try:
        found = detect_robot(set(bag.types))
        if robot not in (None, "dvrk_psm", "raven2"):
            raise BagError(f"{path}: unknown robot {robot!r} (dvrk_psm or raven2)")
        if found is None:
            raise BagError(
                f"{path}: no joint topic (looked for /<ARM>/measured_js, "
                f"/<ARM>/state_joint_current, ravenstate); topics: {sorted(bag.types)}"
            )
        if robot is not None and robot != found:
            raise BagError(f"{path}: --robot {robot} but the bag has {found} topics")
        mapping = parse_arms(arms)
        return _read_raven(bag, mapping) if found == "raven2" else _read_dvrk(bag, mapping)
    finally:
        bag.close()


# ---------------------------------------------------------------- dVRK


def _dvrk_arms(bag: Bag, mapping: dict[str, str]) -> dict[str, str]:
    """{namespace: arm name} of the arms to import."""
    found = M.dvrk_namespaces(set(bag.types))
    if mapping:
        missing = sorted(set(mapping) - set(found))
        if missing:
            raise BagError(
                f"{bag.path}: --arms names {missing}, the bag has joint topics for {found}"
            )
        return dict(mapping)
    psms = [ns for ns in found if ns.upper().startswith("PSM")] or found
    default = {"PSM1": "left", "PSM2": "right"}
    if len(psms) == 1:
        return {psms[0]: default.get(psms[0], "left")}
    return {ns: default.get(ns, ns.lower()) for ns in psms}


@dataclass
class _Stream:
    """One arm's measured joints on its own stamps (before pairing onto the timeline)."""

    ns: str
    topics: dict[str, str]
    t: np.ndarray
    q: np.ndarray
    jaw: np.ndarray | None


def _joint_stream(bag: Bag, ns: str, robot: robots.Robot, notes: list[str]) -> _Stream:
    names = set(bag.types)
    topic = M.crtk_topic(ns, "measured_js", names)
    msgs = bag.messages(topic, (JOINT_STATE,))
    if not msgs:
        raise BagError(f"{bag.path}: topic {topic} has no messages")
    where = f"{bag.path}: topic {topic}"
    q = joint_rows(msgs, robot, where)
    check_finite(q, where)
    t = np.array([s for s, _ in msgs], dtype=np.int64)
    topics = {"measured_js": topic}
    jaw = None
    jaw_topic = M.crtk_topic(ns, "jaw/measured_js", names)
    if jaw_topic is not None:
        jmsgs = bag.messages(jaw_topic, (JOINT_STATE,))
        jt = np.array([s for s, _ in jmsgs], dtype=np.int64)
        jv = np.array([m.position[0] if len(m.position) else np.nan for _, m in jmsgs])
        check_finite(jv, f"{bag.path}: topic {jaw_topic}")
        if len(jt):
            order = increasing(jt)
            jaw = np.interp(t, jt[order], jv[order])  # jaw topics may run at their own rate
            topics["jaw/measured_js"] = jaw_topic
    if jaw is None and "jaw" in list(msgs[0][1].name):  # dVRK 1.x: jaw in the joint state
        col = list(msgs[0][1].name).index("jaw")
        jaw = np.array([m.position[col] for _, m in msgs], dtype=float)
        topics["jaw"] = topic
    if jaw is None:
        notes.append(f"{ns}: no jaw topic: jaw unknown, jaw rules and jaw features are skipped")
    order = increasing(t)
    return _Stream(ns, topics, t[order], q[order], None if jaw is None else jaw[order])


def _paired_joints(bag: Bag, topic: str, robot, ref: np.ndarray, gap: float) -> np.ndarray | None:
    msgs = bag.messages(topic, (JOINT_STATE,))
    msgs = [(s, m) for s, m in msgs if len(m.position)]  # effort-mode setpoints: no positions
    if not msgs:
        return None
    t = np.array([s for s, _ in msgs], dtype=np.int64)
    q = joint_rows(msgs, robot, f"{bag.path}: topic {topic}")
    order = increasing(t)
    return take(q[order], pair_nearest(ref, t[order], gap))


def _pose_stream(bag: Bag, topic: str, t0: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps in s from t0, [M, 4, 4] poses) of a pose topic, strictly increasing."""
    msgs = bag.messages(topic, POSE_TYPES)
    if not msgs:
        return None
    t = np.array([s for s, _ in msgs], dtype=np.int64)
    T = np.stack([pose_matrix(m) for _, m in msgs])
    check_finite(T, f"{bag.path}: topic {topic}")
    order = increasing(t)
    return (t[order] - t0) * 1e-9, T[order]


def _period(t: np.ndarray, where: str) -> float:
    if len(t) < 2:
        raise BagError(f"{where}: fewer than 2 samples")
    return float(np.median(np.diff(t)))


def _read_dvrk(bag: Bag, mapping: dict[str, str]) -> BagRecording:
    robot = robots.load("dvrk_psm")
    notes: list[str] = []
    streams = {
        arm: _joint_stream(bag, ns, robot, notes) for ns, arm in _dvrk_arms(bag, mapping).items()
    }
    first = next(iter(streams.values()))
    ref = first.t
    gap = _period(ref, f"{bag.path}: topic {first.topics['measured_js']}")
    keep = np.ones(len(ref), dtype=bool)
    idx = {}
    for arm, s in streams.items():
        idx[arm] = pair_nearest(ref, s.t, gap)
        keep &= idx[arm] >= 0
    ref = ref[keep]
    names = set(bag.types)
    arms, records = {}, {}
    for arm, s in streams.items():
        i = idx[arm][keep]
        jaw = s.jaw[i] if s.jaw is not None else np.zeros(len(i))
        arms[arm] = ArmJoints("dvrk_psm", s.q[i], jaw, jaw_known=s.jaw is not None)
        topics = dict(s.topics)
        extra: dict[str, Any] = {}
        tp = M.crtk_topic(s.ns, "setpoint_js", names)
        if tp is not None and (sp := _paired_joints(bag, tp, robot, ref, gap)) is not None:
            extra["setpoint_q"], topics["setpoint_js"] = sp, tp
        t_s, gap_s = (ref - ref[0]) * 1e-9, gap * 1e-9
        for key, crtk in (("measured_pose", "measured_cp"), ("setpoint_pose", "setpoint_cp")):
            tp = M.crtk_topic(s.ns, crtk, names)
            if tp is not None and (stream := _pose_stream(bag, tp, int(ref[0]))) is not None:
                extra[key] = take(stream[1], pair_nearest(t_s, stream[0], gap_s))
                topics[crtk] = tp
                if crtk == "measured_cp":
                    extra["measured_cp"] = stream
        records[arm] = ArmRecord(s.ns, "dvrk_psm", topics, **extra)
    events = _dvrk_events(bag, {s.ns for s in streams.values()}, int(ref[0]))
    return _recording(bag, ref, arms, records, events, int((~keep).sum()), notes)


def _dvrk_events(bag: Bag, namespaces: set[str], t0: int) -> list[tuple[float, str, str, str]]:
    """Operating-state changes and error/warning/status texts, as (t, level, name, text)."""
    names = set(bag.types)
    events = []
    for ns in sorted(namespaces):
        tp = M.crtk_topic(ns, "operating_state", names)
        if tp is not None:
            last = None
            for s, m in bag.messages(tp, tuple(M.ros2_name(n) for n in M.CRTK_TYPES)):
                text = f"{m.state} (homed {bool(m.is_homed)}, busy {bool(m.is_busy)})"
                if text != last:
                    level = "error" if m.state == "FAULT" else "info"
                    events.append(((s - t0) * 1e-9, level, tp, text))
                last = text
        for kind in M.DVRK_TEXT_TOPICS:
            tp = M.crtk_topic(ns, kind, names)
            if tp is not None:
                level = {"status": "info"}.get(kind, kind)
                events += [
                    ((s - t0) * 1e-9, level, tp, m.data) for s, m in bag.messages(tp, (STRING,))
                ]
    return sorted((max(e[0], 0.0), *e[1:]) for e in events)


# ---------------------------------------------------------------- Raven II


def raven_joints(jpos_deg: np.ndarray, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """[N, 16] Raven joint fields (degrees) -> the twin's q [N, 6] (rad, m) and jaw [N] (rad).

    The Raven publishes every joint with RAD2DEG, the insertion too (metres x 180/pi).
    """
    J = np.radians(np.asarray(jpos_deg, dtype=float))
    base = 8 * arm
    q = J[:, [base + j for j in RAVEN_JOINTS]]
    g1, g2 = J[:, base + RAVEN_GRASP[0]], J[:, base + RAVEN_GRASP[1]]
    return np.column_stack([q, 0.5 * (g2 - g1)]), g1 + g2


def raven_poses(pos_um: np.ndarray, ori: np.ndarray, arm: int) -> np.ndarray:
    """[N, 6] `pos` (micrometres) and [N, 18] `ori` (row-major 3x3 per arm) -> [N, 4, 4] (m)."""
    n = len(pos_um)
    T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    T[:, :3, 3] = np.asarray(pos_um, dtype=float)[:, 3 * arm : 3 * arm + 3] * 1e-6
    T[:, :3, :3] = np.asarray(ori, dtype=float)[:, 9 * arm : 9 * arm + 9].reshape(n, 3, 3)
    return T


RAVEN_FIELDS = ("jpos", "jpos_d", "pos", "ori")


def raven_arm(field: dict[str, np.ndarray], arm: int) -> tuple[np.ndarray, ...]:
    """One Raven arm's (q, jaw, setpoint q, [N, 4, 4] pose) from the [N, ...] `RAVEN_FIELDS`
    of its raven_state messages (the importer's conversion; the live ROS 1 source's too)."""
    q, jaw = raven_joints(field["jpos"], arm)
    qd, _ = raven_joints(field["jpos_d"], arm)
    return q, jaw, qd, raven_poses(field["pos"], field["ori"], arm)


def _raven_arms(bag: Bag, mapping: dict[str, str]) -> dict[int, str]:
    mapping = mapping or {"gold": "left", "green": "right"}
    bad = sorted(set(mapping) - set(RAVEN_ARMS))
    if bad:
        raise BagError(f"{bag.path}: --arms {bad}: Raven arms are gold and green")
    return {RAVEN_ARMS[src]: arm for src, arm in mapping.items()}


def _read_raven(bag: Bag, mapping: dict[str, str]) -> BagRecording:
    topic = next(t for t in bag.types if t.strip("/").split("/")[-1] == M.RAVEN_TOPIC)
    msgs = bag.messages(topic, (M.RAVEN_TYPE,))
    where = f"{bag.path}: topic {topic}"
    if len(msgs) < 2:
        raise BagError(f"{where}: fewer than 2 messages")
    t = np.array([s for s, _ in msgs], dtype=np.int64)
    order = increasing(t)
    msgs = [msgs[i] for i in order]
    field = {
        name: np.array([np.asarray(getattr(m, name), dtype=float) for _, m in msgs])
        for name in RAVEN_FIELDS
    }
    for name, values in field.items():
        check_finite(values, f"{where} ({name})")
    arms, records = {}, {}
    for index, arm in _raven_arms(bag, mapping).items():
        name = RAVEN_ROBOTS[index]
        q, jaw, qd, pose = raven_arm(field, index)
        arms[arm] = ArmJoints(name, q, jaw)
        source = "gold" if index == 0 else "green"
        topics = {"measured_js": topic, "setpoint_js": topic, "measured_cp": topic}
        records[arm] = ArmRecord(source, name, topics, setpoint_q=qd, measured_pose=pose)
    events = []
    last = None
    for s, m in msgs:
        state = (int(m.runlevel), int(m.sublevel))
        if state != last:
            text = f"runlevel {state[0]} sublevel {state[1]}"
            events.append(((s - t[order][0]) * 1e-9, "info", topic, text))
        last = state
    dropped = len(t) - len(order)
    return _recording(bag, t[order], arms, records, events, dropped, [])


# ---------------------------------------------------------------- common


def _recording(bag, stamps, arms, records, events, dropped, notes) -> BagRecording:
    t = (stamps - stamps[0]) * 1e-9
    if len(t) < 2:
        raise BagError(f"{bag.path}: fewer than 2 paired joint samples")
    rate = 1.0 / float(np.median(np.diff(t)))
    robot = ",".join(f"{a}={r.robot}" for a, r in records.items())
    meta = {
        "robot": robot,
        "task": "",
        "rate_hz": round(rate, 3),
        "source": f"rosbag:{bag.format}",
        "bag": bag.path.name,
        "start_ns": int(stamps[0]),
        "jaw_known": {a: bool(j.jaw_known) for a, j in arms.items()},
    }
    traj = Trajectory(t, arms, meta=meta)
    return BagRecording(bag.path, bag.format, traj, records, events, int(stamps[0]), dropped, notes)
