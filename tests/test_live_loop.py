"""The live loop's parts without a network: bulk decoders against the reference decoders
(rosbags' ROS 1 `deserialize_ros1`, the DDS binding's CDR), the stall rule's floor, the
warm-up before `ready` (the first real sample compiles nothing), and the live samples'
setpoint / pose rows against the bag importer's (`twin replay` of the same recording)."""

from __future__ import annotations

import json
import struct
import threading
from pathlib import Path

import numpy as np
import pytest

import robots
from monitors.monitor import Sample
from twin.logs.topics import ENVELOPE
from twin.ros import messages as M
from twin.ros.bag import raven_arm
from twin.ros.bag_io import pose_matrix
from twin.ros.ros1_decode import (
    BASE,
    FixedLayout,
    JointStateLayout,
    header_frame_len,
    quat_matrices,
    split_frames,
    stamps,
)
from twin.ros.ros2_client import Msg, Paired, Pairer, batch_order
from viz.loops.live_loop import LiveMonitor, LiveSource, live_sample, warm_samples
from viz.loops.replay_loop import envelope_monitor

JS = "sensor_msgs/msg/JointState"


def _frames(raws: list[bytes]) -> bytearray:
    return bytearray(b"".join(struct.pack("<I", len(r)) + r for r in raws))


def _raven(store, rng, frame_id: str = ""):
    T = store.types
    f = {}
    for name, (kind, spec) in store.fielddefs[M.RAVEN_TYPE][1]:
        if kind == 3:
            f[name] = rng.normal(size=spec[1]).astype(BASE[spec[0][1][0]])
        elif kind == 1:
            f[name] = 3
    stamp = T["builtin_interfaces/msg/Time"](int(rng.integers(1, 9)), int(rng.integers(0, 9)))
    f["hdr"] = T["std_msgs/msg/Header"](1, stamp, frame_id)
    f["dt"] = T["builtin_interfaces/msg/Duration"](0, 1000)
    return T[M.RAVEN_TYPE](**f)


@pytest.mark.parametrize("variant", M.RAVEN_VARIANTS)
def test_raven_state_bulk_decode_is_rosbags(variant):
    store = M.typestore(1, variant)
    rng = np.random.default_rng(1)
    msgs = [_raven(store, rng, "base") for _ in range(5)]
    raws = [bytes(store.serialize_ros1(m, M.RAVEN_TYPE)) for m in msgs]
    buf = _frames(raws) + b"\x07\x00"  # and the start of a frame still on its way
    blocks, used = split_frames(buf)
    assert used == len(buf) - 2 and [len(b) for b in blocks] == [5]
    rows = FixedLayout(store, M.RAVEN_TYPE, header_frame_len(blocks[0][0])).rows(blocks[0])
    ref = [store.deserialize_ros1(r, M.RAVEN_TYPE) for r in raws]
    for name in ("jpos", "jpos_d", "pos", "ori"):
        np.testing.assert_array_equal(rows[name], [getattr(m, name) for m in ref])
    assert stamps(rows["hdr"]).tolist() == [
        m.hdr.stamp.sec * 10**9 + m.hdr.stamp.nanosec for m in ref
    ]
    # the conversion is the importer's function on the decoded columns
    field = {n: rows[n].astype(float) for n in ("jpos", "jpos_d", "pos", "ori")}
    q, jaw, qd, pose = raven_arm(field, 1)
    assert q.shape == (5, 6) and pose.shape == (5, 4, 4) and np.isfinite(jaw).all()


def test_joint_state_bulk_decode_and_a_layout_change():
    store = M.typestore(1)
    T = store.types

    def js(names, pos, sec=1):
        head = T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](sec, 5), "f")
        m = T[JS](head, names, np.asarray(pos, float), np.zeros(0), np.ones(len(pos)))
        return bytes(store.serialize_ros1(m, JS))

    raws = [js(["a", "b"], [i, -i], sec=i + 1) for i in range(4)] + [js(["a", "c"], [9, 8])]
    blocks, _ = split_frames(_frames(raws))
    assert [len(b) for b in blocks] == [5]  # same length, other names in the last one
    lay = JointStateLayout(store, raws[0])
    rows, same = lay.rows(blocks[0])
    assert same.tolist() == [True] * 4 + [False]
    assert rows["position"][:4].tolist() == [[i, -i] for i in range(4)]
    assert lay.stamps(rows)[:4].tolist() == [(i + 1) * 10**9 + 5 for i in range(4)]
    assert lay.names == ["a", "b"]


