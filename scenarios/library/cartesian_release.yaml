# A 30 mm Cartesian deviation along the world's x+y diagonal (horizontal) from the G11 onset
# for 1.5 s: the block is released beside the receptacle. Without `direction` the deviation
# is split equally, delta/sqrt(3) over x, y, z of the arm's base frame (the method's way).
id: cartesian_release
description: "tool pose deviated at release: expect a wrong-place drop"
faults:
  - id: deviation
    target: cartesian
    arm: transfer
    window: {at: G11, offset_ms: 0, duration_ms: 1500}
    value: {offset: 0.03}
    direction: [1, 1, 0]
    frame: world
