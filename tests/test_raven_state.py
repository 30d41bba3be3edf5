"""Raven II's raven_2/raven_state: the shipped variants are the published ones, and each reads back.

Per shipped variant, a `ravenstate` bag is written with rosbags from the variant's .msg, every
field filled with values of its own: as a ROS 1 bag (the definition embedded, as a real bag
holds it) and as a ROS 2 bag stripped of its definitions (the importer then picks the variant
by the message's size). Both read back through `read_bag`, the function `twin import-rosbag`
calls, to the joints the importer derives (degrees -> rad, micrometres -> m, gold/green ->
arms, the jaw from jpos' grasper joints), and every field of the decoded message is the one
written: a variant that is a prefix of another (later fields appended) must not be taken for it.
"""

from __future__ import annotations

import dataclasses
import re
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import get_types_from_msg

import robots
from tests.test_rosbag import NS, T0, known_q
from twin.cli import main as twin_main
from twin.logs import read_log
from twin.ros import messages as M
from twin.ros.bag import read_bag
from twin.ros.bag_io import Bag

# ../shared/robot_logs.md: every published msg/raven_state.msg, the fields after encVals.
HEAD = "hdr runlevel sublevel last_seq type pos ori ori_d pos_d dt encVals".split()
BASE = "tau mpos jpos mvel jvel mpos_d jpos_d grasp_d encoffsets"
SIM = "tau mpos jpos mvel mvel_d jvel mpos_d jpos_d grasp_d encoffsets current_cmd"
SIMS = "err_msg sim_mpos sim_mvel sim_jpos"
PUBLISHED = {  # variant: (repository and commit(s) its header comment cites, fields)
    "uw_initial": (("uw-biorobotics/raven2 @6230dc5", "@ac947a1", "@e183f16"), BASE),
    "uw_kinetic": (("uw-biorobotics/raven2 @e6bcd26",), f"dac_val {BASE} jac_vel jac_f"),
    "csl_2015_10_07": (("CSLDepend/raven2_sim @552d366",), f"{BASE} current_cmd"),
    "csl_2015_10_22": (("CSLDepend/raven2_sim @6499608",), SIM),
    "csl_2015_11_10": (("CSLDepend/raven2_sim @f534c2b",), f"{SIM} err_msg"),
    "csl_2015_11_18": (("CSLDepend/raven2_sim @126abc5",), f"{SIM} err_msg sim_mpos sim_mvel"),
    "csl_2015_12_01": (("CSLDepend/raven2_sim @4feb601",), f"{SIM} {SIMS}"),
    "uva": (("UVA-DSA/raven2_sim @417437e",), f"dac_val {SIM} {SIMS} seg_label"),
}  # fmt: skip
TYPES = {  # field: (base type, array size or 0) as in the published files
    "hdr": ("std_msgs/msg/Header", 0),
    "dt": ("builtin_interfaces/msg/Duration", 0),
    "runlevel": ("int32", 0), "sublevel": ("int32", 0), "last_seq": ("int32", 0),
    "type": ("int32", 2), "pos": ("int32", 6), "ori": ("float32", 18), "ori_d": ("float32", 18),
    "pos_d": ("int32", 6), "encVals": ("int32", 16), "dac_val": ("int32", 16),
    "grasp_d": ("float32", 2), "current_cmd": ("int32", 16), "err_msg": ("char", 1024),
    "sim_mpos": ("float32", 3), "sim_mvel": ("float32", 3), "sim_jpos": ("float32", 3),
    "seg_label": ("int32", 0), "jac_vel": ("float32", 12), "jac_f": ("float32", 12),
}  # fmt: skip
N = 12  # messages per bag (1 kHz)
TOPIC = "/ravenstate"


def _layout(variant: str) -> list[tuple[str, tuple[str, int]]]:
    """(field, (base type, size)) of a shipped variant, as rosbags parses its .msg."""
    text = M.msg_text("raven_2", f"raven_state_{variant}.msg")
    fields = get_types_from_msg(text, M.RAVEN_TYPE)[M.RAVEN_TYPE][1]
    out = []
    for name, (kind, spec) in fields:
        if kind.name == "ARRAY":
            out.append((name, (spec[0][1][0], spec[1])))
        else:
            out.append((name, (spec if kind.name == "NAME" else spec[0], 0)))
    return out