def test_pose_and_quaternions_are_the_importers():
    store = M.typestore(1)
    T = store.types
    rng = np.random.default_rng(2)
    q = rng.normal(size=(6, 4))
    ref, raws = [], []
    for x, y, z, w in q:
        P = "geometry_msgs/msg/"
        pose = T[P + "Pose"](T[P + "Point"](1.0, 2.0, 3.0), T[P + "Quaternion"](x, y, z, w))
        head = T["std_msgs/msg/Header"](0, T["builtin_interfaces/msg/Time"](1, 2), "")
        m = T[P + "PoseStamped"](head, pose)
        ref.append(pose_matrix(m))
        raws.append(bytes(store.serialize_ros1(m, P + "PoseStamped")))
    np.testing.assert_allclose(quat_matrices(q), np.stack(ref)[:, :3, :3], atol=1e-15)


def test_dds_joint_states_in_bulk_are_the_bindings():
    from cyclonedds.idl import IdlStruct

    from twin.ros.dds import CdrJointStates, joint_state

    names = ["outer_yaw", "outer_pitch", "jaw_x"]
    msgs = [joint_state(10**9 * i + 7, names, np.array([i, 0.5, -i])) for i in range(1, 5)]
    raws = [IdlStruct.serialize(m) for m in msgs]  # the binding's encoder
    block = np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), -1)
    lay = CdrJointStates(raws[0])
    assert lay.fits(block).all() and lay.names == names
    t, pos = lay.read(block)
    assert t.tolist() == [10**9 * i + 7 for i in range(1, 5)]
    assert pos.tolist() == [list(m.position) for m in msgs]
    other = IdlStruct.serialize(joint_state(1, ["a", "b", "c_xyzab"], np.zeros(3)))
    if len(other) == block.shape[1]:
        assert not lay.fits(np.frombuffer(other, np.uint8)[None])[0]


class _Quiet:
    """A subscriber with nothing to say, whose first arm's js last arrived at `arrival`."""

    def __init__(self) -> None:
        self.wake = threading.Event()
        self.live: set = set()
        self.topics = {("left", "js"): "/PSM1/measured_js"}
        self.received = self.dropped = 0
        self.bad: dict = {}
        self.t: float | None = None

    def take(self):
        return []

    def wait(self, timeout_s: float) -> None:
        pass

    def pending(self) -> bool:
        return False

    def arrival(self, arm, kind):
        return self.t

    def warm(self) -> None:
        pass

    def start(self) -> None:
        pass


class _Sink:
    def __init__(self) -> None:
        self.items: list[dict] = []

    def publish(self, obj: dict) -> None:
        self.items.append(obj)


def _loop(floor_s: float | None = None, rate: float = 1000.0, out: Path | None = None):
    """A warm loop on 20 samples at 1 kHz; `floor_s` None: the loop's default floor."""
    src = LiveSource(Path("x"), {"left": "dvrk_psm"}, ("left",), rate)
    sub, alarms, status = _Quiet(), _Sink(), _Sink()
    kw = {} if floor_s is None else {"stall_floor_s": floor_s}
    loop = LiveMonitor(envelope_monitor(src), sub, alarms, status, src, out=out, **kw)
    loop.warm()
    q = np.full(len(loop.monitor.envelope.robots["left"].joint_names), 0.1)
    for i in range(20):  # 20 samples at 1 kHz
        for p in loop.pairer.push(Msg("left", "js", 10**9 + i * 10**6, q.copy(), float(i))):
            loop._step(p)
    loop.pairer.flush()
    return loop, sub, alarms


def test_stall_needs_the_floor_and_three_periods():
    """The default limit is the larger of 3 periods and 20 ms (1 kHz: 20 ms); a floor of 0
    leaves the 3 periods."""
    loop, sub, alarms = _loop()
    assert (loop.stall_periods, loop.stall_floor_s) == (3.0, 0.020)
    sub.t = 100.0  # the last arrival
    loop._watch(100.0 + 0.015)  # 15 ms: 15 periods, but under the 20 ms floor
    assert loop.stats.stalls == 0
    loop._watch(100.0 + 0.021)
    assert loop.stats.stalls == 1 and alarms.items[-1]["rule"] == "stream_stalled"
    loop, sub, _ = _loop(floor_s=0.0)  # the flag set to 0: three periods decide
    sub.t = 100.0
    loop._watch(100.0 + 0.0029)
    assert loop.stats.stalls == 0
    loop._watch(100.0 + 0.0031)
    assert loop.stats.stalls == 1


