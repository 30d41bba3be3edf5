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
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, sequence, uint32
from cyclonedds.util import duration

from robots.errors import InputError
from twin.rosbag_io import _stamp as stamp_ns  # noqa: F401 - the bag importer's header stamp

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