def test_the_shipped_variants_are_exactly_the_published_versions():
    files = {p.stem.removeprefix("raven_state_") for p in (M.MSG_DIR / "raven_2").glob("*.msg")}
    assert files == set(M.RAVEN_VARIANTS) == set(PUBLISHED)
    for variant, (cites, after) in PUBLISHED.items():
        names = [*HEAD, *after.split()]
        assert _layout(variant) == [(f, TYPES.get(f, ("float32", 16))) for f in names], variant
        comment = "".join(
            line for line in M.msg_text("raven_2", f"raven_state_{variant}.msg").splitlines()
            if line.startswith("#")
        )  # fmt: skip
        assert all(c in comment for c in cites), (variant, comment)
    # the importer tells the variants apart by size: no two may share a layout or a size
    layouts = [tuple(t for _f, t in _layout(v)) for v in M.RAVEN_VARIANTS]
    assert len(set(layouts)) == len(layouts)
    one = _motion(1)
    sizes = [
        len(_serialise(2, v, one["jpos"], one["pos"], one["ori"])[0]) for v in M.RAVEN_VARIANTS
    ]
    assert len(set(sizes)) == len(sizes), dict(zip(M.RAVEN_VARIANTS, sizes, strict=True))


# ---------------------------------------------------------------- bags of each variant


def _motion(n: int) -> dict[str, np.ndarray]:
    """The Raven fields the importer reads, for n cycles, and the joints they stand for."""
    t = np.arange(n) * 1e-3
    jpos, pos, ori = np.zeros((n, 16)), np.zeros((n, 6)), np.zeros((n, 18))
    truth = {}
    for a, name in enumerate(("raven2_left", "raven2_right")):
        q = known_q(robots.load(name), t + a)
        g1 = np.full(n, 0.2 + 0.1 * a)
        g2 = g1 + 2 * q[:, 5]  # grasper yaw = (g2 - g1) / 2, opening g1 + g2
        jpos[:, 8 * a + np.array([0, 1, 2, 4, 5])] = np.degrees(q[:, :5])  # insertion too
        jpos[:, 8 * a + 3] = 99.0  # joint type 3 is unused
        jpos[:, 8 * a + 6], jpos[:, 8 * a + 7] = np.degrees(g1), np.degrees(g2)
        pos[:, 3 * a : 3 * a + 3] = [-30_000 + 7 * a, 12_345, -110_000]  # micrometres
        c, s = np.cos(0.3 + a), np.sin(0.3 + a)
        ori[:, 9 * a : 9 * a + 9] = [c, -s, 0, s, c, 0, 0, 0, 1]
        truth[a] = (q, g1 + g2)
    return {"jpos": jpos, "pos": pos, "ori": ori, "truth": truth}


def _filler(field: str, k: int, base: str, size: int):
    """Values of their own for a field the importer does not read (k: its index)."""
    if base == "char":
        text = f"raven {field} {k}".encode()
        return np.frombuffer(text.ljust(size, b"\0"), dtype=np.uint8).copy()
    if size:
        return (np.arange(size) + 100 * k).astype(base)
    return k


def _serialise(ros: int, variant: str, jpos, pos, ori) -> tuple[bytes, ...]:
    """One message per row, serialised as ROS 1 or as CDR with the variant's definition."""
    store = M.typestore(ros, variant)
    T = store.types
    out = []
    for i in range(len(jpos)):
        stamp = T["builtin_interfaces/msg/Time"](sec=T0 // NS, nanosec=(T0 % NS) + i * 1_000_000)
        header = {"seq": i} if ros == 1 else {}
        kw = {
            "hdr": T["std_msgs/msg/Header"](stamp=stamp, frame_id="raven_base", **header),
            "dt": T["builtin_interfaces/msg/Duration"](sec=0, nanosec=1_000_000),
        }
        for k, (field, (base, size)) in enumerate(_layout(variant)):
            kw.setdefault(field, _filler(field, k, base, size))
        kw.update(
            runlevel=3,
            sublevel=i // 6,  # one runlevel change, kept as an event
            jpos=jpos[i].astype(np.float32),
            jpos_d=(jpos[i] + 1.0).astype(np.float32),
            pos=pos[i].astype(np.int32),
            ori=ori[i].astype(np.float32),
        )
        msg = T[M.RAVEN_TYPE](**kw)
        ser = store.serialize_ros1 if ros == 1 else store.serialize_cdr
        out.append(bytes(ser(msg, M.RAVEN_TYPE)))
    return tuple(out)


def _raven_bag(tmp_path: Path, variant: str, ros: int) -> tuple[Path, dict]:
    m = _motion(N)
    raws = _serialise(ros, variant, m["jpos"], m["pos"], m["ori"])
    store = M.typestore(ros, variant)
    if ros == 1:
        path = tmp_path / f"{variant}.bag"
        writer = Writer1(path)
    else:
        path = tmp_path / variant
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.SQLITE3)
    writer.open()
    conn = writer.add_connection(TOPIC, M.RAVEN_TYPE, typestore=store)
    for i, raw in enumerate(raws):
        writer.write(conn, T0 + i * 1_000_000, raw)
    writer.close()
    if ros == 2:
        _strip_definitions(path)
    return path, m


