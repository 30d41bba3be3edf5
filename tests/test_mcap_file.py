"""twin/logs/mcap_file.py, the MCAP container writer: every record's length, CRC and index is
checked against the MCAP spec by walking the bytes, and the mcap library reads it back."""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import lz4.frame
import numpy as np
import orjson
import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, ChunkIndex, Message, MessageIndex, Schema, SummaryOffset

from twin.logs import JOINT_STATES, LogError, LogWriter, read_log, write_trajectory
from twin.logs.mcap_file import MAGIC, McapFile
from twin.logs.topics import SIM_EPOCH_NS
from twin.types import ArmJoints, Trajectory

PARSERS = {3: Schema, 4: Channel, 7: MessageIndex, 8: ChunkIndex, 14: SummaryOffset}


def write(path: Path, compression: str = "zstd", threaded: bool = True) -> list[tuple]:
    """A file with two schemas, three channels, ~60 chunks and a metadata record; returns
    the messages written as (channel id, sequence, log time, data)."""
    f = McapFile(path, library="test/1", chunk_size=2048, compression=compression,
                 threaded=threaded)  # fmt: skip
    f.metadata("info", {"a": "1", "b": "zwei"})
    s1 = f.schema("one", "jsonschema", b'{"type": "object"}')
    s2 = f.schema("two", "jsonschema", b"{}")
    ids = [f.channel("/a", "json", s1), f.channel("/b", "json", s2, {"k": "v"})]
    sent = []
    for i in range(3000):
        cid = ids[i % 2]
        if i == 1500:
            ids.append(f.channel("/late", "json", s1))
        data = b'{"i": %d, "pad": "%s"}' % (i, b"x" * (i % 50))
        f.message(cid, 1_000 + 10 * i, data, i // 2)
        sent.append((cid, i // 2, 1_000 + 10 * i, data))
        if i == 2000:
            f.flush()
    f.finish()
    return sent


def records(data: bytes, start: int, end: int) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of the records in data[start:end], walked by their lengths."""
    out, pos = [], start
    while pos < end:
        op, n = struct.unpack_from("<BQ", data, pos)
        assert pos + 9 + n <= end, f"record {op} at {pos} runs past its section"
        out.append((op, pos, n))
        pos += 9 + n
    assert pos == end
    return out


def parse(data: bytes, op: int, pos: int, n: int):
    """The record at pos with the library's parser, which must use exactly its n bytes."""
    stream = ReadDataStream(io.BytesIO(data[pos + 9 : pos + 9 + n]))
    rec = Message.read(stream, n) if op == 5 else PARSERS[op].read(stream)
    assert stream.count == n, f"record {op} at {pos}: {stream.count} bytes parsed of {n}"
    return rec


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_every_record_length_crc_and_index_holds(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "x.mcap"
    sent = write(path, compression)
    data = path.read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    summary_start, offsets_start, summary_crc = struct.unpack_from("<QQI", data, len(data) - 28)
    assert zlib.crc32(data[summary_start : len(data) - 12]) == summary_crc
    top = records(data, 8, summary_start)
    assert top[0][0] == 1 and top[-1][0] == 15  # Header ... Data End
    data_end = top[-1][1]
    assert struct.unpack_from("<I", data, data_end + 9)[0] == zlib.crc32(data[:data_end])
    got, chunks = [], {}
    for op, pos, n in top:
        if op != 6:
            continue
        start, end, size, crc = struct.unpack_from("<QQQI", data, pos + 9)
        (clen,) = struct.unpack_from("<I", data, pos + 37)
        assert data[pos + 41 : pos + 41 + clen].decode() == compression
        (plen,) = struct.unpack_from("<Q", data, pos + 41 + clen)
        packed = data[pos + 49 + clen : pos + 49 + clen + plen]
        assert pos + 49 + clen + plen == pos + 9 + n
        raw = {"zstd": zstandard.decompress, "lz4": lz4.frame.decompress}.get(compression)
        body = raw(packed) if raw else packed
        assert len(body) == size and zlib.crc32(body) == crc
        msgs = {}
        for op2, p2, n2 in records(body, 0, len(body)):
            rec = parse(body, op2, p2, n2)
            if op2 == 5:
                got.append((rec.channel_id, rec.sequence, rec.log_time, rec.data))
                assert rec.publish_time == rec.log_time and start <= rec.log_time <= end
                msgs[p2] = rec
        chunks[pos] = (n, msgs)
    assert got == sent
    # message indexes after each chunk point at its messages; chunk indexes at the chunks
    by_opcode: dict[int, list] = {}
    for op, pos, n in records(data, summary_start, len(data) - 8 - 29):
        by_opcode.setdefault(op, []).append((pos, parse(data, op, pos, n) if op in PARSERS else n))
    assert len(by_opcode[8]) == len(chunks)
    for _, ci in by_opcode[8]:
        n, msgs = chunks[ci.chunk_start_offset]
        assert ci.chunk_length == 9 + n
        after = ci.chunk_start_offset + ci.chunk_length
        assert {op for op, _, _ in records(data, after, after + ci.message_index_length)} == {7}
        indexed = 0
        for cid, at in ci.message_index_offsets.items():
            assert data[at] == 7
            mi = parse(data, 7, at, struct.unpack_from("<Q", data, at + 1)[0])
            assert mi.channel_id == cid
            for log_time, offset in mi.records:
                assert (msgs[offset].channel_id, msgs[offset].log_time) == (cid, log_time)
            indexed += len(mi.records)
        assert indexed == len(msgs)
    for _, so in by_opcode[14]:
        assert data[so.group_start] == so.group_opcode
        group = records(data, so.group_start, so.group_start + so.group_length)
        assert {op for op, _, _ in group} == {so.group_opcode}


def test_the_library_reads_it_back_through_the_summary(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    sent = write(path)
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_header().library == "test/1"
        summary = reader.get_summary()
        st = summary.statistics
        assert st.message_count == 3000 and st.channel_count == 3 and st.schema_count == 2
        assert st.chunk_count == len(summary.chunk_indexes) > 10
        assert (st.message_start_time, st.message_end_time) == (1_000, 1_000 + 10 * 2999)
        assert sum(st.channel_message_counts.values()) == 3000
        assert summary.channels[2].metadata == {"k": "v"}
        assert [s.name for s in summary.schemas.values()] == ["one", "two"]
        got = [(m.channel_id, m.sequence, m.log_time, m.data) for _, _, m in reader.iter_messages()]
        assert got == sent
        assert dict(next(reader.iter_metadata()).metadata) == {"a": "1", "b": "zwei"}


def test_the_writer_thread_changes_no_byte(tmp_path: Path) -> None:
    write(tmp_path / "a.mcap", threaded=True)
    write(tmp_path / "b.mcap", threaded=False)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_a_write_error_on_the_thread_reaches_the_caller(tmp_path: Path) -> None:
    f = McapFile(tmp_path / "x.mcap", library="t", chunk_size=256)
    sid = f.schema("s", "jsonschema", b"{}")
    cid = f.channel("/a", "json", sid)
    f._f.close()  # the disk goes away under the writer thread
    with pytest.raises(ValueError, match="closed file"):
        for i in range(100):
            f.message(cid, i, b"x" * 100)
        f.flush()
    with pytest.raises(ValueError, match="closed file"):
        f.finish()  # the thread is stopped all the same
    assert f._thread is None


def test_a_block_of_messages_gives_the_bytes_of_one_by_one(tmp_path: Path) -> None:
    datas = [b'{"i": %d}' % i + b" " * (i % 37) for i in range(700)]
    times = [5_000 + 3 * i for i in range(700)]
    for name, blocks in (("one", None), ("block", [0, 1, 200, 256, 700])):
        f = McapFile(tmp_path / f"{name}.mcap", library="t", chunk_size=1024, threaded=False)
        cid = f.channel("/a", "json", f.schema("s", "jsonschema", b"{}"))
        if blocks is None:
            for i, (t, d) in enumerate(zip(times, datas, strict=True)):
                f.message(cid, t, d, 7 + i)
        else:
            for a, b in zip(blocks, blocks[1:], strict=False):  # an empty block among them
                f.messages(cid, times[a:b], datas[a:b], 7 + a)
        f.finish()
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "block.mcap").read_bytes()


@pytest.mark.parametrize("encoding", ["cdr", "json"])
def test_raw_block_writes_and_refuses_as_raw_does(tmp_path: Path, encoding: str) -> None:
    src = tmp_path / "in.mcap"
    n = 600
    q = np.random.default_rng(0).random((n, 6)) * 0.1
    traj = Trajectory(np.arange(n) * 1e-3, {"left": ArmJoints("raven2_left", q, q[:, 0])})
    write_trajectory(src, traj, pose_hz=None, encoding=encoding)
    log = read_log(src, keep_payloads=True)
    datas, t = log.payloads[JOINT_STATES], log.t.tolist()
    for name in ("one", "block"):
        with LogWriter(tmp_path / f"{name}.mcap", {}, epoch_ns=SIM_EPOCH_NS) as w:
            if name == "one":
                for ti, d in zip(t, datas, strict=True):
                    w.raw(JOINT_STATES, ti, d)
            else:
                w.raw_block(JOINT_STATES, t[:1], datas[:1])
                w.raw_block(JOINT_STATES, t[1:300], datas[1:300])
                w.raw_block(JOINT_STATES, t[300:], datas[300:])
    assert (tmp_path / "one.mcap").read_bytes() == (tmp_path / "block.mcap").read_bytes()
    back = read_log(tmp_path / "block.mcap").require_trajectory()
    assert back.arms["left"].q.tobytes() == q.tobytes()
    with LogWriter(tmp_path / "bad.mcap", {}) as w:
        w.raw_block(JOINT_STATES, t[:10], datas[:10])
        bad = t[10:20]
        bad[4] = bad[3]  # a repeated time, as raw() names it
        with pytest.raises(LogError, match=r"joint_states message 14: time repeats"):
            w.raw_block(JOINT_STATES, bad, datas[10:20])  # 10..13 written, as by raw()
        if encoding == "cdr":  # a JSON message on the CDR channel is refused
            with pytest.raises(LogError, match=r"message 14: a twin.JointStates message on a "):
                w.raw(JOINT_STATES, t[20], b'{"t": 0.02}')
            return
        msg = orjson.loads(datas[21])
        msg["arms"]["left"]["position"][2] = None  # how orjson writes a NaN
        with pytest.raises(LogError, match=r"message 15: non-finite value in 'position'"):
            w.raw_block(JOINT_STATES, t[20:22], [datas[20], orjson.dumps(msg)])


def test_a_job_put_twice_is_written_once(tmp_path: Path) -> None:
    # a Ctrl-C in the blocking put: `_submit` puts the numbered job again; the thread must
    # skip the number it has done (else a chunk would be in the file twice)
    paths = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path in paths:
        f = McapFile(path, library="t", chunk_size=256)
        cid = f.channel("/a", "json", f.schema("s", "jsonschema", b"{}"))
        for i in range(50):
            f.message(cid, i, b"x" * 40)
        f.flush()
        if path == paths[1]:
            f._queue.put((f._jobs, ("raw", b"a record already written", None)))
            f._queue.join()
        f.finish()
    assert paths[0].read_bytes() == paths[1].read_bytes()
