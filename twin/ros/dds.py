"""ROS 2 on the wire without a ROS install: the message types, names, QoS and network settings
of ROS 2's DDS layer, on the `cyclonedds` Python binding (docs/live.md).

A ROS 2 node's topic `/PSM1/measured_js` is the DDS topic `rt/PSM1/measured_js`; its type
`sensor_msgs/msg/JointState` is the DDS type `sensor_msgs::msg::dds_::JointState_`, CDR
encoded. The structs below are the ROS 2 (Humble and later) definitions field for field, so
Cyclone or Fast DDS ROS 2 nodes (both speak RTPS) read and write them. ROS 2's default QoS:
reliable, keep-last 10, volatile.

The network is localhost-only unless the user says otherwise: when CYCLONEDDS_URI is not set,
`participant()` sets it to `LOCALHOST_URI` (the loopback interface, no multicast, unicast
discovery of peers on 127.0.0.1), the equivalent of ROS 2's
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. A lab that runs the monitor on another PC than the
robot sets CYCLONEDDS_URI itself (docs/live.md).
"""

# no `from __future__ import annotations`: cyclonedds resolves the field types at run time

import os
import struct
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32
from cyclonedds.util import duration

from robots.errors import InputError
from twin.ros.bag_io import _stamp as stamp_ns  # noqa: F401 - the bag importer's header stamp

TOPIC_PREFIX = "rt/"
DOMAIN_MAX = 232  # ROS 2 / RTPS port mapping: domain ids 0..232
LOCALHOST_URI = (
    "<CycloneDDS><Domain><General><Interfaces><NetworkInterface name='lo'/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>50</MaxAutoParticipantIndex>"
    "<Peers><Peer address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>"
)


class DdsError(InputError):
    """DDS cannot start (bad domain, bad CYCLONEDDS_URI, no usable network interface)."""


# ---------------------------------------------------------------- ROS 2 message types


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)

    @classmethod
    def deserialize(cls, data: bytes, has_header: bool = True, use_version_2=None):
        """The binding's generic CDR decoder costs ~40 us per JointState; the layout ROS 2
        sends (XCDR1 little-endian, `_decode_joint_state`) is read with struct in ~5 us."""
        fast = _decode_joint_state(data) if has_header else None
        if fast is not None:
            return fast
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        """XCDR1 little-endian with struct (`_encode_joint_state`, byte for byte the binding's
        output, tested); any other request goes to the binding."""
        if buffer is None and endianness is None and not use_version_2:
            return _encode_joint_state(self)
        return super().serialize(buffer, endianness, use_version_2)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


def _align(p: int, n: int) -> int:
    return p + (-(p - 4)) % n  # CDR aligns relative to the end of the 4-byte encapsulation


def _cdr_string(data: bytes, p: int) -> tuple[str, int]:
    p = _align(p, 4)
    (n,) = struct.unpack_from("<I", data, p)
    return data[p + 4 : p + 3 + n].decode(), p + 4 + n  # n counts the closing NUL


def _encode_joint_state(m: JointState) -> bytes:
    out = bytearray(b"\x00\x01\x00\x00")
    out += struct.pack("<iI", m.header.stamp.sec, m.header.stamp.nanosec)

    def pad(n: int) -> None:
        out.extend(b"\x00" * ((-(len(out) - 4)) % n))

    def string(text: str) -> None:
        raw = text.encode() + b"\x00"
        pad(4)
        out.extend(struct.pack("<I", len(raw)) + raw)

    string(m.header.frame_id)
    pad(4)
    out += struct.pack("<I", len(m.name))
    for name in m.name:
        string(name)
    for seq in (m.position, m.velocity, m.effort):
        pad(4)
        out += struct.pack("<I", len(seq))
        if len(seq):
            pad(8)
            out += struct.pack(f"<{len(seq)}d", *seq)
    pad(4)  # the binding pads the message to a multiple of 4
    return bytes(out)


def _decode_joint_state(data: bytes) -> JointState | None:
    """A JointState from XCDR1 little-endian bytes (encapsulation 00 01); None for any other
    encoding or a malformed buffer (the generic decoder then decides)."""
    if data[:2] != b"\x00\x01":
        return None
    try:
        sec, nanosec = struct.unpack_from("<iI", data, 4)
        frame, p = _cdr_string(data, 12)
        p = _align(p, 4)
        (count,) = struct.unpack_from("<I", data, p)
        p += 4
        names = []
        for _ in range(count):
            name, p = _cdr_string(data, p)
            names.append(name)
        seqs = []
        for _ in range(3):
            p = _align(p, 4)
            (count,) = struct.unpack_from("<I", data, p)
            p += 4
            if count:
                p = _align(p, 8)
                seqs.append(list(struct.unpack_from(f"<{count}d", data, p)))
                p += 8 * count
            else:
                seqs.append([])
    except (struct.error, UnicodeDecodeError):
        return None
    return JointState(Header(Time(sec, nanosec), frame), names, *seqs)


