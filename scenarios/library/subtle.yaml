# Subtle faults: slow drifts and creeps that stay inside the robot's velocity and acceleration
# limits, so no jump, speed or range rule of the envelope sees them at once. What they cause
# is decided by the consequence model (scenarios/consequence.py, docs/campaign.md): a drift
# that carries the release more than the receptacle radius (15 mm) from its axis is a
# wrong-place drop, one that drives the carried block into the table a table collision, a jaw
# that creeps past the demonstration's drop threshold while carrying a block-drop; the small
# ones are meant to be harmless. Demonstrations no other campaign saw (simulate seed 3; the
# paper grid uses 0, generalisation 1, fault_free 2): 8 scenarios x 10 demonstrations = 80 runs.
# Run: twin campaign scenarios/library/subtle.yaml --out DIR --workers 2
id: subtle
description: slow Cartesian drifts, jaw creep and a slow joint offset (context-dependent faults)
seed: 21
demos:
  simulate: {robot: raven2, subjects: 2, demos: 10, seed: 3, rate_hz: 1000}
grid:
  - name: drift into the release
    columns: {fault: Cartesian drift (world) at 10 mm/s, window: "3 s before G11 to its end"}
    product:
      - - {id: "drift-x@G11-3s", target: cartesian, arm: transfer, direction: [1, 0, 0], frame: world,
           window: {at: G11, offset_ms: -3000}, value: {ramp: [0.018, 0.035], theta: 0.00001}}
        - {id: "drift-y@G11-3s", target: cartesian, arm: transfer, direction: [0, 1, 0], frame: world,
           window: {at: G11, offset_ms: -3000}, value: {ramp: [0.018, 0.035], theta: 0.00001}}
        - {id: "drift-small@G11-3s", target: cartesian, arm: transfer, direction: [1, 1, 0],
           frame: world, window: {at: G11, offset_ms: -3000},
           value: {ramp: [0.004, 0.010], theta: 0.000005}}
  - name: drift down while carrying
    columns: {fault: "Cartesian drift (world, down) at 10 mm/s", window: "G5 + 0.5 s, 8 s"}
    product:
      - - {id: "drift-down@G5+0.5s", target: cartesian, arm: transfer, direction: [0, 0, -1],
           frame: world, window: {at: G5, offset_ms: 500, duration_ms: 8000},
           value: {ramp: [0.030, 0.050], theta: 0.00001}}
  - name: jaw creep while carrying
    columns: {fault: grasper angle creep, window: "G5 + 0.5 s to its end"}
    product:
      - - {id: "creep@G5+0.5s", target: grasper_angle, arm: transfer,
           window: {at: G5, offset_ms: 500}, value: {ramp: [1.0, 1.3], theta: 0.0002}}
        - {id: "creep-mild@G5+0.5s", target: grasper_angle, arm: transfer,
           window: {at: G5, offset_ms: 500}, value: {ramp: [0.35, 0.5], theta: 0.0001}}
  - name: slow joint offset
    columns: {fault: joint offset creep, window: "G5 + 0.5 s, 20 s"}
    product:
      - - {id: "shoulder-creep@G5+0.5s", target: "joint:shoulder", arm: transfer,
           window: {at: G5, offset_ms: 500, duration_ms: 20000}, value: {ramp: [0.12, 0.22], theta: 0.00002}}
        - {id: "elbow-creep@G5+0.5s", target: "joint:elbow", arm: transfer,
           window: {at: G5, offset_ms: 500, duration_ms: 20000}, value: {ramp: [0.10, 0.20], theta: 0.00002}}
