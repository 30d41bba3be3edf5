"""ROS 2 CDR for the log's high-rate topics: fixed message layouts, built and read in bulk.

A message of a high-rate topic (joint states, kinematics, tool poses, /tf) has the same bytes
in every position but its numbers: the arm names, robot names, frame names and array lengths
do not change within a log. `Layout` captures one such message shape: the constant bytes
(CDR header, string lengths and texts, sequence counts) as a template and every number as a
field at a fixed offset. Writing is then one `struct` pack per message, or one numpy
structured-array fill for a block of messages; reading a block is one compare of the constant
bytes and one view (`np.ndarray.view` with the layout's dtype).

Encoding: CDR as ROS 2 writes it (XCDR1, encapsulation `00 01 00 00` = little-endian), each
value aligned to its size from the end of the 4-byte header, strings as a uint32 length
(with the NUL) + the bytes + NUL, sequences as a uint32 count. `parse_*` read a first
message in general (any arm/frame set) so that its layout can be built and compared.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from robots.errors import InputError

HEADER = b"\x00\x01\x00\x00"  # CDR_LE (ROS 2's encapsulation), options 0
_FMT = {"f8": "d", "i4": "i", "u4": "I"}


class CdrError(InputError):
    """Bytes that are not the CDR message the reader expected (the caller names file/topic)."""


@dataclass
class Layout:
    """One message shape: constant bytes + numeric fields at fixed offsets (see module doc)."""

    buf: bytearray = field(default_factory=lambda: bytearray(HEADER))
    fields: list[tuple[str, int, str, int]] = field(default_factory=list)  # name, off, kind, n
    const: list[tuple[int, int]] = field(default_factory=list)  # (start, end) constant bytes

    # -- building

    def _align(self, n: int) -> None:
        self.buf += b"\0" * ((-(len(self.buf) - 4)) % n)

    def _const(self, b: bytes) -> None:
        self.const.append((len(self.buf), len(self.buf) + len(b)))
        self.buf += b

    def string(self, s: str) -> Layout:
        self._align(4)
        b = s.encode() + b"\0"
        self._const(struct.pack("<I", len(b)) + b)
        return self

    def count(self, n: int) -> Layout:
        self._align(4)
        self._const(struct.pack("<I", n))
        return self

    def value(self, name: str, kind: str = "f8", n: int = 1) -> Layout:
        size = np.dtype(kind).itemsize
        self._align(size)
        self.fields.append((name, len(self.buf), kind, n))
        self.buf += b"\0" * (size * n)
        return self

    def done(self) -> Layout:
        """Freeze: the template, the structured dtype, the constant-byte mask, the packer."""
        self.template = bytes(self.buf)
        self.size = len(self.template)
        self.dtype = np.dtype(
            {
                "names": [f[0] for f in self.fields],
                "formats": [(f"<{k}", (n,)) if n > 1 else f"<{k}" for _, _, k, n in self.fields],
                "offsets": [f[1] for f in self.fields],
                "itemsize": self.size,
            }
        )
        self.mask = np.zeros(self.size, bool)
        self.mask[:4] = True
        for a, b in self.const:
            self.mask[a:b] = True
        self._tmpl = np.frombuffer(self.template, np.uint8)
        # one Struct for a whole message: constant runs as "Ns" arguments, fields as numbers
        fmt, self._consts, at = ["<"], [], 0
        for _name, off, kind, n in self.fields:
            if off > at:
                fmt.append(f"{off - at}s")
                self._consts.append(self.template[at:off])
            fmt.append(f"{n}{_FMT[kind]}")
            at = off + n * np.dtype(kind).itemsize
        if at < self.size:
            fmt.append(f"{self.size - at}s")
            self._consts.append(self.template[at:])
        self._struct = struct.Struct("".join(fmt))
        # the argument plan of `pack`: a constant run (bytes), or a field's width (int)
        plan: list = []
        at = 0
        for _name, off, kind, n in self.fields:
            if off > at:
                plan.append(self.template[at:off])
            plan.append(n)
            at = off + n * np.dtype(kind).itemsize
        if at < self.size:
            plan.append(self.template[at:])
        self._plan = plan
        return self

    # -- one message

    def pack(self, values: Sequence[Sequence[float] | float]) -> bytes:
        """One message from its fields' values in field order (scalars or sequences)."""
        args: list = []
        it = iter(values)
        for step in self._plan:
            if step.__class__ is bytes:
                args.append(step)
            elif step == 1:
                args.append(next(it))
            else:
                args += next(it)
        return self._struct.pack(*args)

    # -- blocks

    def encode(self, columns: dict[str, np.ndarray], n: int) -> np.ndarray:
        """n messages as an [n, size] uint8 array (one row per message)."""
        rec = np.zeros(n, self.dtype)
        rec.view(np.uint8).reshape(n, self.size)[:] = self._tmpl
        for name, v in columns.items():
            rec[name] = v
        return rec.view(np.uint8).reshape(n, self.size)

    def decode(self, rows: np.ndarray) -> np.ndarray:
        """[n, size] uint8 rows -> structured array; CdrError naming the first row whose
        constant bytes differ from this layout's."""
        if rows.ndim != 2 or rows.shape[1] != self.size:
            raise CdrError(f"messages of {rows.shape[-1]} bytes, layout has {self.size}")
        bad = (rows[:, self.mask] != self._tmpl[self.mask]).any(axis=1)
        if bad.any():
            raise CdrError(
                f"message {int(np.argmax(bad))}: differs from the first message's layout"
            )
        return np.ascontiguousarray(rows).view(self.dtype).reshape(len(rows))


# ---------------------------------------------------------------- reading one message


