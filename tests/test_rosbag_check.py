"""Damaged ROS 2 bags (.mcap and .db3 storage) are refused before rosbags reads them.

rosbags trusts the length fields of a bag (an allocation of that length, up to 1.6 GB for a
40 kB bag in benchmarks/fuzz.py): twin/ros/bag_check.py checks them against the file first.
Each damage below is written into a bag made here; the read must end in one BagError line
(exit 2 in the CLI) with a traced peak within the fuzz harness's bound (2x an intact read
+ 1 MiB).
"""

from __future__ import annotations

import importlib.util
import struct
import sys
import tracemalloc
from pathlib import Path

import pytest

from tests.test_rosbag import dvrk_bag
from twin.cli import main as twin_main
from twin.ros.bag import BagError, read_bag
from twin.ros.bag_check import check_ros2

_U64 = struct.Struct("<Q")
_MAGIC = b"\x89MCAP0\r\n"
_BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _peak(path: Path) -> tuple[int, BaseException | None]:
    """Traced peak (bytes) of read_bag(path) and the exception it raised, if any."""
    tracemalloc.start()
    try:
        read_bag(path)
        exc = None
    except Exception as e:  # noqa: BLE001 (the test asserts which)
        exc = e
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, exc


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bags")
    return {k: dvrk_bag(d / f"dvrk_{k}", k, seconds=0.3)[0] for k in ("mcap", "sqlite3")}


def _copy(bag: Path, dst: Path, suffix: str) -> tuple[Path, bytes]:
    """The bag folder copied to dst; its storage file's path and bytes."""
    dst.mkdir()
    for f in bag.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    store = next(dst.glob(f"*{suffix}"))
    return store, store.read_bytes()


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of an MCAP file's top-level records before the footer."""
    out, pos, end = [], len(_MAGIC), len(data) - len(_MAGIC) - 29
    while pos < end:
        n = _U64.unpack_from(data, pos + 1)[0]
        out.append((pos, data[pos], n))
        pos += 9 + n
    return out


def _put(data: bytes, at: int, value: int) -> bytes:
    return data[:at] + _U64.pack(value) + data[at + 8 :]


def _header_length(data: bytes) -> bytes:  # the first record, which rosbags reads at once
    return _put(data, len(_MAGIC) + 1, 1_500_000_000)


def _summary_record_length(data: bytes) -> bytes:  # the first record after DataEnd (0x0f)
    rec = _records(data)
    after = next(i for i, r in enumerate(rec) if r[1] == 0x0F) + 1
    return _put(data, rec[after][0] + 1, 1_500_000_000)


def _index_compressed_size(data: bytes) -> bytes:  # a chunk index's compressed size
    pos, _, n = next(r for r in _records(data) if r[1] == 0x08)
    end = pos + 9 + n
    return _put(data, end - 16, 1_500_000_000)


def _chunk_compressed_size(data: bytes) -> bytes:  # inside a chunk record
    pos, _, _ = next(r for r in _records(data) if r[1] == 0x06)
    clen = struct.unpack_from("<I", data, pos + 9 + 28)[0]
    return _put(data, pos + 9 + 32 + clen, 1_500_000_000)


def _summary_offset(data: bytes) -> bytes:  # footer's summary start into a record's middle
    at = len(data) - len(_MAGIC) - 20
    return _put(data, at, _U64.unpack_from(data, at)[0] + 3)


def _cut(data: bytes) -> bytes:
    return data[: len(data) * 2 // 3]


@pytest.mark.parametrize(
    "damage",
    [
        _header_length,
        _summary_record_length,
        _index_compressed_size,
        _chunk_compressed_size,
        _summary_offset,
        _cut,
    ],
)
def test_damaged_mcap_lengths_are_one_clean_error_in_bounded_memory(bags, tmp_path, damage):
    intact, _ = _peak(bags["mcap"])
    store, data = _copy(bags["mcap"], tmp_path / "bag", ".mcap")
    store.write_bytes(damage(data))
    peak, exc = _peak(tmp_path / "bag")
    assert isinstance(exc, BagError), exc
    assert peak <= 2 * intact + 2**20, (peak, intact)
    assert "dvrk_mcap.mcap" in str(exc) and "\n" not in str(exc)  # the storage file named


def test_the_mcap_file_alone_is_checked_too(bags, tmp_path):
    store, data = _copy(bags["mcap"], tmp_path / "bag", ".mcap")
    store.write_bytes(_index_compressed_size(data))
    with pytest.raises(BagError, match="chunk index"):
        read_bag(store)


def _db3_page(data: bytes, page: int, what: bytes) -> bytes:
    size = struct.unpack(">H", data[16:18])[0]
    return data[: page * size] + what + data[page * size + len(what) :]


def test_damaged_sqlite_bag_is_one_clean_error(bags, tmp_path):
    store, data = _copy(bags["sqlite3"], tmp_path / "bag", ".db3")
    store.write_bytes(_db3_page(data, 3, b"\xff" * 64))  # a b-tree page header destroyed
    peak, exc = _peak(tmp_path / "bag")
    assert isinstance(exc, BagError), exc
    assert "dvrk_sqlite3.db3: SQLite integrity check: " in str(exc) and "\n" not in str(exc)
    assert "rosbag reindex" not in str(exc)  # that hint is for ROS 1 bags


def test_intact_ros2_bags_pass_the_checks(bags):
    for bag in bags.values():
        check_ros2(bag)
        check_ros2(next(p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")))
        assert len(read_bag(bag).trajectory) == 30


def test_cli_exits_2_with_one_line_on_a_damaged_ros2_bag(bags, tmp_path, capsys):
    store, data = _copy(bags["mcap"], tmp_path / "bag", ".mcap")
    store.write_bytes(_header_length(data))
    out = tmp_path / "o.mcap"
    code = twin_main(["import-rosbag", str(tmp_path / "bag"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "truncated or damaged" in err
    assert not out.exists()


def _fuzz_inputs():
    for name in ("fuzz", "fuzz_inputs"):
        if name not in sys.modules:
            spec = importlib.util.spec_from_file_location(name, _BENCH / f"{name}.py")
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod  # its dataclasses look themselves up there
            spec.loader.exec_module(mod)
    return sys.modules["fuzz_inputs"]


def test_memory_cases_found_by_fuzzing_are_clean_errors():
    # cases of `fuzz.py --parser rosbag --cases 10000 --seed 0` that peaked at 1.1 to 4.5 GB
    # (traced) inside rosbags before these checks: duplicated ranges in the .mcap (1989,
    # 3621, 5727, 6675, 9927), a zeroed range in the .db3 (2372, 7.8 MB), and a ROS 1 bag
    # whose bit-flipped index position pointed into a record (823)
    cases = [823, 1989, 2372, 3621, 5727, 6675, 9927]
    res = _fuzz_inputs().fuzz_parser("rosbag", 0, seed=0, timed=False, only=cases)
    assert res["failures"] == []
    assert res["counts"] == {"error": len(cases)}
    assert res["peaks"]["max"]["traced"]["bytes"] < 2**20
