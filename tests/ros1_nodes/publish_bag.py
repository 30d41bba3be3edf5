"""A rospy node (Debian's /usr/bin/python3, not the project's venv) that plays a ROS 1 bag as
the robot would: every topic with the bag's own message classes, paced at the recorded
stamps, after a subscriber has connected to every topic. Used by tests/test_ros1.py.

    python3 publish_bag.py BAG [--wait S]
"""

import sys
import time

import rosbag
import rospy


def main() -> None:
    path, wait = (
        sys.argv[1],
        float(sys.argv[sys.argv.index("--wait") + 1]) if "--wait" in sys.argv else 30.0,
    )
    rospy.init_node("bag_robot", anonymous=True, disable_signals=False)
    bag = rosbag.Bag(path)
    msgs = [(topic, msg, t) for topic, msg, t in bag.read_messages()]
    pubs = {}
    for topic, msg, _ in msgs:
        if topic not in pubs:
            pubs[topic] = rospy.Publisher(topic, type(msg), queue_size=None)
    end = time.monotonic() + wait
    while time.monotonic() < end and not all(p.get_num_connections() for p in pubs.values()):
        time.sleep(0.02)
    print("subscribers:", {t: p.get_num_connections() for t, p in pubs.items()}, flush=True)
    t0, wall0 = msgs[0][2].to_sec(), time.perf_counter()
    sent = 0
    for topic, msg, t in msgs:
        if rospy.is_shutdown():
            break
        ahead = wall0 + (t.to_sec() - t0) - time.perf_counter()
        if ahead > 0:
            time.sleep(ahead)
        pubs[topic].publish(msg)
        sent += 1
    print(f"sent {sent} of {len(msgs)}", flush=True)
    time.sleep(0.5)


if __name__ == "__main__":
    main()
