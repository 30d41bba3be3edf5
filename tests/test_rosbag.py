"""ROS-bag import and the twin checking the robot, on small bags written here with rosbags.

The bags carry a known joint trajectory (inside the robot's limits) with header-stamp jitter;
the robot's own Cartesian pose is base . FK(q) for a known base transform, so the fitted base
and the residuals have exact expectations.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

import robots
from monitors.envelope.robot_checks import (
    PoseConsistency,
    TrackingError,
    fit_base_transform,
    pose_check,
    pose_residuals,
)
from twin.cli import main as twin_main
from twin.cli import rosbag as cli_rosbag
from twin.fk import batch_poses
from twin.logs import read_log
from twin.ros import messages as M
from twin.ros.bag import BagError, is_rosbag, read_bag

PSM = robots.load("dvrk_psm")
NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # absolute stamps, as on a real robot


def _base() -> np.ndarray:
    """A known base transform (robot frame <- twin base)."""
    a = 0.4
    B = np.eye(4)
    B[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    B[:3, 3] = [0.1, -0.05, 0.2]
    return B


def known_q(robot: robots.Robot, t: np.ndarray) -> np.ndarray:
    """Smooth joint motion inside the robot's limits (a third of each range around the middle)."""
    mid, half = 0.5 * (robot.lower + robot.upper), 0.5 * (robot.upper - robot.lower)
    phase = np.arange(robot.nq)
    return mid + 0.3 * half * np.sin(2 * np.pi * 0.4 * t[:, None] + phase)


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    w = np.sqrt(max(1e-12, 1 + np.trace(R))) / 2
    x = (R[2, 1] - R[1, 2]) / (4 * w)
    y = (R[0, 2] - R[2, 0]) / (4 * w)
    z = (R[1, 0] - R[0, 1]) / (4 * w)
    return x, y, z, w


class Bag:
    """Write one bag: ROS 1 (.bag), ROS 2 sqlite3 or ROS 2 mcap, with the shipped types."""

    def __init__(self, path: Path, kind: str, raven_variant: str = M.RAVEN_VARIANTS[0]) -> None:
        self.kind = kind
        self.ros = 1 if kind == "ros1" else 2
        self.store = M.typestore(self.ros, raven_variant)
        if kind == "ros1":
            self.path = path.with_suffix(".bag")
            self.w = Writer1(self.path)
        else:
            self.path = path
            plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conns: dict[str, object] = {}
        self.T = self.store.types

    def header(self, ns: int):
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)
        if self.ros == 1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="")
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id="")

    def write(self, topic: str, msgtype: str, ns: int, msg) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msgtype, typestore=self.store)
        ser = self.store.serialize_ros1 if self.ros == 1 else self.store.serialize_cdr
        self.w.write(self.conns[topic], ns, ser(msg, msgtype))

    def joint_state(self, topic: str, ns: int, names, pos) -> None:
        msg = self.T["sensor_msgs/msg/JointState"](
            header=self.header(ns),
            name=list(names),
            position=np.asarray(pos, dtype=np.float64),
            velocity=np.zeros(len(pos)),
            effort=np.zeros(0),
        )
        self.write(topic, "sensor_msgs/msg/JointState", ns, msg)

    def pose(self, topic: str, ns: int, T: np.ndarray, transform: bool = False) -> None:
        x, y, z, w = _quat(T[:3, :3])
        q = self.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
        if transform:
            v = self.T["geometry_msgs/msg/Vector3"](*T[:3, 3])
            body = self.T["geometry_msgs/msg/Transform"](translation=v, rotation=q)
            msg = self.T["geometry_msgs/msg/TransformStamped"](
                header=self.header(ns), child_frame_id="tool", transform=body
            )
            self.write(topic, "geometry_msgs/msg/TransformStamped", ns, msg)
            return
        p = self.T["geometry_msgs/msg/Point"](*T[:3, 3])
        body = self.T["geometry_msgs/msg/Pose"](position=p, orientation=q)
        msg = self.T["geometry_msgs/msg/PoseStamped"](header=self.header(ns), pose=body)
        self.write(topic, "geometry_msgs/msg/PoseStamped", ns, msg)

    def close(self) -> Path:
        self.w.close()
        return self.path


