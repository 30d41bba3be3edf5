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

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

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


class _Reader(StreamReader):
    """The library's StreamReader, skipping Message Index records unparsed (this reader
    does not use them; parsing their entries one by one cost ~2 µs per message)."""

    def _read_record(self, opcode: int, length: int):  # noqa: ANN202 (the library's signature)
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


_RECORD = struct.Struct("<BQ")  # opcode, length
_CHANNEL_ID = struct.Struct("<H")


class Container:
    """One MCAP file's messages with their schemas, channels and metadata (see module doc)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.truncated = False
        self.problem = ""

    def messages(self) -> Iterator[tuple[int, bytes]]:
        data = self._load()
        complete = len(data) >= 16 and data[-8:] == MAGIC
        reader = _Reader(
            io.BytesIO(data), emit_chunks=True, validate_crcs=True, record_size_limit=len(data)
        )
        try:
            yield from self._records(reader)
        except (_Bad, *_PARSE_ERRORS) as exc:
            problem = str(exc) or type(exc).__name__
            if complete:
                raise LogError(f"{self.path}: corrupt MCAP file ({problem})") from None
            self.truncated, self.problem = True, problem
            return
        if not complete:
            self.truncated, self.problem = True, "no MCAP footer"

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

    def _records(self, reader: StreamReader) -> Iterator[tuple[int, bytes]]:
        for rec in reader.records:
            if isinstance(rec, Chunk):
                yield from self._chunk(rec)
            elif isinstance(rec, Message):
                yield rec.channel_id, rec.data
            elif isinstance(rec, DataEnd | Footer):
                return  # the summary only repeats what the data section held
            else:
                self._other(rec)

    def _other(self, rec: object) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)

    def _chunk(self, chunk: Chunk) -> Iterator[tuple[int, bytes]]:
        """A chunk's messages, parsed here (struct.unpack_from on the decompressed bytes, every
        record checked to end inside the chunk), its schemas and channels by the library."""
        _check_chunk_size(chunk)
        data = _decompress(chunk)
        if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
            raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
        out = []  # all or nothing: a whole chunk
        pos, n = 0, len(data)
        while pos < n:
            opcode, length = _RECORD.unpack_from(data, pos)
            body, end = pos + 9, pos + 9 + length
            if end > n:
                raise _Bad(f"record (opcode {opcode}) runs past the end of its chunk")
            if opcode == Opcode.MESSAGE:
                if length < 22:
                    raise _Bad(f"message record of {length} bytes (at least 22)")
                out.append((_CHANNEL_ID.unpack_from(data, body)[0], data[body + 22 : end]))
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                stream = ReadDataStream(io.BytesIO(data[body:end]))
                self._other((Schema if opcode == Opcode.SCHEMA else Channel).read(stream))
            pos = end
        yield from out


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
    """Refuse a known topic with the wrong schema/encoding or an unknown schema version."""
    schema = schemas.get(channel.schema_id)
    name = schema.name if schema else ""
    expected = schema_for_topic(topic)
    if name in S.VERSIONS:
        v = S.schema_version(name, schema.data)
        if v != S.VERSIONS[name]:
            what = f"version {v} is not supported" if v else "declares no version ($id)"
            raise LogError(
                f"{where(path, topic, 0)}: schema {name} {what} "
                f"(this reader knows version {S.VERSIONS[name]})"
            )
    if expected is None:
        return name
    if name != expected:
        raise LogError(f"{where(path, topic, 0)}: schema {name or '(none)'!r}, expected {expected}")
    if channel.message_encoding != S.MESSAGE_ENCODING:
        raise LogError(
            f"{where(path, topic, 0)}: message encoding "
            f"{channel.message_encoding!r}, expected 'json'"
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
