"""A rospy node (Debian's /usr/bin/python3) that subscribes to /twin/alarm and /twin/status
(std_msgs/String JSON) and appends every message, one JSON line each, to OUT: the lab's
safety node in tests/test_ros1.py. Runs until SIGINT/SIGTERM.

    python3 listen.py OUT
"""

import json
import sys

import rospy
from std_msgs.msg import String


def main() -> None:
    out = open(sys.argv[1], "a", buffering=1)

    def on(topic):
        def cb(msg):
            out.write(json.dumps({"topic": topic, "msg": json.loads(msg.data)}) + "\n")

        return cb

    rospy.init_node("twin_guard", anonymous=True)
    rospy.Subscriber("/twin/alarm", String, on("/twin/alarm"), queue_size=1000)
    rospy.Subscriber("/twin/status", String, on("/twin/status"), queue_size=1000)
    print("listening", flush=True)
    rospy.spin()


if __name__ == "__main__":
    main()
