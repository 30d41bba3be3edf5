"""ROS 1 messages decoded in bulk: TCPROS frames split and read into numpy columns.

Robots publish messages whose layout does not change from one to the next (a Raven II's
`raven_state` is all fixed-size arrays; a JointState keeps its joint names), so a run of
frames of the same length is one numpy structured array, read without a Python loop per
message: `split_frames` cuts a connection's bytes into blocks of equal-length frames, and
`FixedLayout` / `JointStateLayout` view a block as rows. The layouts come from the message
definitions of rosbags' ROS 1 type store (`twin.ros.messages.typestore(1)`, the bag
importer's), and every decoded column equals rosbags' own `deserialize_ros1` (tested);
a frame that does not fit a layout is decoded by rosbags, one message at a time.
"""

from __future__ import annotations

import struct

import numpy as np
from rosbags.typesys.store import Typestore

BASE = {
    "bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
    "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
    "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip
HEADER = "std_msgs/msg/Header"


def split_frames(buf: bytearray) -> tuple[list[np.ndarray], int]:
    """Complete frames at the start of `buf` as blocks [k, 4 + L] (uint8) of equal-length
    frames, and how many bytes they use; what remains is an incomplete frame."""
    blocks, p, n = [], 0, len(buf)
    while p + 4 <= n:
        (size,) = struct.unpack_from("<I", buf, p)
        step = size + 4
        k = (n - p) // step
        if k == 0:
            break
        rows = np.frombuffer(buf, np.uint8, count=k * step, offset=p).reshape(k, step)
        lens = rows[:, :4].copy().view("<u4")[:, 0]
        same = int(np.argmin(lens == size)) if not (lens == size).all() else k
        blocks.append(rows[:same].copy())  # copied: the buffer is reused
        p += same * step
    return blocks, p


def _fields(store: Typestore, typename: str, frame_len: int, top: bool) -> list | None:
    """numpy fields of a fixed-size message (the header's frame_id as `frame_len` bytes);
    None when the type has a field of variable size."""
    out = []
    for name, (kind, spec) in store.fielddefs[typename][1]:
        if kind == 1:  # base type
            base = spec[0]
            if base == "string":
                if not (top and typename == HEADER):
                    return None
                out += [
                    ("frame_id_len", "<u4"),
                    ("frame_id", f"S{frame_len}" if frame_len else "V0"),
                ]
            elif base in BASE:
                out.append((name, BASE[base]))
            else:
                return None
        elif kind == 3 and spec[0][0] == 1 and spec[0][1][0] in BASE:  # fixed-size array
            out.append((name, BASE[spec[0][1][0]], (spec[1],)))
        elif kind == 2:  # a nested message
            sub = _fields(store, spec, frame_len, top and spec == HEADER)
            if sub is None:
                return None
            out.append((name, np.dtype(sub)))
        else:
            return None
    return out


class FixedLayout:
    """Rows of a message type without variable-size fields (besides the header's frame_id),
    for one frame length."""

    def __init__(self, store: Typestore, typename: str, frame_len: int) -> None:
        fields = _fields(store, typename, frame_len, True)
        self.dtype = None if fields is None else np.dtype([("_len", "<u4"), *fields])
        self.store, self.typename = store, typename

    def rows(self, block: np.ndarray) -> np.ndarray | None:
        """[k] structured rows of a block of frames; None when the block does not fit."""
        if self.dtype is None or block.shape[1] != self.dtype.itemsize:
            return None
        return np.ascontiguousarray(block).view(self.dtype)[:, 0]


def header_frame_len(frame: np.ndarray, offset: int = 4) -> int:
    """Length of the header's frame_id in one frame (a header at the message start)."""
    return int(frame[offset + 12 : offset + 16].copy().view("<u4")[0])


def stamps(header) -> np.ndarray:
    """int64 ns of the header stamps of structured rows."""
    stamp = header["stamp"]
    return stamp["sec"].astype(np.int64) * 1_000_000_000 + stamp["nanosec"].astype(np.int64)


class JointStateLayout:
    """sensor_msgs/JointState rows of one publisher: its names and sequence lengths fixed by
    the first frame; a frame with other names or lengths does not fit (`rows` says which)."""

    def __init__(self, store: Typestore, first: bytes) -> None:
        m = store.deserialize_ros1(first, "sensor_msgs/msg/JointState")
        self.names = [str(n) for n in m.name]
        frame = len(m.header.frame_id.encode())
        names = 4 + sum(4 + len(n.encode()) for n in self.names)
        counts = [len(m.position), len(m.velocity), len(m.effort)]
        fields = [("_len", "<u4"), ("seq", "<u4"), ("sec", "<u4"), ("nsec", "<u4")]
        fields += [("_frame", f"V{4 + frame}"), ("_names", f"V{names}")]
        for key, count in zip(("position", "velocity", "effort"), counts, strict=True):
            fields += [(f"_n_{key}", "<u4"), (key, "<f8", (count,))]
        self.dtype = np.dtype(fields)
        self.counts = counts
        self._prefix = np.frombuffer(bytes(first), np.uint8)[12 : 12 + 4 + frame + names].copy()

    def rows(self, block: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """([k] rows, [k] bool: the frame has this layout's names) or None (other length)."""
        if block.shape[1] != self.dtype.itemsize:
            return None
        same = (block[:, 16 : 16 + len(self._prefix)] == self._prefix).all(axis=1)
        return np.ascontiguousarray(block).view(self.dtype)[:, 0], same

    @staticmethod
    def stamps(rows: np.ndarray) -> np.ndarray:
        return rows["sec"].astype(np.int64) * 1_000_000_000 + rows["nsec"].astype(np.int64)


def quat_matrices(q: np.ndarray) -> np.ndarray:
    """[n, 3, 3] rotations of [n, 4] quaternions (x, y, z, w), normalised first: the formula
    of `twin.ros.bag_io.quat_matrix`, on arrays."""
    n = np.sqrt((q * q).sum(axis=1))
    n[n == 0] = 1.0
    x, y, z, w = (q / n[:, None]).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1),
        ],
        1,
    )
