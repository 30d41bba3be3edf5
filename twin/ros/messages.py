"""ROS message definitions and topic names the ROS-bag importer knows (no ROS install needed).

The project ships the .msg texts of the types that are not in the standard ROS type stores
(twin/ros/msgs/): crtk_msgs' OperatingState (and its older name operating_state) and every
published version of Raven II's raven_2/raven_state (one file per distinct layout, named after
its repository and era, citing repository and commit). They are registered into rosbags type
stores for bags that do not embed their definitions (ROS 2 bags recorded without them); ROS 1
bags always embed theirs. The alias table maps dVRK 1.x topic names onto the CRTK (dVRK 2.x) ones.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MSG_DIR = Path(__file__).parent / "msgs"

# CRTK topic (under /<ARM>/) -> dVRK 1.x names for the same data.
DVRK_ALIASES: dict[str, tuple[str, ...]] = {
    "measured_js": ("state_joint_current",),
    "jaw/measured_js": ("state_jaw_current",),
    "setpoint_js": ("state_joint_desired",),
    "jaw/setpoint_js": ("state_jaw_desired",),
    "measured_cp": ("position_cartesian_current",),
    "setpoint_cp": ("position_cartesian_desired",),
    "operating_state": (),
}
DVRK_TEXT_TOPICS = ("error", "warning", "status")
RAVEN_TOPIC = "ravenstate"
RAVEN_TYPE = "raven_2/msg/raven_state"
# twin/ros/msgs/raven_2/raven_state_<variant>.msg; each layout has its own size, so a bag
# without definitions decodes with the one variant whose size fits (tried in this order).
RAVEN_VARIANTS = (
    "uw_kinetic",  # uw-biorobotics/raven2, Kinetic branch (HEAD)
    "uva",  # UVA-DSA/raven2_sim
    "csl_2015_12_01",  # CSLDepend/raven2_sim versions, newest first
    "csl_2015_11_18",
    "csl_2015_11_10",
    "csl_2015_10_22",
    "csl_2015_10_07",
    "uw_initial",  # uw-biorobotics/raven2's first; CSLDepend/raven2_sim before 2015-10
)
CRTK_TYPES = {
    "crtk_msgs/msg/OperatingState": "OperatingState.msg",
    "crtk_msgs/msg/operating_state": "operating_state.msg",
}


def msg_text(package: str, filename: str) -> str:
    """The shipped .msg text of one message type."""
    return (MSG_DIR / package / filename).read_text()


def ros2_name(msgtype: str) -> str:
    """`pkg/Type` (ROS 1) and `pkg/msg/Type` (ROS 2) names as the ROS 2 form rosbags uses."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[-1]}" if len(parts) == 2 else msgtype


def _custom_types(raven_variant: str) -> dict:
    types: dict = {}
    for name, filename in CRTK_TYPES.items():
        types.update(get_types_from_msg(msg_text("crtk_msgs", filename), name))
    raven = msg_text("raven_2", f"raven_state_{raven_variant}.msg")
    types.update(get_types_from_msg(raven, RAVEN_TYPE))
    return types


@cache
def typestore(ros: int, raven_variant: str = RAVEN_VARIANTS[0]) -> Typestore:
    """A type store with the standard types of ROS 1 Noetic or ROS 2 Humble plus the shipped
    crtk_msgs and raven_2 types (one raven_state variant: they share one type name)."""
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    store.register(_custom_types(raven_variant))
    return store


def crtk_topic(namespace: str, crtk: str, names: set[str]) -> str | None:
    """The topic of one CRTK quantity of an arm in a bag, under its 2.x or 1.x name."""
    for name in (crtk, *DVRK_ALIASES.get(crtk, ())):
        for prefix in (f"/{namespace}/", f"/dvrk/{namespace}/"):
            if prefix + name in names:
                return prefix + name
    return None


def dvrk_namespaces(names: set[str]) -> list[str]:
    """Arm namespaces with a joint topic (e.g. PSM1, PSM2), in sorted order."""
    found = set()
    for topic in names:
        for suffix in ("/measured_js", "/state_joint_current"):
            if topic.endswith(suffix) and not topic.endswith("/jaw" + suffix):
                parts = topic[: -len(suffix)].strip("/").split("/")
                if parts and parts[-1] and parts[-1] not in ("jaw", "local"):
                    found.add(parts[-1])
    return sorted(found)