class CdrJointStates:
    """JointStates of one publisher in bulk: the layout (frame id, names, sequence lengths)
    read from its first message (`_decode_joint_state`), then a block of equal-length
    messages [k, L] (uint8) is one numpy view. `fits` says which rows share the layout's
    bytes between the stamp and the positions (names included)."""

    def __init__(self, first: bytes) -> None:
        m = _decode_joint_state(first)
        if m is None:
            m = JointState.deserialize(first)
        self.names = list(m.name)
        self.count = len(m.position)
        raw = bytes(first)
        self.length = len(raw)
        # the positions: the last 8 * count bytes before velocity's sequence header
        self.offset = self._position_offset(raw, m)
        self._prefix = np.frombuffer(raw, np.uint8)[12 : self.offset].copy()

    @staticmethod
    def _position_offset(raw: bytes, m: JointState) -> int:
        _, p = _cdr_string(raw, 12)
        p = _align(p, 4) + 4
        for _ in m.name:
            _, p = _cdr_string(raw, p)
        p = _align(p, 4) + 4
        return _align(p, 8) if len(m.position) else p

    def fits(self, block: np.ndarray) -> np.ndarray:
        """[k] bool: the row has this layout (its length, encoding, names and counts)."""
        if block.shape[1] != self.length:
            return np.zeros(len(block), bool)
        ok = (block[:, 12 : self.offset] == self._prefix).all(axis=1)
        return ok & (block[:, 0] == 0) & (block[:, 1] == 1)  # XCDR1 little-endian

    def read(self, block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """([k] int64 header stamps in ns, [k, count] positions) of fitting rows."""
        head = np.ascontiguousarray(block[:, 4:12]).view("<u4")
        sec = head[:, 0].view("<i4").astype(np.int64)
        stamps = sec * 1_000_000_000 + head[:, 1].astype(np.int64)
        end = self.offset + 8 * self.count
        pos = np.ascontiguousarray(block[:, self.offset : end]).view("<f8")
        return stamps, pos.reshape(len(block), self.count)


# ---------------------------------------------------------------- names, QoS, participant


def dds_topic(ros_topic: str) -> str:
    """`/PSM1/measured_js` -> `rt/PSM1/measured_js` (ROS 2's topic prefix)."""
    return TOPIC_PREFIX + ros_topic.lstrip("/")


def ros_qos() -> Qos:
    """ROS 2's default QoS profile: reliable, keep-last 10, volatile."""
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.History.KeepLast(10),
        Policy.Durability.Volatile,
    )


def parse_domain(spec: str, kind: str = "ros2") -> int:
    """`ros2` -> ROS_DOMAIN_ID or 0; `ros2:7` -> 7 (0..232)."""
    _, _, text = spec.partition(":")
    text = text or os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    try:
        domain = int(text)
    except ValueError:
        raise DdsError(f"--source {spec}: domain {text!r} is not an integer") from None
    if not 0 <= domain <= DOMAIN_MAX:
        raise DdsError(f"--source {spec}: domain {domain} outside 0..{DOMAIN_MAX}")
    return domain


def participant(domain: int) -> DomainParticipant:
    """A DDS participant on `domain`, localhost-only unless CYCLONEDDS_URI says otherwise."""
    os.environ.setdefault("CYCLONEDDS_URI", LOCALHOST_URI)
    try:
        return DomainParticipant(domain)
    except Exception as exc:  # cyclonedds raises DDSException with a return code
        raise DdsError(
            f"cannot start DDS on domain {domain} ({exc}); check CYCLONEDDS_URI"
        ) from None


# ---------------------------------------------------------------- conversions


def ros_time(ns: int) -> Time:
    """ns since the epoch -> builtin_interfaces/Time."""
    return Time(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def joint_state(ns: int, names: list[str], position: np.ndarray) -> JointState:
    """A sensor_msgs/JointState stamped `ns` (positions only, as CRTK measured_js)."""
    return JointState(Header(ros_time(ns)), list(names), [float(x) for x in position])


def pose_stamped(ns: int, T: np.ndarray, frame: str = "") -> PoseStamped:
    """A geometry_msgs/PoseStamped of a 4x4 pose (quaternion from the rotation)."""
    x, y, z, w = _quat(np.asarray(T)[:3, :3])
    p = Point(*(float(v) for v in np.asarray(T)[:3, 3]))
    return PoseStamped(Header(ros_time(ns), frame), Pose(p, Quaternion(x, y, z, w)))


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method; inverse of quat_matrix)."""
    tr = float(np.trace(R))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = s / 4
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    q[3] = (R[k, j] - R[j, k]) / s
    return q[0], q[1], q[2], q[3]
