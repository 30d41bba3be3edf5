"""Length fields of ROS bags checked before rosbags reads them.

rosbags trusts the length fields of a bag: one damaged length made it allocate 3.6 GB for a
40 kB ROS 1 bag, up to 4.5 GB for a 28 kB ROS 2 bag (found by benchmarks/fuzz.py). The checks
here read no more than the file and raise `ValueError` naming the first field that does not
fit, which `twin.ros.bag_io.Bag` reports as a damaged bag:

- ROS 1 (`check_ros1_lengths`): every record's header length, header fields and data length
  (inside uncompressed chunks too) within its container; the index position and every chunk
  position on a record.
- ROS 2 MCAP (`check_mcap`): the footer; every top-level record's length within the file
  (rosbags reads each with one allocation of that length); the summary offset on a record;
  every chunk's compressed size within its record; every chunk index pointing at a chunk
  with the same sizes (rosbags reads a chunk at the offset and size its index says); then
  the data section through the project's own hardened MCAP reader (twin/logs/container.py:
  a chunk's declared size must agree with its compressed frame's, CRCs).
- ROS 2 sqlite3 (`check_sqlite`): SQLite's own `PRAGMA integrity_check` (pages, cells and
  overflow chains against the declared payload sizes), and each message's stored size
  within the file.
"""

from __future__ import annotations

import io
import mmap
import sqlite3
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import ChunkIndex

from twin.logs.container import MAGIC as MCAP_MAGIC
from twin.logs.container import Container
from twin.logs.topics import LogError

MAGIC = b"#ROSBAG V2.0\n"
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_FOOTER = struct.Struct("<BQQQI")  # opcode 0x02, length 20, summary start, offsets start, crc
_CHUNK, _CHUNK_INDEX, _FOOTER_OP = 0x06, 0x08, 0x02  # MCAP opcodes
_OP_BAG, _OP_CHUNK, _OP_CHUNK_INFO = b"\x03", b"\x05", b"\x06"  # ROS 1 record ops
_POSITIONS = {_OP_BAG: (b"index_pos", None), _OP_CHUNK_INFO: (b"chunk_pos", _OP_CHUNK)}


# ---------------------------------------------------------------- ROS 1


def _fields(header: bytes, where: str) -> dict[bytes, bytes]:
    out, i = {}, 0
    while i < len(header):
        if i + 4 > len(header):
            raise ValueError(f"{where}: header field length cut short")
        (n,) = _U32.unpack_from(header, i)
        if n > len(header) - i - 4:
            raise ValueError(f"{where}: header field of {n} B runs past its header")
        name, _, value = header[i + 4 : i + 4 + n].partition(b"=")
        out[name] = value
        i += 4 + n
    return out


