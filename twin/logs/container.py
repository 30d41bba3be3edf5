"""MCAP container reading on the mcap library's `StreamReader`, hardened against bad files.

`Container(path).messages()` yields (channel id, payload) of every message in file order and
collects schemas, channels and metadata on the way. Every length is checked before anything
of that size is allocated: the file is read once into memory and parsed from there, so a
length field can never make a read larger than the file (`record_size_limit` is the file
size), and a chunk is decompressed only when its declared size agrees with the compressed
frame's own header and stays under `MAX_CHUNK` (a bit flip cannot ask for gigabytes).

Truncation policy: a file without the closing MCAP magic (e.g. the `.partial` of a crashed
writer) is read up to its last complete chunk/record and marked `truncated`; a complete file
that fails to parse (bad record, CRC mismatch) raises `LogError`.
"""

from __future__ import annotations

import io
import os
import struct
import warnings
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from twin.logs import cdr
from twin.logs import schemas as S
from twin.logs.topics import LogError, LogWarning, schema_for_topic, where

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 256 * 2**20  # largest uncompressed chunk accepted (the writer makes 256 KiB)
# What a damaged record can raise inside the mcap library (short reads, bad UTF-8, ...).
_PARSE_ERRORS = (
    McapError,
    CRCValidationError,
    zstandard.ZstdError,
    RuntimeError,  # lz4.frame's decompression errors
    struct.error,
    ValueError,
    EOFError,
    IndexError,
)


class _Bad(Exception):
    """A record that does not parse; truncation or corruption depending on the footer."""


class _Index:
    """A Message Index record's body, unparsed (parsed in bulk with its chunk)."""

    __slots__ = ("body",)

    def __init__(self, body: bytes) -> None:
        self.body = body


class _Reader(StreamReader):
    """The library's StreamReader, handing Message Index records over unparsed (parsing
    their entries one by one cost ~2 µs per message; `_chunk` reads them with numpy)."""

    def _read_record(self, opcode: int, length: int):  # noqa: ANN202 (the library's signature)
        if opcode == Opcode.MESSAGE_INDEX:
            return _Index(self._stream.read(length))
        return super()._read_record(opcode, length)


_RECORD = struct.Struct("<BQ")  # opcode, length
_CHANNEL_ID = struct.Struct("<H")
_PAD = bytes(8)  # spare bytes after a chunk's data, for `cdr.gather`'s 8-byte reads
_PAD_ARRAY = np.zeros(8, np.uint8)  # the buffer of a counted (not decompressed) chunk


class Piece(NamedTuple):
    """Messages of one chunk (or one message outside chunks): the chunk's bytes as uint8
    (with 8 spare bytes), and per message its channel id, payload start and length."""

    buf: np.ndarray
    cids: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray


