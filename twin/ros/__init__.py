"""ROS at the edge: bags of real arms, ROS 2 on the wire (DDS), CRTK conversions.

bag.py          read_bag: dVRK CRTK topics and Raven II ravenstate -> Trajectory
bag_io.py       bag access: open, decode, pair, name joints
bag_check.py    length fields checked before rosbags reads a bag
messages.py     message definitions (msgs/) and topic names, no ROS install needed
dds.py          ROS 2 types, names and QoS on cyclonedds
ros2_client.py  the live CRTK subscriber, the pairing of topics, the JSON publishers
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "bag": ["BagRecording", "read_bag"],
        "bag_io": ["BagError"],
        "dds": ["DdsError"],
        "ros2_client": ["CrtkSubscriber", "Pairer"],
    },
)