def _records(buf: memoryview, start: int, end: int, where: str, inner: bool) -> dict:
    """{offset: header fields} of the records start..end, every length checked."""
    out, pos = {}, start
    while pos < end:
        if end - pos < 8:
            if not inner:
                return out  # a bag cut short: rosbags reports it
            raise ValueError(f"{where} at {pos}: record cut short")
        (hlen,) = _U32.unpack_from(buf, pos)
        if hlen > end - pos - 8:
            raise ValueError(f"{where} at {pos}: header length {hlen} B runs past the end")
        header = bytes(buf[pos + 4 : pos + 4 + hlen])
        fields = out[pos] = _fields(header, f"{where} at {pos}")
        (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
        data = pos + 8 + hlen
        if dlen > end - data:
            raise ValueError(f"{where} at {pos}: data length {dlen} B runs past the end")
        if fields.get(b"op") == _OP_CHUNK and fields.get(b"compression") == b"none":
            _records(buf, data, data + dlen, f"{where}: chunk at {pos}", True)
        pos = data + dlen
    return out


def _check_offsets(records: dict[int, dict[bytes, bytes]], end: int) -> None:
    """The bag header's index position and each chunk info's chunk position must be records
    (rosbags seeks there and trusts the lengths it finds)."""
    for pos, fields in records.items():
        op = fields.get(b"op")
        name, want = _POSITIONS.get(op, (None, None))
        if name is None or len(fields.get(name, b"")) != 8:
            continue  # rosbags refuses a missing or short field itself
        (at,) = _U64.unpack_from(fields[name])
        if op == _OP_BAG and at in (0, end):
            continue  # an unindexed bag (rosbags says so) or one without index records
        if at not in records or (want and records[at].get(b"op") != want):
            raise ValueError(f"record at {pos}: {name.decode()} {at} is not on a record")


@contextmanager
def _mapped(path: Path) -> Iterator[memoryview]:
    """The file's bytes, memory-mapped read-only: a multi-GB bag is paged in, not copied."""
    with open(path, "rb") as f:
        if not f.seek(0, io.SEEK_END):
            yield memoryview(b"")
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            view = memoryview(m)
            try:
                yield view
            finally:
                view.release()


def check_ros1_lengths(path: str | Path) -> None:
    """ValueError when a record or header length of a ROS 1 bag runs past its container, or
    an index or chunk position is not on a record."""
    with _mapped(Path(path)) as data:
        if data[: len(MAGIC)] != MAGIC:
            return  # not ROS 1 v2.0: rosbags says what it is
        records = _records(data, len(MAGIC), len(data), "record", False)
        _check_offsets(records, len(data))


# ---------------------------------------------------------------- ROS 2 MCAP


def _mcap_records(data: memoryview, end: int) -> dict[int, tuple[int, int, int]]:
    """{offset: (opcode, content start, content end)} of the top-level records before `end`."""
    out, pos = {}, len(MCAP_MAGIC)
    while pos < end:
        if end - pos < 9:
            raise ValueError(f"MCAP record at {pos} cut short")
        op, (n,) = data[pos], _U64.unpack_from(data, pos + 1)
        if n > end - pos - 9:
            raise ValueError(f"MCAP record at {pos}: length {n} B runs past the footer")
        out[pos] = (op, pos + 9, pos + 9 + n)
        pos += 9 + n
    return out


def _chunk_sizes(data: memoryview, start: int, end: int, where: str) -> tuple[bytes, int, int]:
    """(compression, compressed size, uncompressed size) of the Chunk record start..end."""
    if end - start < 40:  # start, end, uncompressed size, crc, name length, compressed size
        raise ValueError(f"{where}: chunk record of {end - start} B is too short")
    (usize,) = _U64.unpack_from(data, start + 16)
    (clen,) = _U32.unpack_from(data, start + 28)
    at = start + 32 + clen
    if clen > end - start - 40:
        raise ValueError(f"{where}: chunk compression name of {clen} B runs past its record")
    (csize,) = _U64.unpack_from(data, at)
    if csize > end - at - 8:
        raise ValueError(f"{where}: chunk data of {csize} B runs past its record")
    return bytes(data[start + 32 : at]), csize, usize


def _check_index(data: memoryview, records: dict, start: int, end: int, where: str) -> None:
    """A chunk index must name a chunk record with the sizes that record declares."""
    try:
        idx = ChunkIndex.read(ReadDataStream(io.BytesIO(bytes(data[start:end]))))
    except Exception as exc:  # EndOfFile, struct.error, UnicodeDecodeError
        raise ValueError(f"{where}: unreadable chunk index ({type(exc).__name__})") from None
    op, c0, c1 = records.get(idx.chunk_start_offset, (None, 0, 0))
    if op != _CHUNK or idx.chunk_length != c1 - c0 + 9:
        raise ValueError(f"{where}: chunk index points at no chunk ({idx.chunk_start_offset})")
    compression, csize, usize = _chunk_sizes(data, c0, c1, f"chunk at {idx.chunk_start_offset}")
    if (idx.compression.encode(), idx.compressed_size, idx.uncompressed_size) != (
        compression,
        csize,
        usize,
    ):
        raise ValueError(f"{where}: chunk index sizes differ from its chunk's")


def _check_mcap_layout(data: memoryview) -> None:
    """The footer, every top-level record length, the summary offset and the chunk indexes."""
    footer = len(data) - len(MCAP_MAGIC) - _FOOTER.size
    if footer < len(MCAP_MAGIC) or data[-len(MCAP_MAGIC) :] != MCAP_MAGIC:
        raise ValueError("no MCAP footer (a file cut short)")
    op, n, summary, _, _ = _FOOTER.unpack_from(data, footer)
    if (op, n) != (_FOOTER_OP, 20):
        raise ValueError("invalid MCAP footer")
    records = _mcap_records(data, footer)
    if summary and summary != footer and summary not in records:
        raise ValueError(f"MCAP summary offset {summary} is not on a record")
    for pos, (op, start, end) in records.items():
        if op == _CHUNK:
            _chunk_sizes(data, start, end, f"chunk at {pos}")
        elif op == _CHUNK_INDEX:
            _check_index(data, records, start, end, f"chunk index at {pos}")


def check_mcap(path: str | Path) -> None:
    """ValueError when a length or offset of an MCAP file that rosbags trusts does not fit."""
    path = Path(path)
    with _mapped(path) as data:
        if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:
            return  # not MCAP: rosbags says what it is
        _check_mcap_layout(data)
    try:
        for _ in Container(path).messages():  # chunk sizes against their frames, CRCs
            pass
    except LogError as exc:
        raise ValueError(str(exc).removeprefix(f"{path}: ")) from None


# ---------------------------------------------------------------- ROS 2 sqlite3


def check_sqlite(path: str | Path) -> None:
    """ValueError when SQLite finds the database damaged or a message is larger than the file."""
    path = Path(path)
    size = path.stat().st_size
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as exc:
        raise ValueError(f"not an SQLite database ({exc})") from None
    try:
        problems = [r[0] for r in con.execute("PRAGMA integrity_check(1)")]
        if problems != ["ok"]:
            lines = [x for x in problems[0].splitlines() if not x.startswith("***")]
            raise ValueError(f"SQLite integrity check: {'; '.join(lines) or problems[0]}")
        big = con.execute("SELECT max(length(data)) FROM messages").fetchone()[0] or 0
        if big > size:
            raise ValueError(f"a message of {big} B in a {size} B database")
    except sqlite3.Error as exc:
        raise ValueError(f"damaged SQLite database ({exc})") from None
    finally:
        con.close()


def check_ros2(path: str | Path) -> None:
    """The checks above on a ROS 2 bag: a .mcap or .db3 file, or a bag folder's storage files."""
    path = Path(path)
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    for f in files:
        check = {".mcap": check_mcap, ".db3": check_sqlite}.get(f.suffix)
        if check is None or not f.is_file():
            continue
        try:
            check(f)
        except ValueError as exc:
            raise ValueError(f"{f.name}: {exc}" if f != path else str(exc)) from None