class Cursor:
    """Sequential CDR reads of one message (for the first message of a topic)."""

    def __init__(self, data: bytes) -> None:
        if data[:2] != HEADER[:2]:
            raise CdrError(f"not little-endian CDR (header {data[:4].hex()})")
        self.data, self.at = data, 4

    def _take(self, fmt: str, size: int, n: int = 1) -> tuple:
        self.at += (-(self.at - 4)) % size
        end = self.at + size * n
        if end > len(self.data):
            raise CdrError("message ends early")
        out = struct.unpack_from(f"<{n}{fmt}", self.data, self.at)
        self.at = end
        return out

    def u32(self) -> int:
        return self._take("I", 4)[0]

    def f8(self, n: int = 1) -> tuple[float, ...]:
        if n > 4096:
            raise CdrError(f"sequence of {n} numbers")
        return self._take("d", 8, n)

    def string(self) -> str:
        n = self.u32()
        if not 1 <= n <= len(self.data) - self.at:
            raise CdrError(f"string of {n} bytes")
        b = self.data[self.at : self.at + n]
        self.at += n
        if b[-1:] != b"\0":
            raise CdrError("string without its NUL")
        try:
            return b[:-1].decode()
        except UnicodeDecodeError as exc:
            raise CdrError(f"string is not UTF-8 ({exc})") from None

    def count(self, limit: int = 64) -> int:
        n = self.u32()
        if n > limit:
            raise CdrError(f"sequence of {n} elements")
        return n

    def end(self) -> None:
        if self.at != len(self.data):
            raise CdrError(f"{len(self.data) - self.at} bytes after the message")


# ---------------------------------------------------------------- the topics' layouts


def joint_states(arms: Sequence[tuple[str, str, int]]) -> Layout:
    """twin_msgs/msg/JointStates for arms (name, robot, nq): fields t, <i>.q, <i>.jaw."""
    lay = Layout().value("t").count(len(arms))
    for i, (arm, robot, nq) in enumerate(arms):
        lay.string(arm).string(robot).count(nq).value(f"{i}.q", n=nq).value(f"{i}.jaw")
    return lay.done()


def parse_joint_states(data: bytes) -> list[tuple[str, str, int]]:
    """The (arm, robot, nq) of a twin_msgs/msg/JointStates message."""
    c = Cursor(data)
    c.f8()
    out = []
    for _ in range(c.count()):
        arm, robot = c.string(), c.string()
        nq = c.count(4096)
        c.f8(nq)
        c.f8()
        out.append((arm, robot, nq))
    c.end()
    return out


KINEMATICS = (
    Layout()
    .value("t")
    .value("position", n=3)
    .value("rotation", n=9)
    .value("velocity", n=3)
    .value("angular_velocity", n=3)
    .value("grasper")
    .done()
)


def _time(lay: Layout, prefix: str) -> Layout:
    return lay.value(f"{prefix}sec", "i4").value(f"{prefix}nsec", "u4")


def pose_in_frame(frame_id: str) -> Layout:
    """foxglove_msgs/msg/PoseInFrame: fields sec, nsec, p (3), q (4: x, y, z, w)."""
    return _time(Layout(), "").string(frame_id).value("p", n=3).value("q", n=4).done()


def parse_pose_in_frame(data: bytes) -> str:
    c = Cursor(data)
    c._take("i", 4)
    c.u32()
    frame = c.string()
    c.f8(7)
    c.end()
    return frame


def frame_transforms(pairs: Sequence[tuple[str, str]]) -> Layout:
    """foxglove_msgs/msg/FrameTransforms of (parent, child) frames: per transform i fields
    <i>.sec, <i>.nsec, <i>.p (3), <i>.q (4)."""
    lay = Layout().count(len(pairs))
    for i, (parent, child) in enumerate(pairs):
        _time(lay, f"{i}.").string(parent).string(child).value(f"{i}.p", n=3)
        lay.value(f"{i}.q", n=4)
    return lay.done()


def parse_frame_transforms(data: bytes) -> list[tuple[str, str]]:
    c = Cursor(data)
    out = []
    for _ in range(c.count(4096)):
        c._take("i", 4)
        c.u32()
        out.append((c.string(), c.string()))
        c.f8(7)
    c.end()
    return out


def gather(buf: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """Rows of `size` bytes at `starts` of the uint8 array `buf` ([n, size]): runs of rows at
    one stride (a block of messages) as strided views, else gathered as 8-byte words (buf
    must hold 8 spare bytes past the last row)."""
    n = len(starts)
    if n == 0:
        return np.zeros((0, size), np.uint8)
    d = np.diff(starts)
    cuts = np.flatnonzero(d[1:] != d[:-1]) + 1 if n > 2 else np.zeros(0, int)
    if len(cuts) < 16:  # a few runs: one strided view each
        parts = []
        for a, b in zip([0, *(cuts + 1).tolist()], [*(cuts + 1).tolist(), n], strict=True):
            stride = int(d[a]) if b - a > 1 else size
            view = np.lib.stride_tricks.as_strided(
                buf[int(starts[a]) :], (b - a, size), (stride, 1), writeable=False
            )
            parts.append(view)
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
    return _words(buf, starts, size)


def _words(buf: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    n = len(starts)
    words = -(-size // 8)
    out = np.empty((n, words), np.uint64)
    phase = starts % 8
    cols = np.arange(words)
    for p in np.unique(phase).tolist():
        sel = phase == p
        view = buf[p : p + (len(buf) - p) // 8 * 8].view(np.uint64)
        out[sel] = view[((starts[sel] - p) // 8)[:, None] + cols]
    return out.view(np.uint8).reshape(n, words * 8)[:, :size]