def dvrk_bag(
    path: Path,
    kind: str = "ros1",
    *,
    seconds: float = 3.0,
    jaw: bool = False,
    offset: tuple[int, float, float] | None = None,  # joint, rad, from time
    diverge: tuple[int, float, float] | None = None,  # joint, rad, from time (measured only)
    arms: tuple[str, ...] = ("PSM2",),
    names: tuple[str, ...] = PSM.joint_names,
    transform: bool = False,
    seed: int = 0,
    cp_delay: float = 3e-3,
) -> tuple[Path, np.ndarray, np.ndarray]:
    """A dVRK bag at ~100 Hz with +-1 ms jitter; measured_cp stamped cp_delay after measured_js.

    Returns the bag, the nominal times and the true joints (before offset / divergence).
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * 100)
    t = np.arange(n) * 0.01
    q = known_q(PSM, t)
    T = _base() @ batch_poses(PSM, q)
    bag = Bag(path, kind)
    for ns_arm in arms:
        stamps = T0 + np.round((t + rng.uniform(-1e-3, 1e-3, n)) * NS).astype(np.int64)
        cp_stamps = stamps + int(cp_delay * NS) + rng.integers(-500_000, 500_000, n)
        for i in range(n):
            meas = q[i].copy()
            if offset is not None and t[i] >= offset[2]:
                meas[offset[0]] += offset[1]
            if diverge is not None and t[i] >= diverge[2]:
                meas[diverge[0]] += diverge[1]
            bag.joint_state(f"/{ns_arm}/measured_js", int(stamps[i]), names, meas)
            bag.joint_state(f"/{ns_arm}/setpoint_js", int(stamps[i]) + 200_000, names, q[i])
            bag.pose(f"/{ns_arm}/measured_cp", int(cp_stamps[i]), T[i], transform)
            if jaw:
                bag.joint_state(f"/{ns_arm}/jaw/measured_js", int(stamps[i]), ["jaw"], [0.3])
        state = bag.T["crtk_msgs/msg/OperatingState"](
            header=bag.header(int(T0)), state="ENABLED", is_homed=True, is_busy=False
        )
        bag.write(f"/{ns_arm}/operating_state", "crtk_msgs/msg/OperatingState", int(T0), state)
    return bag.close(), t, q


def raven_bag(path: Path, kind: str, variant: str, seconds: float = 0.4) -> tuple[Path, dict]:
    """A Raven II `ravenstate` bag at 1 kHz: jpos in degrees, pos in micrometres."""
    n = int(seconds * 1000)
    t = np.arange(n) * 1e-3
    bag = Bag(path, kind, variant)
    truth = {}
    fields = dict(bag.store.fielddefs[M.RAVEN_TYPE][1])
    jpos = np.zeros((n, 16))
    pos = np.zeros((n, 6))
    ori = np.zeros((n, 18))
    for a, name in enumerate(("raven2_left", "raven2_right")):
        r = robots.load(name)
        q = known_q(r, t)
        g1 = np.full(n, 0.2)
        g2 = g1 + 2 * q[:, 5]  # grasper yaw = (g2 - g1) / 2, opening g1 + g2
        jpos[:, 8 * a + np.array([0, 1, 2, 4, 5])] = np.degrees(q[:, :5])
        jpos[:, 8 * a + 6], jpos[:, 8 * a + 7] = np.degrees(g1), np.degrees(g2)
        T = _base() @ batch_poses(r, q)
        pos[:, 3 * a : 3 * a + 3] = np.round(T[:, :3, 3] * 1e6)
        ori[:, 9 * a : 9 * a + 9] = T[:, :3, :3].reshape(n, 9)
        truth[a] = (q, g1 + g2)
    Msg = bag.T[M.RAVEN_TYPE]
    for i in range(n):
        kw = {}
        for fname, (_nt, spec) in fields.items():
            if fname == "hdr":
                kw[fname] = bag.header(T0 + int(t[i] * NS))
            elif fname == "dt":
                kw[fname] = bag.T["builtin_interfaces/msg/Duration"](sec=0, nanosec=1_000_000)
            elif isinstance(spec[1], int) and isinstance(spec[0], tuple):  # fixed array
                base = spec[0][1][0]
                kw[fname] = np.zeros(spec[1], dtype={"char": "uint8"}.get(base, base))
            else:
                kw[fname] = 0
        kw.update(
            runlevel=3,
            sublevel=0,
            jpos=jpos[i].astype(np.float32),
            jpos_d=jpos[i].astype(np.float32),
            pos=pos[i].astype(np.int32),
            ori=ori[i].astype(np.float32),
        )
        bag.write("/ravenstate", M.RAVEN_TYPE, T0 + int(t[i] * NS), Msg(**kw))
    return bag.close(), truth


# ---------------------------------------------------------------- dVRK


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_dvrk_bag_imports_with_jitter_and_the_pose_check_finds_the_base(tmp_path, kind):
    path, t, q = dvrk_bag(tmp_path / "psm", kind, jaw=(kind != "ros1"), transform=kind == "ros1")
    rec = read_bag(path)
    traj = rec.trajectory
    assert list(traj.arms) == ["right"]  # PSM2 -> right by default
    np.testing.assert_allclose(traj.arms["right"].q, q, atol=1e-12)
    np.testing.assert_allclose(traj.t, t, atol=2.5e-3)  # header stamps, jitter kept
    assert rec.start_ns > T0 - NS // 100
    assert traj.arms["right"].jaw_known is (kind != "ros1")
    out = tmp_path / "log.mcap"
    result = cli_rosbag.import_rosbag(path, out, fit_seconds=None)
    pc = result["arms"]["right"]["pose_check"]
    assert pc["max_mm"] < 1e-6 and pc["max_deg"] < 1e-6
    np.testing.assert_allclose(np.array(pc["base_transform"]), _base(), atol=1e-9)
    assert result["arms"]["right"]["pose_consistency"]["fired_samples"] == 0
    assert all(r["fired_samples"] == 0 for r in result["arms"]["right"]["tracking_error"].values())
    log = read_log(out)
    np.testing.assert_allclose(log.trajectory.arms["right"].q, q, atol=1e-12)
    states = [m["message"] for m in log.messages if m["name"] == "/PSM2/operating_state"]
    assert states == ["ENABLED (homed True, busy False)"]
    if kind == "ros1":
        assert result["arms"]["right"]["jaw"] == "unknown"
        assert any("jaw rules and jaw features are skipped" in s for s in result["skipped"])
        assert log.meta["jaw_known"] == {"right": False}
    else:
        np.testing.assert_allclose(log.trajectory.arms["right"].jaw, 0.3)


def test_encoder_offset_raises_the_residual_by_its_effect(tmp_path):
    delta, onset = 0.05, 1.5
    path, t, q = dvrk_bag(tmp_path / "psm", "ros1", offset=(0, delta, onset))
    result = cli_rosbag.import_rosbag(path, tmp_path / "log.mcap", fit_seconds=1.0)
    arm = result["arms"]["right"]
    # expected effect: the twin's tool point moves by |FK(q + delta e0) - FK(q)|
    shifted = q.copy()
    shifted[:, 0] += delta
    effect = np.linalg.norm(
        batch_poses(PSM, shifted)[:, :3, 3] - batch_poses(PSM, q)[:, :3, 3], axis=1
    )
    rec = read_bag(path)
    twin_T = batch_poses(PSM, rec.trajectory.arms["right"].q)
    B = np.array(arm["pose_check"]["base_transform"])
    dp, da = pose_residuals(B, twin_T, rec.arms["right"].measured_pose)
    after = rec.trajectory.t >= onset + 0.02
    before = rec.trajectory.t < onset - 0.02
    assert dp[before].max() < 1e-6
    np.testing.assert_allclose(
        dp[after], effect[np.searchsorted(t, rec.trajectory.t[after] - 2e-3)], atol=2e-3
    )
    np.testing.assert_allclose(np.median(dp[after]), np.median(effect[t >= onset]), rtol=0.05)
    assert np.degrees(da[after]).min() > np.degrees(delta) * 0.5
    pcr = arm["pose_consistency"]
    assert pcr["fired_samples"] > 0 and onset <= pcr["first_fired_t"] < onset + 0.1
    assert arm["pose_check"]["max_mm"] == pytest.approx(dp.max() * 1e3)


def test_tracking_error_fires_on_the_diverging_joint_only(tmp_path):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "mcap", diverge=(4, 0.2, 2.0))
    result = cli_rosbag.import_rosbag(path, tmp_path / "log.mcap")
    te = result["arms"]["right"]["tracking_error"]
    fired = {j for j, r in te.items() if r["fired_samples"]}
    assert fired == {"outer_wrist_pitch"}
    assert 2.0 <= te["outer_wrist_pitch"]["first_fired_t"] < 2.1
    assert te["outer_wrist_pitch"]["max"] == pytest.approx(0.2, abs=1e-9)
    assert te["outer_insertion"]["bound"] == 0.005 and te["outer_yaw"]["bound"] == 0.1


def test_poses_stamped_one_cycle_late_are_paired_with_their_own_joints(tmp_path):
    """As on a real PSM2 bag: measured_cp stamped about one period after measured_js."""
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", cp_delay=10e-3, seconds=2.0)
    rec = read_bag(path)
    twin_T = batch_poses(PSM, rec.trajectory.arms["right"].q)
    naive = pose_residuals(
        fit_base_transform(twin_T, rec.arms["right"].measured_pose),
        twin_T,
        rec.arms["right"].measured_pose,
    )[0]
    assert np.nanmedian(naive) > 1e-4  # the nearest stamp is the previous cycle's pose
    result = cli_rosbag.import_rosbag(path, tmp_path / "log.mcap", fit_seconds=None)
    pc = result["arms"]["right"]["pose_check"]
    assert pc["pair_lag_s"] == pytest.approx(0.01, abs=1e-3)
    assert pc["max_mm"] < 1e-6


def test_two_arms_are_paired_onto_one_timeline(tmp_path):
    path, _t, q = dvrk_bag(tmp_path / "psm", "sqlite3", arms=("PSM1", "PSM2"), seconds=1.0)
    rec = read_bag(path, arms="PSM1=right,PSM2=left")
    assert set(rec.trajectory.arms) == {"left", "right"}
    assert rec.arms["left"].source == "PSM2"
    assert len(rec.trajectory) + rec.dropped == len(q)
    np.testing.assert_allclose(rec.trajectory.arms["left"].q, q[: len(rec.trajectory)], atol=1e-12)


def test_dvrk_1x_names_through_the_alias_table(tmp_path):
    """dVRK 1.x: /dvrk/PSM1/state_joint_current with the jaw inside, TransformStamped poses."""
    rng = np.random.default_rng(1)
    n = 60
    t = np.arange(n) * 0.01
    q = known_q(PSM, t)
    T = _base() @ batch_poses(PSM, q)
    bag = Bag(tmp_path / "old", "ros1")
    names = [*PSM.joint_names, "jaw"]
    for i in range(n):
        ns = T0 + int((t[i] + rng.uniform(-1e-3, 1e-3)) * NS)
        bag.joint_state("/dvrk/PSM1/state_joint_current", ns, names, [*q[i], 0.25])
        bag.joint_state("/dvrk/PSM1/state_joint_desired", ns, names, [*q[i], 0.25])
        bag.pose("/dvrk/PSM1/position_cartesian_current", ns + 2_000_000, T[i], transform=True)
    bag.write(
        "/dvrk/PSM1/error",
        "std_msgs/msg/String",
        T0 + NS // 4,
        bag.T["std_msgs/msg/String"](data="PSM1: tracking error"),
    )
    path = bag.close()
    result = cli_rosbag.import_rosbag(path, tmp_path / "log.mcap", fit_seconds=None)
    arm = result["arms"]["left"]  # PSM1 -> left
    assert arm["topics"]["measured_js"] == "/dvrk/PSM1/state_joint_current"
    assert arm["jaw"] == "measured" and arm["pose_check"]["max_mm"] < 1e-6
    log = read_log(tmp_path / "log.mcap")
    np.testing.assert_allclose(log.trajectory.arms["left"].jaw, 0.25)
    texts = [(m["level"], m["message"]) for m in log.messages]
    assert (4, "PSM1: tracking error") in texts


# ---------------------------------------------------------------- Raven II


@pytest.mark.parametrize(
    ("kind", "variant"), [("ros1", "uw_kinetic"), ("mcap", "uva"), ("sqlite3", "uw_initial")]
)
def test_raven_bag_converts_degrees_and_micrometres(tmp_path, kind, variant):
    path, truth = raven_bag(tmp_path / "raven", kind, variant)
    rec = read_bag(path, robot="raven2")
    traj = rec.trajectory
    assert traj.robots() == {"left": "raven2_left", "right": "raven2_right"}
    for a, arm in enumerate(("left", "right")):
        q, jaw = truth[a]
        np.testing.assert_allclose(traj.arms[arm].q, q, atol=1e-6)  # float32 degrees
        np.testing.assert_allclose(traj.arms[arm].jaw, jaw, atol=1e-6)
    assert traj.rate_hz == pytest.approx(1000.0)
    result = cli_rosbag.import_rosbag(path, tmp_path / "log.mcap", fit_seconds=None)
    for arm in ("left", "right"):
        pc = result["arms"][arm]["pose_check"]
        assert pc["max_mm"] < 0.01 and pc["max_deg"] < 1e-3  # micrometre rounding, float32
        np.testing.assert_allclose(np.array(pc["base_transform"]), _base(), atol=1e-5)


# ---------------------------------------------------------------- rules, pure


def test_base_fit_recovers_a_transform_from_orientation_alone():
    t = np.linspace(0, 1, 5)
    twin_T = batch_poses(PSM, known_q(PSM, t))
    twin_T[:, :3, 3] = 0.0  # no position spread: only orientations constrain R
    robot_T = _base() @ twin_T
    np.testing.assert_allclose(fit_base_transform(twin_T, robot_T), _base(), atol=1e-9)


def test_rules_need_consecutive_violations():
    rule = TrackingError(hold=3).fit(("a",), np.array([False]))
    err = np.array([0.2, 0.0, 0.2, 0.2, 0.2])[:, None]
    assert rule.run("left", np.zeros_like(err), err)[:, 0].tolist() == [0, 0, 0, 0, 1]
    pose = PoseConsistency(fit_seconds=None, hold=1)
    T = batch_poses(PSM, known_q(PSM, np.linspace(0, 1, 10)))
    pose.fit(np.linspace(0, 1, 10), T, T)
    moved = T[:1].copy()
    moved[:, :3, 3] += [0.004, 0, 0]
    assert pose.run("left", T[:1], moved)[0] and not pose.run("left", T[:1], T[:1])[0]
    none = np.full_like(T, np.nan)  # a bag whose poses pair with no joint sample
    empty = PoseConsistency(fit_seconds=None).fit(np.linspace(0, 1, 10), T, none)
    assert not empty.run("left", T, none).any()
    assert pose_check(empty.base_transform_, T, none)["samples"] == 0


def test_the_importer_and_the_envelope_hold_the_robot_checks_alike():
    """One hold rule: the bag importer's rules fire on the samples where the envelope's
    pose_consistency / tracking_error rows (batch and streaming) exceed their bounds."""
    from monitors.envelope.robot_rows import RobotCheckStream, pose_rows
    from monitors.envelope.rules import EnvelopeConfig

    rng = np.random.default_rng(3)
    n = 300
    t = np.arange(n) * 0.01
    q = known_q(PSM, t)
    twin_T = batch_poses(PSM, q)
    robot_T = _base() @ twin_T
    robot_T[:, :3, 3] += (rng.random((n, 1)) < 0.3) * rng.normal(0, 0.006, (n, 3))
    robot_T[150:160] = np.nan  # no pose paired: never fires, breaks a run
    cfg = EnvelopeConfig(pose_fit_seconds=0.3, robot_check_hold=2)
    pose = PoseConsistency(fit_seconds=0.3, hold=2).fit(t, twin_T, robot_T)
    after = t - t[0] > 0.3  # (the envelope's rows are NaN in the fit window)
    fired = pose.run("left", twin_T, robot_T)
    rows = pose_rows(t, twin_T, robot_T, cfg)
    with np.errstate(invalid="ignore"):
        by_rows = (rows > pose.bounds).any(axis=1)
    assert fired[after].tolist() == by_rows[after].tolist() and fired[after].any()
    setpoint = q + (rng.random(q.shape) < 0.5) * rng.normal(0, 0.1, q.shape)
    setpoint[20:30] = np.nan
    rule = TrackingError(hold=2).fit(PSM.joint_names, np.array([0, 0, 1, 0, 0, 0], bool))
    stream = RobotCheckStream({"left": PSM}, ("left",), cfg)
    stepped = [
        stream.step(ti, {"left": np.r_[T[:3, 3], T[:3, :3].ravel(), np.zeros(7)]},
                    {"left": qi}, None, {"left": si})[1][0] > rule.bounds_
        for ti, T, qi, si in zip(t, twin_T, q, setpoint, strict=True)
    ]  # fmt: skip
    assert np.array_equal(np.array(stepped), rule.run("left", q, setpoint)) and np.any(stepped)


# ---------------------------------------------------------------- bad bags: exit 2


def _run(capsys, *argv) -> tuple[int, str]:
    code = twin_main(["import-rosbag", *map(str, argv)])
    return code, capsys.readouterr().err


def test_cli_writes_the_log_and_the_json(tmp_path, capsys):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=1.0)
    out, js = tmp_path / "out.mcap", tmp_path / "s.json"
    code = twin_main(["import-rosbag", str(path), "--out", str(out), "--json", str(js)])
    assert code == 0 and out.is_file()
    summary = json.loads(js.read_text())
    assert set(summary["arms"]["right"]["pose_check"]) >= {
        "median_mm", "p99_mm", "max_mm", "median_deg", "max_deg", "base_transform"
    }  # fmt: skip
    assert "pose_check" in capsys.readouterr().out


def test_wrong_joint_names_exit_2_naming_the_topic(tmp_path, capsys):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=0.2, names=tuple("abcdef"))
    code, err = _run(capsys, path, "--out", tmp_path / "o.mcap")
    assert code == 2 and "/PSM2/measured_js" in err and "do not match robot dvrk_psm" in err
    assert not (tmp_path / "o.mcap").exists()


def test_no_joint_topic_exits_2(tmp_path, capsys):
    bag = Bag(tmp_path / "cp", "mcap")
    bag.pose("/PSM1/measured_cp", T0, np.eye(4))
    code, err = _run(capsys, bag.close(), "--out", tmp_path / "o.mcap")
    assert code == 2 and "no joint topic" in err and "/PSM1/measured_cp" in err


def test_unknown_type_on_the_joint_topic_exits_2(tmp_path, capsys):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg("float64[] q", "acme_msgs/msg/Joints"))
    bag = Bag(tmp_path / "odd", "mcap")
    bag.store = store  # write with a type the importer does not know
    msg = store.types["acme_msgs/msg/Joints"](q=np.zeros(6))
    bag.write("/PSM1/measured_js", "acme_msgs/msg/Joints", T0, msg)
    code, err = _run(capsys, bag.close(), "--out", tmp_path / "o.mcap")
    assert code == 2 and "topic /PSM1/measured_js has type acme_msgs/msg/Joints" in err


def test_truncated_bag_exits_2(tmp_path, capsys):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=0.5)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    code, err = _run(capsys, cut, "--out", tmp_path / "o.mcap")
    assert code == 2 and str(cut) in err and "truncated or damaged" in err
    assert len(err.strip().splitlines()) == 1


def test_robot_that_does_not_fit_the_bag_is_refused(tmp_path):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "ros1", seconds=0.2)
    with pytest.raises(BagError, match="--robot raven2"):
        read_bag(path, robot="raven2")


def test_is_rosbag_tells_bags_from_project_logs(tmp_path):
    path, _t, _q = dvrk_bag(tmp_path / "psm", "mcap", seconds=0.2)
    assert is_rosbag(path) and is_rosbag(next(path.glob("*.mcap")))
    log = tmp_path / "log.mcap"
    cli_rosbag.import_rosbag(path, log)
    assert not is_rosbag(log)