class Payloads:
    """The messages of one channel, in file order, as slices of their chunks."""

    def __init__(self) -> None:
        self.pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # buf, starts, lens
        self.n = 0

    def add(self, buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> None:
        self.pieces.append((buf, starts, lengths))
        self.n += len(starts)

    def __len__(self) -> int:
        return self.n

    def first(self) -> bytes:
        buf, s, n = self.pieces[0]
        return buf[s[0] : s[0] + n[0]].tobytes()

    def tolist(self) -> list[bytes]:
        out: list[bytes] = []
        for buf, starts, lengths in self.pieces:
            b = buf.data.cast("B")  # slices of a memoryview, then bytes: one copy each
            out += [
                b[s : s + n].tobytes()
                for s, n in zip(starts.tolist(), lengths.tolist(), strict=True)
            ]
        return out

    def rows(self, size: int) -> np.ndarray | None:
        """Every payload as one row of an [n, size] uint8 array; None unless all are `size`
        bytes long."""
        if any((n != size).any() for _, _, n in self.pieces):
            return None
        parts = [cdr.gather(buf, s, size) for buf, s, _ in self.pieces]
        return np.concatenate(parts) if parts else np.zeros((0, size), np.uint8)


class Container:
    """One MCAP file's messages with their schemas, channels and metadata (see module doc)."""

    def __init__(self, path: Path, skip_topics: tuple[str, ...] = ()) -> None:
        self.path = path
        self.skip_topics = set(skip_topics)  # chunks of these topics alone: counted only
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.truncated = False
        self.problem = ""

    def messages(self) -> Iterator[tuple[int, bytes]]:
        """(channel id, payload) of every message in file order."""
        for p in self.pieces():
            b = p.buf.data.cast("B")
            for c, s, n in zip(p.cids.tolist(), p.starts.tolist(), p.lengths.tolist(), strict=True):
                yield c, b[s : s + n].tobytes()

    def by_channel(self) -> dict[int, Payloads]:
        """The messages per channel id (file order within each)."""
        out: dict[int, Payloads] = {}
        for p in self.pieces():
            if len(p.cids) and (p.cids == p.cids[0]).all():
                groups = [(int(p.cids[0]), slice(None))]
            else:
                groups = [(int(c), p.cids == c) for c in np.unique(p.cids).tolist()]
            for c, sel in groups:
                pay = out.get(c)
                if pay is None:
                    if c not in self.channels:
                        raise LogError(f"{self.path}: message on unknown channel id {c}")
                    pay = out[c] = Payloads()
                pay.add(p.buf, p.starts[sel], p.lengths[sel])
        return out

    def pieces(self) -> list[Piece]:
        data = self._load()
        complete = len(data) >= 16 and data[-8:] == MAGIC
        reader = _Reader(
            io.BytesIO(data), emit_chunks=True, validate_crcs=True, record_size_limit=len(data)
        )
        out: list[Piece] = []
        pending: list = []  # [chunk, indexes] waiting for its Message Index records
        try:
            self._records(reader, out, pending)
        except (_Bad, *_PARSE_ERRORS) as exc:
            problem = str(exc) or type(exc).__name__
            if complete:
                raise LogError(f"{self.path}: corrupt MCAP file ({problem})") from None
            if pending:  # a complete chunk whose indexes were cut off: walked
                try:
                    out.append(self._chunk(pending[0], []))
                except (_Bad, *_PARSE_ERRORS):
                    pass
            self.truncated, self.problem = True, problem
            return out
        if not complete:
            self.truncated, self.problem = True, "no MCAP footer"
        return out

    def _load(self) -> bytes:
        try:
            data = self.path.read_bytes()
        except IsADirectoryError as exc:
            raise LogError(f"{self.path}: not an MCAP file (a directory)") from exc
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read ({exc.strerror or exc})") from exc
        if data[:8] != MAGIC:
            raise LogError(f"{self.path}: not an MCAP file (no MCAP magic at the start)")
        return data

    def _records(self, reader: StreamReader, out: list[Piece], pending: list) -> None:
        for rec in reader.records:
            if isinstance(rec, _Index):
                if pending:
                    pending[1].append(rec.body)
                continue
            if pending:  # the chunk's indexes are all read
                out.append(self._counted(*pending) or self._chunk(*pending))
                pending.clear()
            if isinstance(rec, Chunk):
                pending += [rec, []]
            elif isinstance(rec, Message):
                buf = np.frombuffer(rec.data + _PAD, np.uint8)
                one = np.zeros(1, np.int64)
                out.append(Piece(buf, one + rec.channel_id, one, one + len(rec.data)))
            elif isinstance(rec, DataEnd | Footer):
                return  # the summary only repeats what the data section held
            else:
                self._other(rec)
        if pending:
            out.append(self._counted(*pending) or self._chunk(*pending))
            pending.clear()

    def _counted(self, chunk: Chunk, indexes: list[bytes]) -> Piece | None:
        """A chunk holding only skipped topics' messages (by its Message Index records, of
        channels already known), counted from its indexes without decompressing it."""
        if not self.skip_topics or not indexes:
            return None
        cids = []
        for body in indexes:
            if len(body) < 6:
                return None
            cid, size = struct.unpack_from("<HI", body)
            ch = self.channels.get(cid)
            if ch is None or ch.topic not in self.skip_topics or size != len(body) - 6 or size % 16:
                return None
            cids.append(np.full(size // 16, cid, np.int64))
        c = np.concatenate(cids)
        zero = np.zeros(len(c), np.int64)
        return Piece(_PAD_ARRAY, c, zero, zero)

    def _other(self, rec: object) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)

    def _chunk(self, chunk: Chunk, indexes: list[bytes]) -> Piece:
        """A chunk's messages: found through its Message Index records when they account for
        every message (checked against the records themselves, `_indexed`), else by walking
        the records one by one; schemas and channels parsed by the library."""
        _check_chunk_size(chunk)
        data = _decompress(chunk)
        if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
            raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
        buf = np.frombuffer(data + _PAD, np.uint8)
        found = _indexed(data, buf, indexes, self._walk)
        if found is None:
            found = self._walk(data, 0, len(data), True)
        return Piece(buf, *found)

    def _walk(self, data: bytes, pos: int, n: int, messages: bool) -> tuple | None:
        """Records in data[pos:n] one by one (each checked to end inside the chunk); their
        messages as (cids, starts, lengths), or None when `messages` is False and one is
        found (an index that left it out)."""
        cids, starts, lengths = [], [], []
        while pos < n:
            opcode, length = _RECORD.unpack_from(data, pos)
            body, end = pos + 9, pos + 9 + length
            if end > n:
                raise _Bad(f"record (opcode {opcode}) runs past the end of its chunk")
            if opcode == Opcode.MESSAGE:
                if not messages:
                    return None
                if length < 22:
                    raise _Bad(f"message record of {length} bytes (at least 22)")
                cids.append(_CHANNEL_ID.unpack_from(data, body)[0])
                starts.append(body + 22)
                lengths.append(length - 22)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                stream = ReadDataStream(io.BytesIO(data[body:end]))
                self._other((Schema if opcode == Opcode.SCHEMA else Channel).read(stream))
            pos = end
        return (np.array(cids, np.int64), np.array(starts, np.int64), np.array(lengths, np.int64))


_HEAD = np.arange(11)  # opcode (1), record length (8), channel id (2)


def _indexed(data: bytes, buf: np.ndarray, indexes: list[bytes], walk) -> tuple | None:
    """(cids, starts, lengths) of a chunk's messages from its Message Index records, in
    file order; None when the indexes do not account for exactly the chunk's records: an
    entry not at a message record of its channel, records overlapping, or a message
    record between the indexed ones (the gaps are walked: schemas and channels)."""
    n = len(data)
    offs, cids = [], []
    for body in indexes:
        if len(body) < 6:
            return None
        cid, size = struct.unpack_from("<HI", body)
        if size != len(body) - 6 or size % 16:
            return None
        e = np.frombuffer(body, "<u8", offset=6).reshape(-1, 2)
        offs.append(e[:, 1])
        cids.append(np.full(len(e), cid, np.int64))
    if not offs:
        return None
    off = np.concatenate(offs)
    if not len(off) or int(off.max()) > n - 31:
        return None
    off = off.astype(np.int64)
    order = np.argsort(off, kind="stable")
    off, cid = off[order], np.concatenate(cids)[order]
    head = buf[off[:, None] + _HEAD]
    length = head[:, 1:9].copy().view("<u8")[:, 0].astype(np.int64)
    ch = head[:, 9:11].copy().view("<u2")[:, 0]
    end = off + 9 + length
    ok = (head[:, 0] == Opcode.MESSAGE) & (ch == cid) & (length >= 22) & (length <= n)
    if not ok.all() or int(end[-1]) > n or (end[:-1] > off[1:]).any():
        return None
    gaps = np.flatnonzero(end[:-1] != off[1:])
    for a, b in (
        [(0, int(off[0]))]
        + [(int(end[i]), int(off[i + 1])) for i in gaps.tolist()]
        + [(int(end[-1]), n)]
    ):
        try:
            if a < b and walk(data, a, b, False) is None:
                return None
        except (_Bad, *_PARSE_ERRORS):  # the records contradict the index: walk them all
            return None
    return cid, off + 31, length - 22


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        return zstandard.decompress(chunk.data, chunk.uncompressed_size)
    if chunk.compression == "lz4":
        return lz4.frame.decompress(chunk.data)
    return chunk.data


def _check_chunk_size(chunk: Chunk) -> None:
    """Refuse a chunk whose declared size is implausible before decompressing it."""
    n = chunk.uncompressed_size
    if n > MAX_CHUNK:
        raise _Bad(f"chunk declares {n} bytes uncompressed (limit {MAX_CHUNK})")
    if chunk.compression == "zstd":
        try:
            framed = zstandard.frame_content_size(chunk.data)
        except zstandard.ZstdError as exc:
            raise _Bad(f"zstd chunk has no valid frame header ({exc})") from None
        if framed not in (-1, n):  # -1: the frame does not say; n bounds the output then
            raise _Bad(f"zstd chunk holds {framed} bytes, declares {n}")
    elif chunk.compression == "lz4":
        try:
            framed = lz4.frame.get_frame_info(chunk.data).get("content_size", 0)
        except RuntimeError as exc:
            raise _Bad(f"lz4 chunk has no valid frame header ({exc})") from None
        if framed not in (0, n):
            raise _Bad(f"lz4 chunk holds {framed} bytes, declares {n}")
    elif chunk.compression == "":
        if len(chunk.data) != n:
            raise _Bad(f"chunk holds {len(chunk.data)} bytes, declares {n}")
    else:
        raise _Bad(f"unknown chunk compression {chunk.compression!r}")


def check_schema(path: Path, topic: str, channel: Channel, schemas: dict[int, Schema]) -> str:
    """Refuse a known topic with the wrong schema/encoding or an unknown schema version;
    returns the schema name (a high-rate topic may carry the JSON or the ROS 2 form)."""
    schema = schemas.get(channel.schema_id)
    name = schema.name if schema else ""
    expected = schema_for_topic(topic)
    binary = name in S.JSON_NAME
    if name in S.VERSIONS or binary:
        v = S.ros2msg_version(name, schema.data) if binary else S.schema_version(name, schema.data)
        known = S.VERSIONS[S.JSON_NAME.get(name, name)]
        if v != known:
            what = f"version {v} is not supported" if v else "declares no version"
            raise LogError(
                f"{where(path, topic, 0)}: schema {name} {what} (this reader knows version {known})"
            )
    if expected is None:
        return name
    want = (S.ENCODING, S.MESSAGE_ENCODING) if name == expected else (S.ROS2MSG, S.CDR)
    if name != expected and not (binary and S.JSON_NAME[name] == expected):
        raise LogError(f"{where(path, topic, 0)}: schema {name or '(none)'!r}, expected {expected}")
    if (schema.encoding, channel.message_encoding) != want:
        raise LogError(
            f"{where(path, topic, 0)}: message encoding {channel.message_encoding!r} with "
            f"schema encoding {schema.encoding!r}, expected {want[1]!r} ({want[0]})"
        )
    return name


def iter_payloads(
    path: str | os.PathLike[str], topics: tuple[str, ...] | list[str] | set[str], warn: bool = True
) -> Iterator[tuple[str, bytes]]:
    """(topic, payload bytes) of the messages on `topics`, in file order, undecoded: for
    copying a log's messages verbatim into another (`LogWriter.raw`, `twin replay --out`).

    The container checks of `read_log` run (MCAP magic, records, chunk CRCs, each channel's
    schema and version); a truncated file ends early, with a LogWarning unless `warn` is
    False. The payloads themselves are not checked: read the log with `read_log` first.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    wanted = set(topics)
    sc = Container(path)
    names: dict[int, str | None] = {}  # channel id -> topic, None when not wanted
    for cid, data in sc.messages():
        if cid in names:
            topic = names[cid]
        else:
            ch = sc.channels.get(cid)
            if ch is None:
                raise LogError(f"{path}: message on unknown channel id {cid}")
            check_schema(path, ch.topic, ch, sc.schemas)
            topic = names[cid] = ch.topic if ch.topic in wanted else None
        if topic is not None:
            yield topic, data
    if sc.truncated and warn:
        warnings.warn(
            LogWarning(f"{path}: truncated ({sc.problem}); its messages end early"), stacklevel=2
        )
