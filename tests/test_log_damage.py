"""Damaged logs give one clean error (exit 2) or the truncation warning, never a crash or a
huge allocation; `twin info` counts alarm starts; injected faults carry target and arm."""

from __future__ import annotations

import struct
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

import robots
from scenarios.faults import inject
from scenarios.schema import parse_scenario
from twin import cli
from twin.logs import FAULTS, LogError, LogWarning, LogWriter, read_log, write_trajectory
from twin.logs.container import MAGIC
from twin.types import ArmJoints, Trajectory


def sample(n: int = 400) -> Trajectory:
    rng = np.random.default_rng(3)
    arms = {}
    for arm, name in (("left", "raven2_left"), ("right", "raven2_right")):
        r = robots.load(name)
        arms[arm] = ArmJoints(
            name, r.lower + (r.upper - r.lower) * rng.random((n, 6)), rng.random(n)
        )
    g = np.array(["G1"] * (n // 2) + ["G11"] * (n - n // 2))
    return Trajectory(np.arange(n) * 1e-2, arms, gesture=g, meta={"rate_hz": 100})


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A log of many small chunks (so truncation has complete chunks to keep)."""
    path = tmp_path_factory.mktemp("d") / "c.mcap"
    traj = sample()
    with LogWriter(path, {}, chunk_size=4096) as w:
        for i, t in enumerate(traj.t.tolist()):
            q = {a: j.q[i] for a, j in traj.arms.items()}
            w.joint_states(t, q, {a: float(j.jaw[i]) for a, j in traj.arms.items()}, traj.robots())
    return path.read_bytes()


def first_chunk(data: bytes) -> int:
    """Offset of the first Chunk record (opcode 0x06) after the header and metadata."""
    off = 8
    while data[off] != 0x06:
        off += 9 + struct.unpack_from("<Q", data, off + 1)[0]
    return off


def info_exit(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    rc = cli.main(["info", str(path)])
    return rc, capsys.readouterr().err


def test_bit_flip_in_a_chunk_is_a_clean_error(tmp_path, chunked, capsys):
    b = bytearray(chunked)
    b[first_chunk(chunked) + 200] ^= 0x10
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(b))
    with pytest.raises(LogError, match="corrupt MCAP file"):
        read_log(p)
    rc, err = info_exit(p, capsys)
    assert rc == 2 and str(p) in err and "Traceback" not in err and err.count("\n") == 1


@pytest.mark.parametrize("field_offset", [1, 9 + 16, 9 + 28])  # record length, size, data length
def test_huge_length_fields_allocate_nothing_large(tmp_path, chunked, capsys, field_offset):
    b = bytearray(chunked)
    off = first_chunk(chunked) + field_offset
    b[off : off + 8] = (2**63 - 1).to_bytes(8, "little")
    p = tmp_path / "huge.mcap"
    p.write_bytes(bytes(b))
    tracemalloc.start()
    try:
        with pytest.raises(LogError):
            read_log(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 20 * len(chunked)  # the file and one chunk, never the declared size
    assert info_exit(p, capsys)[0] == 2


def test_zeroed_and_duplicated_ranges_are_clean_errors(tmp_path, chunked, capsys):
    c = first_chunk(chunked)
    zeroed = chunked[: c + 100] + bytes(64) + chunked[c + 164 :]
    duplicated = chunked[: c + 500] + chunked[c : c + 700] + chunked[c + 500 :]
    for name, data in (("zeroed", zeroed), ("duplicated", duplicated)):
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(data)
        with pytest.raises(LogError) as exc:
            read_log(p)
        assert str(p) in str(exc.value)
        assert info_exit(p, capsys)[0] == 2


def test_truncated_log_reads_its_complete_chunks_with_a_warning(tmp_path, chunked, capsys):
    p = tmp_path / "cut.mcap"
    p.write_bytes(chunked[: len(chunked) // 2])
    with pytest.warns(LogWarning, match="truncated"):
        log = read_log(p)
    assert log.truncated and 0 < len(log.t) < 400
    full = tmp_path / "full.mcap"
    full.write_bytes(chunked)
    with warnings.catch_warnings():
        warnings.simplefilter("error", LogWarning)
        ref = read_log(full)
    n = len(log.t)
    np.testing.assert_array_equal(log.trajectory.arms["left"].q, ref.trajectory.arms["left"].q[:n])
    rc, err = info_exit(p, capsys)
    assert rc == 0 and "truncated" in err


def test_not_mcap_and_cut_magic(tmp_path, capsys):
    p = tmp_path / "x.mcap"
    for data in (b"", b"hello world", MAGIC[:5], MAGIC):
        p.write_bytes(data)
        with pytest.raises(LogError), warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)  # MAGIC alone: truncated, no frames
            read_log(p)
        assert info_exit(p, capsys)[0] == 2


def test_info_counts_alarm_starts_not_end_events(tmp_path, capsys):
    traj = sample(50)
    p = tmp_path / "r.mcap"
    with LogWriter(p, {}) as w:
        for i, t in enumerate(traj.t.tolist()):
            q = {a: j.q[i] for a, j in traj.arms.items()}
            w.joint_states(t, q, {a: float(j.jaw[i]) for a, j in traj.arms.items()}, traj.robots())
        for k, (s, e) in enumerate([(0.05, 0.1), (0.2, 0.3)]):
            alarm = {"start": s, "gesture": "G1", "source": "envelope", "reason": f"r{k}"}
            w.alarm(s, {**alarm, "event": "start"})
            w.alarm(e, {**alarm, "end": e, "event": "end"})
    assert cli.main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "alarms: 2 (2 end events)" in out
    assert out.count("reason=r0") == 1


def test_injected_faults_carry_target_and_arm(tmp_path):
    traj = sample(300)
    scn = parse_scenario(
        {
            "id": "s",
            "faults": [
                {
                    "target": "joint:shoulder",
                    "arm": "left",
                    "window": {"start": 0.3, "end": 0.5},
                    "value": {"offset": 0.05},
                }
            ],
        },
        "test.yaml",
    )
    faulty = inject(traj, scn, np.random.default_rng(0))
    log = read_log(write_trajectory(tmp_path / "f.mcap", faulty))
    assert log.topics[FAULTS] == 2
    on, off = log.faults
    assert on["active"] and not off["active"]
    for f in (on, off):
        assert f["target"] == faulty.meta["scenario"]["faults"][0]["target"] != ""
        assert "shoulder" in f["target"] and f["arm"] == "left"
    assert on["value"] is not None