def _strip_definitions(path: Path) -> None:
    """Make a ROS 2 sqlite3 bag look like one recorded without message definitions."""
    db = sqlite3.connect(next(path.glob("*.db3")))
    db.execute("DELETE FROM message_definitions")
    db.execute("UPDATE topics SET type_description_hash = ''")
    db.commit()
    db.close()
    meta = path / "metadata.yaml"
    text = re.sub(
        r"type_description_hash: RIHS01_\w+", "type_description_hash: ''", meta.read_text()
    )
    meta.write_text(text)


def _check_joints(rec, m: dict, arms: dict[str, int]) -> None:
    """The importer's joints, setpoints and poses of each twin arm from Raven arm arms[arm]."""
    traj = rec.trajectory
    np.testing.assert_allclose(traj.t, np.arange(N) * 1e-3, atol=1e-9)
    for arm, a in arms.items():
        q, jaw = m["truth"][a]
        assert traj.arms[arm].robot == ("raven2_left", "raven2_right")[a]
        assert rec.arms[arm].source == ("gold", "green")[a]
        np.testing.assert_allclose(traj.arms[arm].q, q, atol=2e-6)  # float32 degrees
        np.testing.assert_allclose(traj.arms[arm].jaw, jaw, atol=2e-6)
        qd = rec.arms[arm].setpoint_q  # jpos_d = jpos + 1 degree
        np.testing.assert_allclose(qd[:, :5], q[:, :5] + np.radians(1.0), atol=2e-6)
        T = rec.arms[arm].measured_pose
        np.testing.assert_allclose(T[:, :3, 3], m["pos"][:, 3 * a : 3 * a + 3] * 1e-6, atol=1e-12)
        R = m["ori"][:, 9 * a : 9 * a + 9].reshape(N, 3, 3)
        np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-7)
    assert [e[3] for e in rec.events] == ["runlevel 3 sublevel 0", "runlevel 3 sublevel 1"]


def _check_every_field(path: Path, variant: str) -> None:
    """The decoded messages have exactly the variant's fields, each with the value written."""
    layout = _layout(variant)
    bag = Bag(path)
    try:
        msgs = bag.messages(TOPIC, (M.RAVEN_TYPE,))
    finally:
        bag.close()
    assert len(msgs) == N
    _stamp, msg = msgs[-1]
    names = [f.name for f in dataclasses.fields(msg) if not f.name.startswith("__")]
    assert names == [f for f, _t in layout]
    for k, (field, (base, size)) in enumerate(layout):
        if field not in ("hdr", "dt", "runlevel", "sublevel", "jpos", "jpos_d", "pos", "ori"):
            got = getattr(msg, field)
            np.testing.assert_array_equal(np.asarray(got), _filler(field, k, base, size), field)
    assert msg.hdr.frame_id == "raven_base" and msg.dt.nanosec == 1_000_000


@pytest.mark.parametrize("variant", PUBLISHED)
def test_a_ros1_bag_of_each_variant_reads_back_to_the_joints(tmp_path, variant):
    path, m = _raven_bag(tmp_path, variant, ros=1)
    rec = read_bag(path)
    _check_joints(rec, m, {"left": 0, "right": 1})
    _check_every_field(path, variant)


@pytest.mark.parametrize("variant", PUBLISHED)
def test_a_bag_without_definitions_is_read_with_the_variant_that_fits(tmp_path, variant):
    path, m = _raven_bag(tmp_path, variant, ros=2)
    rec = read_bag(path)
    _check_joints(rec, m, {"left": 0, "right": 1})
    _check_every_field(path, variant)  # not a shorter variant that is a prefix of it


def test_import_rosbag_maps_the_raven_arms_as_asked(tmp_path, capsys):
    """`twin import-rosbag --arms gold=right,green=left` on the oldest published layout."""
    path, m = _raven_bag(tmp_path, "uw_initial", ros=1)
    out = tmp_path / "log.mcap"
    argv = ["import-rosbag", str(path), "--out", str(out), "--arms", "gold=right,green=left"]
    assert twin_main(argv) == 0, capsys.readouterr().err
    traj = read_log(out).trajectory
    assert traj.robots() == {"right": "raven2_left", "left": "raven2_right"}
    for arm, a in {"right": 0, "left": 1}.items():
        q, jaw = m["truth"][a]
        np.testing.assert_allclose(traj.arms[arm].q, q, atol=2e-6)
        np.testing.assert_allclose(traj.arms[arm].jaw, jaw, atol=2e-6)
