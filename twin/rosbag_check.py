"""Length fields of a ROS 1 bag checked before rosbags reads it.

rosbags trusts a ROS 1 record's header and data lengths: one damaged length field made it
allocate 3.6 GB for a 40 kB bag (found by benchmarks/fuzz.py). `check_ros1_lengths` walks
the records (header length, header fields, data length; inside uncompressed chunks too)
without reading their data and raises `ValueError` naming the first length that runs past
its container, which `twin.rosbag_io.Bag` reports as a damaged bag.
"""

from __future__ import annotations

import struct
from pathlib import Path

MAGIC = b"#ROSBAG V2.0\n"
_U32 = struct.Struct("<I")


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


def _records(buf: memoryview, start: int, end: int, where: str, inner: bool) -> None:
    pos = start
    while pos < end:
        if end - pos < 8:
            if not inner:
                return  # a bag cut short: rosbags reports it
            raise ValueError(f"{where} at {pos}: record cut short")
        (hlen,) = _U32.unpack_from(buf, pos)
        if hlen > end - pos - 8:
            raise ValueError(f"{where} at {pos}: header length {hlen} B runs past the end")
        header = bytes(buf[pos + 4 : pos + 4 + hlen])
        fields = _fields(header, f"{where} at {pos}")
        (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
        data = pos + 8 + hlen
        if dlen > end - data:
            raise ValueError(f"{where} at {pos}: data length {dlen} B runs past the end")
        if fields.get(b"op") == b"\x05" and fields.get(b"compression") == b"none":
            _records(buf, data, data + dlen, f"{where}: chunk at {pos}", True)
        pos = data + dlen


def check_ros1_lengths(path: str | Path) -> None:
    """ValueError when a record or header length of a ROS 1 bag runs past its container."""
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        return  # not ROS 1 v2.0: rosbags says what it is
    _records(memoryview(data), len(MAGIC), len(data), "record", False)
