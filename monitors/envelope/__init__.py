"""The kinematic safety envelope: named rules on every input sample, learned per-gesture
bounds, and the robot checks of real recordings (its own pose and setpoints against the twin).

envelope.py      Envelope (fit / run / stream)
rules.py         rule names, EnvelopeConfig, Verdict, the result types
kernel.py        the compiled per-sample rule values and bound checks
stream.py        EnvelopeStream, one sample at a time
robot_checks.py  pose_consistency and tracking_error of a real robot (ROS bags, live)
robot_rows.py    those checks as envelope rows
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "envelope": ["Envelope"],
        "rules": ["EnvelopeConfig", "EnvelopeError", "EnvelopeResult", "Verdict"],
        "stream": ["EnvelopeStream"],
        "robot_checks": ["PoseConsistency", "TrackingError"],
    },
)
