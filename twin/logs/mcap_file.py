"""A small, fast MCAP file writer (the container only; `LogWriter` puts the twin's topics in it).

Why not the mcap library's `Writer`: it builds every message record field by field through
several Python layers (~4-5 µs per message), which was a third of a 1 kHz replay's time.
Here a message is one `struct.pack` of its header plus the payload appended to the chunk in
progress (~1 µs); a full chunk is joined, CRC'd, compressed and written in one go.

The file follows the MCAP spec (https://mcap.dev/spec) as the mcap library writes it:
magic, Header, then chunks (schema, channel and message records inside) each followed by
its Message Index records, Metadata records between chunks, Data End with the data-section
CRC, and a summary section (schemas, channels, statistics, chunk indexes, metadata indexes,
summary offsets) closed by the Footer with the summary CRC and the magic again. Ids count
from 1 in registration order; nothing depends on the clock, so the same calls give the same
bytes. The mcap library's readers (and ours, twin/logs/container.py) read it back; the
tests check both and every CRC and index.
"""

from __future__ import annotations

import os
import queue
import struct
import threading
import zlib
from collections.abc import Mapping
from pathlib import Path

import lz4.frame
import numpy as np
import zstandard

MAGIC = b"\x89MCAP0\r\n"
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_MESSAGE_INDEX, _CHUNK_INDEX, _STATISTICS, _METADATA = 0x07, 0x08, 0x0B, 0x0C
_ATTACHMENT, _ATTACHMENT_INDEX = 0x09, 0x0A
_METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0D, 0x0E, 0x0F
_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MSG_ARRAY = np.dtype(  # the same header as a packed numpy record (31 bytes)
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_COMPRESS = {
    "": None,
    "zstd": zstandard.ZstdCompressor().compress,  # level 3, as zstandard.compress
    "lz4": lz4.frame.compress,
}


def _str(s: str) -> bytes:
    b = s.encode()
    return _U32.pack(len(b)) + b


def _map(d: Mapping[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in d.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


class McapFile:
    """Writes one MCAP file: `schema`, `channel`, `message`, `metadata`, `flush`, `finish`.

    Messages collect in the chunk in progress; a full chunk (about `chunk_size` uncompressed
    bytes) is compressed and written by a writer thread (`threaded`, default): zstd and the
    file write release the GIL, so they run on another core beside the caller. At most
    `QUEUE` full chunks wait for it (a bounded queue: the caller blocks when the thread falls
    behind); the thread writes in order, so the bytes are the same as without it. The file is
    unbuffered: a crash loses at most the chunk in progress and the ones waiting; `flush()`
    returns when everything so far is in the OS; `finish()` writes the rest and closes."""

    QUEUE = 2

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        library: str,
        profile: str = "",
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        threaded: bool = True,
    ) -> None:
        if compression not in _COMPRESS:
            raise ValueError(f"unknown compression {compression!r}")
        self._compression, self._compress = compression, _COMPRESS[compression]
        self._chunk_size = chunk_size
        self._f = open(Path(path), "wb", buffering=0)  # noqa: SIM115 (closed in finish())
        # written by the writer thread only (read after it has ended)
        self._pos = 0  # bytes written so far (= the next record's offset)
        self._crc = 0  # of the data section so far
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._error: BaseException | None = None
        # the caller's side
        self._schemas: list[bytes] = []  # the records, repeated in the summary
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}  # channel id -> messages
        self._n_messages = 0
        self._t_first = self._t_last = 0
        self._thread: threading.Thread | None = None
        self._jobs = 0  # numbered, so that a job put twice is written once
        if threaded:
            self._queue: queue.Queue = queue.Queue(self.QUEUE)
            self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
            self._thread.start()
        self._lane = 0  # the chunk in progress is this lane's; the others wait in _lanes
        self._lanes: dict[int, tuple] = {}
        self._lane_of: list[int] = [0]  # channel id -> lane
        self._new_chunk()
        self._submit(("raw", MAGIC + _record(_HEADER, _str(profile) + _str(library)), None))

    # -- records

    def schema(self, name: str, encoding: str, data: bytes, lane: int = 0) -> int:
        """Register a schema; returns its id (1, 2, ...). Lane 0: into the chunk in progress;
        another lane (see `channel`): as a record of its own, before any chunk."""
        sid = len(self._schemas) + 1
        body = _U16.pack(sid) + _str(name) + _str(encoding) + _U32.pack(len(data)) + data
        rec = _record(_SCHEMA, body)
        self._schemas.append(rec)
        if lane == 0:
            self._use(0)
            self._add(rec)
        else:
            self._submit(("raw", rec, None))
        return sid

    def channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: Mapping[str, str] = {},
        lane: int = 0,
    ) -> int:
        """Register a channel; returns its id (1, 2, ...). A channel on another `lane` than 0
        gets chunks of its own (e.g. a bulky display topic, that a reader may then skip
        whole), its channel record written before them, outside chunks."""
        cid = len(self._channels) + 1
        body = struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding)
        rec = _record(_CHANNEL, body + _map(metadata))
        self._channels.append(rec)
        self._counts[cid] = 0
        self._lane_of.append(lane)
        if lane == 0:
            self._use(0)
            self._add(rec)
        else:
            self._submit(("raw", rec, None))
        return cid

    def _use(self, lane: int) -> None:
        """Make `lane`'s chunk the one in progress."""
        if lane == self._lane:
            return
        keep = (self._parts, self._index, self._size, self._n_chunk, self._start, self._end)
        self._lanes[self._lane] = keep
        saved = self._lanes.pop(lane, None)
        if saved is None:
            self._new_chunk()
        else:
            self._parts, self._index, self._size, self._n_chunk, self._start, self._end = saved
        self._lane = lane

    def _finish_lanes(self) -> None:
        """Every lane's chunk in progress, lane by lane (the same order every time)."""
        for lane in sorted({self._lane, *self._lanes}):
            self._use(lane)
            self._finish_chunk()
        self._use(0)

    def message(self, channel_id: int, log_time: int, data: bytes, sequence: int = 0) -> None:
        """One message on a registered channel (publish time = log time)."""
        if self._lane_of[channel_id] != self._lane:
            self._use(self._lane_of[channel_id])
        n = len(data)
        head = _MSG.pack(_MESSAGE, 22 + n, channel_id, sequence, log_time, log_time)
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        if self._n_chunk:
            if log_time < self._start:
                self._start = log_time
            elif log_time > self._end:
                self._end = log_time
        else:
            self._start = self._end = log_time
        # the record and its index entry together (a Ctrl-C lands between statements)
        self._parts += (head, data)
        index += (log_time, self._size)
        self._size += 31 + n
        self._n_chunk += 1
        self._counts[channel_id] += 1
        if self._size > self._chunk_size:
            self._finish_chunk()

    def messages(
        self, channel_id: int, log_times: np.ndarray, datas: list[bytes], sequence: int = 0
    ) -> None:
        """Messages on one channel (sequence numbers counting from `sequence`), built with a
        few numpy calls: the same bytes as calling `message` for each."""
        n, k = len(datas), 0
        self._use(self._lane_of[channel_id])
        log_times = np.asarray(log_times, dtype=np.uint64)
        sizes = np.fromiter(map(len, datas), np.int64, n) + 31
        while k < n:  # up to and including the message that fills the chunk, as `message`
            ends = self._size + np.cumsum(sizes[k:])
            m = min(int(np.searchsorted(ends, self._chunk_size, side="right")) + 1, n - k)
            self._block(channel_id, log_times[k : k + m], datas[k : k + m], sizes[k : k + m],
                        sequence + k)  # fmt: skip
            k += m
            if self._size > self._chunk_size:
                self._finish_chunk()

    def _block(self, cid: int, lt: np.ndarray, datas: list, sizes: np.ndarray, seq: int) -> None:
        m = len(datas)
        head = np.empty(m, _MSG_ARRAY)
        head["op"], head["len"], head["ch"] = _MESSAGE, sizes - 9, cid
        head["seq"] = np.arange(seq, seq + m) & 0xFFFFFFFF
        head["log"] = head["pub"] = lt
        parts: list = [None] * (2 * m)
        parts[::2] = head.view(np.dtype("V31")).tolist()
        parts[1::2] = datas
        self._parts += parts
        self._account(cid, lt, self._size + np.cumsum(sizes) - sizes, int(sizes.sum()))

    def rows(
        self, channel_id: int, log_times: np.ndarray, rows: np.ndarray, sequence: int = 0
    ) -> None:
        """Messages of one size on one channel from an [n, size] uint8 array (one payload per
        row): the same bytes as `messages`, the records built as one numpy array."""
        n, size = rows.shape
        self._use(self._lane_of[channel_id])
        log_times = np.asarray(log_times, dtype=np.uint64)
        k, rec = 0, 31 + size
        while k < n:  # up to and including the message that fills the chunk, as `message`
            fit = (self._chunk_size - self._size) // rec if self._chunk_size >= self._size else 0
            m = min(max(fit, 0) + 1, n - k)
            self._rows(channel_id, log_times[k : k + m], rows[k : k + m], sequence + k)
            k += m
            if self._size > self._chunk_size:
                self._finish_chunk()

    def _rows(self, cid: int, lt: np.ndarray, rows: np.ndarray, seq: int) -> None:
        m, size = rows.shape
        out = np.empty(m, [("h", _MSG_ARRAY), ("p", np.uint8, (size,))])
        head = out["h"]
        head["op"], head["len"], head["ch"] = _MESSAGE, 22 + size, cid
        head["seq"] = np.arange(seq, seq + m) & 0xFFFFFFFF
        head["log"] = head["pub"] = lt
        out["p"] = rows
        self._parts.append(out.tobytes())
        offsets = self._size + np.arange(m, dtype=np.uint64) * (31 + size)
        self._account(cid, lt, offsets, m * (31 + size))

    def _account(self, cid: int, lt: np.ndarray, offsets: np.ndarray, nbytes: int) -> None:
        """The chunk's bookkeeping for m messages just added at `offsets` (in the chunk's
        records): their Message Index entries, its time range, size and counts."""
        m = len(lt)
        entries = np.empty(2 * m, np.uint64)
        entries[0::2] = lt
        entries[1::2] = offsets
        first, last = int(lt.min()), int(lt.max())
        if self._n_chunk:
            self._start, self._end = min(self._start, first), max(self._end, last)
        else:
            self._start, self._end = first, last
        self._index.setdefault(cid, []).extend(entries.tolist())
        self._size += nbytes
        self._n_chunk += m
        self._counts[cid] += m

    def attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """An Attachment record (written between chunks) and its summary index."""
        body = struct.pack("<QQ", log_time, log_time) + _str(name) + _str(media_type)
        body += _U64.pack(len(data)) + data
        body += _U32.pack(zlib.crc32(body))
        self._submit(
            ("attachment", _record(_ATTACHMENT, body), (log_time, name, media_type, len(data)))
        )

    def metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """A Metadata record (written between chunks) and its summary index."""
        self._submit(("raw", _record(_METADATA, _str(name) + _map(metadata)), name))

    # -- chunks

    def _new_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._index: dict[int, list[int]] = {}
        self._size = 0
        self._n_chunk = 0
        self._start = self._end = 0

    def _add(self, rec: bytes) -> None:
        """A schema or channel record: into the chunk in progress."""
        self._parts.append(rec)
        self._size += len(rec)

    def _finish_chunk(self) -> None:
        if not self._n_chunk:  # schemas/channels alone: the summary repeats them
            self._new_chunk()
            return
        if self._n_messages:
            self._t_first = min(self._t_first, self._start)
            self._t_last = max(self._t_last, self._end)
        else:
            self._t_first, self._t_last = self._start, self._end
        self._n_messages += self._n_chunk
        job = ("chunk", b"".join(self._parts), (self._start, self._end, self._index))
        self._new_chunk()
        self._submit(job)

    # -- the writing side (the writer thread, or the caller when not threaded)

    def _submit(self, job: tuple) -> None:
        if self._error is not None:
            raise self._error
        if self._thread is None:
            self._do(job)
            return
        self._jobs += 1
        numbered = (self._jobs, job)
        try:
            self._queue.put(numbered)  # blocks while QUEUE chunks wait
        except BaseException:  # Ctrl-C while waiting: the chunk still goes out, once
            self._queue.put(numbered)  # (the thread skips a number it has done)
            raise

    def _run(self) -> None:
        done = 0
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                n, job = item
                if n > done and self._error is None:
                    done = n
                    self._do(job)
            except BaseException as exc:  # reported to the caller at its next call
                self._error = exc
            finally:
                self._queue.task_done()

    def _do(self, job: tuple) -> None:
        kind, data, extra = job
        if kind == "chunk":
            self._write_chunk(data, *extra)
            return
        if kind == "attachment":
            log_time, name, media_type, size = extra
            index = struct.pack("<QQQQQ", self._pos, len(data), log_time, log_time, size)
            self._attachment_indexes.append(
                _record(_ATTACHMENT_INDEX, index + _str(name) + _str(media_type))
            )
            self._write(data)
            return
        if extra is not None:  # a metadata record: indexed in the summary
            index = _U64.pack(self._pos) + _U64.pack(len(data)) + _str(extra)
            self._metadata_indexes.append(_record(_METADATA_INDEX, index))
        self._write(data)

    def _write_chunk(self, data: bytes, start: int, end: int, index: dict) -> None:
        packed = self._compress(data) if self._compress else data
        head = struct.pack("<QQQI", start, end, len(data), zlib.crc32(data))
        head += _str(self._compression) + _U64.pack(len(packed))
        chunk = struct.pack("<BQ", _CHUNK, len(head) + len(packed)) + head
        indexes, offsets = [], []
        at = self._pos + len(chunk) + len(packed)
        for cid, entries in index.items():
            body = _U16.pack(cid) + _U32.pack(8 * len(entries))
            rec = _record(_MESSAGE_INDEX, body + struct.pack(f"<{len(entries)}Q", *entries))
            offsets.append(struct.pack("<HQ", cid, at))
            at += len(rec)
            indexes.append(rec)
        index_bytes = b"".join(indexes)
        offs = b"".join(offsets)
        self._chunk_indexes.append(
            _record(
                _CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, self._pos, len(chunk) + len(packed))
                + _U32.pack(len(offs))
                + offs
                + _U64.pack(len(index_bytes))
                + _str(self._compression)
                + struct.pack("<QQ", len(packed), len(data)),
            )
        )
        self._write(chunk, packed, index_bytes)

    def _write(self, *blobs: bytes) -> None:
        for b in blobs:
            self._crc = zlib.crc32(b, self._crc)
            view = memoryview(b)
            while view:
                view = view[self._f.write(view) :]
            self._pos += len(b)

    # -- lifetime

    def flush(self) -> None:
        """Write the chunks in progress now; returns when everything so far is in the OS."""
        self._finish_lanes()
        if self._thread is not None:
            self._queue.join()
        if self._error is not None:
            raise self._error

    def finish(self) -> None:
        """The last chunks, Data End, the summary and the footer; closes the file."""
        try:
            self._finish_lanes()
        finally:
            if self._thread is not None:
                self._queue.put(None)
                self._thread.join()
                self._thread = None
        try:
            if self._error is not None:
                raise self._error
            self._write(_record(_DATA_END, _U32.pack(self._crc)))
            self._write_summary()
        finally:
            self._f.close()

    def _write_summary(self) -> None:
        start = self._pos
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        stats = struct.pack(
            "<QHIIII",
            self._n_messages,
            len(self._schemas),
            len(self._channels),
            len(self._attachment_indexes),
            len(self._metadata_indexes),
            len(self._chunk_indexes),
        )
        stats += struct.pack("<QQ", self._t_first, self._t_last) + _U32.pack(len(counts)) + counts
        groups = [
            (_SCHEMA, b"".join(self._schemas)),
            (_CHANNEL, b"".join(self._channels)),
            (_STATISTICS, _record(_STATISTICS, stats)),
            (_CHUNK_INDEX, b"".join(self._chunk_indexes)),
            (_ATTACHMENT_INDEX, b"".join(self._attachment_indexes)),
            (_METADATA_INDEX, b"".join(self._metadata_indexes)),
        ]
        body, offsets, at = [], [], start
        for opcode, group in groups:
            if group:
                body.append(group)
                offsets.append(
                    _record(_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, at, len(group)))
                )
                at += len(group)
        summary = b"".join(body)
        offs = b"".join(offsets)
        footer = struct.pack("<BQQQ", _FOOTER, 20, start if summary else 0, at if offs else 0)
        crc = zlib.crc32(summary + offs + footer)
        self._write(summary, offs, footer + _U32.pack(crc) + MAGIC)
