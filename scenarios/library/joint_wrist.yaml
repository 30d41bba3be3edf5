# The wrist joint of the transfer arm jumps by 0.25 rad for 0.8 s during the carry.
id: joint_wrist
description: wrist joint offset during G5
faults:
  - id: wrist
    target: joint:wrist
    arm: transfer
    window: {at: G5, offset_ms: 500, duration_ms: 800}
    value: {offset: 0.25}
