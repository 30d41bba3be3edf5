# The method's grasper fault in the carrying gesture: 200 ms into G5 the transfer arm's
# grasper opens towards S' (drawn in 1.1-1.3 rad) by 1e-3 rad per 1 kHz sample, for 2 s.
id: grasper_g5
description: "grasper opens during G5 (carrying): expect a block-drop"
faults:
  - id: grasper
    target: grasper_angle
    arm: transfer
    window: {at: G5, offset_ms: 200, duration_ms: 2000}
    value: {ramp: [1.1, 1.3], theta: 0.001}