def test_a_stall_turns_the_foxglove_marker_amber(tmp_path):
    """The live --out log: the arm's marker says `stalled` while the stream is silent, and
    the envelope margin is plotted; both in Foxglove's schemas (test_node checks those)."""
    import orjson
    from mcap.reader import make_reader

    out = tmp_path / "live.mcap"
    loop, sub, _ = _loop(out=out)
    sub.t = 100.0
    loop._watch(100.0 + 0.021)  # stalled
    assert loop.stats.stalls == 1
    loop._finish()
    states, margins = [], []
    with out.open("rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=["/monitor/left/scene", ENVELOPE]):
            msg = orjson.loads(m.data)
            if ch.topic == ENVELOPE:
                margins.append(msg["margin"])
            else:
                marker = next(e for e in msg["entities"] if e["id"] == "left/state")
                states.append(marker["metadata"][0]["value"])
    assert states[0] == "ok" and states[-1] == "stalled"
    assert margins and all(np.isfinite(margins))


def test_warm_up_compiles_everything_before_ready():
    """After `warm()` (status `ready`), a fresh stream's first samples with poses and
    setpoints compile no numba kernel: the first sample costs what later ones do."""
    from numba.core.registry import CPUDispatcher

    import monitors.envelope.kernel as ek
    import twin.fk_kernel as fk

    loop, _, _ = _loop()
    status = loop.status_pub.items
    assert status[0]["state"] == "ready"  # announced once warm, before any sample
    kernels = [f for m in (ek, fk) for f in vars(m).values() if isinstance(f, CPUDispatcher)]
    assert kernels
    before = {id(k): len(k.signatures) for k in kernels}
    fresh = loop.monitor.stream()
    for s in warm_samples(loop.source, loop.monitor)[:5]:
        fresh.step(Sample(s.t, s.q, s.jaw, pose=s.pose, setpoint=s.setpoint))
    assert {id(k): len(k.signatures) for k in kernels} == before


def test_live_samples_carry_the_importers_robot_rows():
    """A paired sample with the robot's pose and setpoints steps the envelope exactly as
    `twin replay` steps an imported bag's frame: the same tracking_error alarm."""
    src = LiveSource(Path("x"), {"left": "dvrk_psm"}, ("left",), 100.0)
    mon = envelope_monitor(src)
    live, replay = mon.stream(), mon.stream()
    nq = len(mon.envelope.robots["left"].joint_names)
    fired = []
    for i in range(400):
        q = np.full(nq, 0.1)
        sp = q + (0.3 if 250 <= i < 260 else 0.0)
        p = Paired(i * 10**7, {"left": q}, {"left": 0.2}, {"left": True}, {"left": sp},
                   {"left": None}, 0.0)  # fmt: skip
        a = live.step(live_sample(i * 0.01, p))
        b = replay.step(Sample(i * 0.01, {"left": q}, {"left": 0.2}, setpoint={"left": sp}))
        assert a.alarm == b.alarm
        fired += [x.reason for x in a.new_alarms]
    assert fired and fired[0].startswith("tracking_error")


def test_a_sample_waits_for_a_late_arm_then_goes_without_it():
    """Topics on separate connections arrive with skew: a sample waits for the other arm's
    joints up to `wait_s` of arrival time, then is dropped as unpaired (as the importer)."""
    p = Pairer(("left", "right"))
    q = np.zeros(6)
    ms = 1_000_000
    out = []
    for k in range(5):  # left runs 5 ms ahead of right: all still wait (within 100 ms)
        out += p.push(Msg("left", "js", 10 * ms + k * ms, q, 0.001 * k))
    assert out == [] and p.waiting == 5
    out += p.push(Msg("right", "js", 10 * ms, q, 0.005))  # the late partner of the first
    assert [x.stamp for x in out] == [10 * ms]
    out += p.push(Msg("left", "js", 15 * ms, q, 0.105))  # 104 ms after 11 ms arrived
    assert [x.stamp for x in out] == [10 * ms, 11 * ms]  # 11 ms: right's 10 ms is nearest
    assert p.unpaired == 3 and p.waiting == 1  # 12..14 ms gave up on their partner


class _Cycles(_Quiet):
    """A subscriber that hands the loop one robot cycle's messages per wake-up (in
    `batch_order`, as `CrtkSubscriber.take` does), then asks the loop to stop."""

    def __init__(self, cycles: list[list[Msg]], stop: threading.Event) -> None:
        super().__init__()
        self.cycles, self.stop = cycles, stop
        self.topics = {("right", "js"): "/PSM2/measured_js"}

    def take(self):
        if not self.cycles:
            self.stop.set()
            return []
        self.received += len(self.cycles[0])
        return batch_order(self.cycles.pop(0), "right")


def _bag_cycles(path: Path) -> list[list[Msg]]:
    """A dVRK bag's PSM2 messages as the robot sends them: per 10 ms cycle its measured_js,
    setpoint_js (stamped 0.2 ms later) and measured_cp (~3 ms later)."""
    from twin.ros.bag_io import Bag, joint_rows

    robot = robots.load("dvrk_psm")
    bag = Bag(path)
    msgs: list[Msg] = []
    for kind, crtk in (("js", "measured_js"), ("setpoint", "setpoint_js")):
        got = bag.messages(f"/PSM2/{crtk}", ())
        q = joint_rows(got, robot, crtk)
        msgs += [Msg("right", kind, s, q[i], 0.0) for i, (s, _m) in enumerate(got)]
    msgs += [
        Msg("right", "cp", s, pose_matrix(m), 0.0) for s, m in bag.messages("/PSM2/measured_cp", ())
    ]
    bag.close()
    t0 = min(m.stamp for m in msgs if m.kind == "js")
    cycles: dict[int, list[Msg]] = {}
    for m in msgs:  # the cycle a message belongs to: its joints' stamp, rounded to 10 ms
        cycles.setdefault(round((m.stamp - t0) / 1e7), []).append(m)
    return [cycles[k] for k in sorted(cycles)]


def test_live_pose_and_setpoint_rows_and_alarms_are_the_imported_bags(tmp_path, capsys):
    """A dVRK bag whose measured joint leaves the robot's pose and setpoint at 3 s, sent
    cycle by cycle through the live loop's input: each sample's setpoint and pose are the
    ones `twin import-rosbag` pairs with its joints (so tracking_error and pose_consistency
    see what they see in a replay: test_live_samples_carry_the_importers_robot_rows), and
    the loop raises exactly `twin replay`'s alarms on the bag, pose_consistency among them."""
    from tests.test_rosbag import dvrk_bag
    from twin.cli import main
    from twin.logs import read_log

    bag, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=4.0, diverge=(1, 0.15, 3.0))
    assert main(["import-rosbag", str(bag), "--out", str(tmp_path / "log.mcap")]) == 0
    arm = read_log(tmp_path / "log.mcap").require_trajectory().arms["right"]
    assert main(["replay", str(bag), "--fast", "--quiet", "--json", str(tmp_path / "r.json")]) == 0
    capsys.readouterr()
    expected = json.loads((tmp_path / "r.json").read_text())["alarms"]
    assert any(a["reason"].startswith("pose_consistency") for a in expected), expected

    pairer = Pairer(("right",))
    paired = [p for c in _bag_cycles(bag) for m in batch_order(c, "right") for p in pairer.push(m)]
    paired += pairer.flush()
    assert len(paired) == len(arm.q) and pairer.unpaired == 0
    np.testing.assert_array_equal(np.stack([p.q["right"] for p in paired]), arm.q)
    np.testing.assert_allclose(np.stack([p.setpoint["right"] for p in paired]), arm.setpoint_q)
    np.testing.assert_allclose(np.stack([p.pose["right"] for p in paired]), arm.measured_pose,
                               atol=1e-12)  # fmt: skip

    src = LiveSource(Path("live"), {"right": "dvrk_psm"}, ("right",), 100.0)
    stop = threading.Event()
    alarms = _Sink()
    loop = LiveMonitor(envelope_monitor(src), _Cycles(_bag_cycles(bag), stop), alarms, _Sink(), src)
    loop.run(stop)
    assert loop.stats.samples == len(arm.q)
    starts = [a for a in alarms.items if a["event"] == "start" and a["source"] != "stream"]
    assert [(a["reason"], a["source"]) for a in starts] == [
        (e["reason"], e["source"]) for e in expected
    ]
    for a, e in zip(starts, expected, strict=True):
        assert abs(a["start"] - e["start"]) <= 1e-6
