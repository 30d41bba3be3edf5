# A second campaign for generalisation: faults the paper grid (paper_grid.yaml)
# lacks, on demonstrations it never saw (simulate seed 1, not 0). Train on the paper grid,
# test here, report separately. Every window is gesture-relative ({at: G<n>, offset_ms,
# duration_ms}); every scenario is one fault on the transfer arm (packet faults: all arms),
# run on every demonstration: 16 scenarios x 10 demonstrations = 160 runs. Some are meant to be
# harmless (a small opening while carrying, a small deviation at release), so the campaign
# also measures alarms on benign faults.
# Run: twin campaign scenarios/library/generalisation.yaml --out DIR --workers 2
id: generalisation
description: gesture-relative grasper, joint-offset, release-deviation and packet faults
seed: 12
demos:
  simulate: {robot: raven2, subjects: 2, demos: 10, seed: 1, rate_hz: 1000}
grid:
  - name: grasper, gesture-relative
    columns: {fault: grasper angle, window: gesture-relative}
    product:
      - - {id: "g-open@G6+0.5s", target: grasper_angle, arm: transfer,
           window: {at: G6, offset_ms: 500, duration_ms: 2000}, value: {ramp: [1.1, 1.4], theta: 0.001}}
        - {id: "g-open@G5+1s", target: grasper_angle, arm: transfer,
           window: {at: G5, offset_ms: 1000, duration_ms: 2500}, value: {ramp: [1.1, 1.4], theta: 0.002}}
        - {id: "g-mild@G5+1s", target: grasper_angle, arm: transfer,
           window: {at: G5, offset_ms: 1000, duration_ms: 2500}, value: {ramp: [0.45, 0.6], theta: 0.001}}
        - {id: "g-stuck@G11", target: grasper_angle, arm: transfer,
           window: {at: G11, offset_ms: 0, duration_ms: 3000}, value: {jump: [0.2, 0.35]}}
  - name: joint offsets
    columns: {fault: joint offset, window: gesture-relative}
    product:
      - - {id: "j-wrist@G5+0.8s", target: "joint:wrist", arm: transfer,
           window: {at: G5, offset_ms: 800, duration_ms: 1000}, value: {offset: [0.15, 0.35]}}
        - {id: "j-elbow@G5+0.5s", target: "joint:elbow", arm: transfer,
           window: {at: G5, offset_ms: 500, duration_ms: 1500}, value: {offset: [0.03, 0.08]}}
        - {id: "j-shoulder@G11", target: "joint:shoulder", arm: transfer,
           window: {at: G11, offset_ms: 0, duration_ms: 1500}, value: {offset: [0.08, 0.16]}}
        - {id: "j-insertion@G11", target: "joint:insertion", arm: transfer,
           window: {at: G11, offset_ms: 0, duration_ms: 1500}, value: {offset: [0.025, 0.045]}}
  - name: Cartesian deviation at release
    columns: {fault: Cartesian offset (world), window: "G11 onset, 1.5 s"}
    product:
      - - {id: "c-release-x", target: cartesian, arm: transfer, direction: [1, 0, 0], frame: world,
           window: {at: G11, offset_ms: 0, duration_ms: 1500}, value: {offset: [0.015, 0.04]}}
        - {id: "c-release-y", target: cartesian, arm: transfer, direction: [0, 1, 0], frame: world,
           window: {at: G11, offset_ms: 0, duration_ms: 1500}, value: {offset: [0.015, 0.04]}}
        - {id: "c-release-small", target: cartesian, arm: transfer, direction: [1, 1, 0],
           frame: world, window: {at: G11, offset_ms: 0, duration_ms: 1500},
           value: {offset: [0.003, 0.008]}}
  - name: packets
    columns: {fault: packet freeze / drop / delay, window: gesture-relative}
    product:
      - - {id: "freeze@G5+1s", target: freeze, window: {at: G5, offset_ms: 1000, duration_ms: 800}}
        - {id: "freeze@G11-0.2s", target: freeze,
           window: {at: G11, offset_ms: -200, duration_ms: 2500}}
        - {id: "drop@G5+0.5s", target: drop, probability: 0.9,
           window: {at: G5, offset_ms: 500, duration_ms: 1500}}
        - {id: "drop@G11", target: drop, probability: 0.5,
           window: {at: G11, offset_ms: 0, duration_ms: 1000}}
        - {id: "delay@G11", target: delay, delay_ms: 150,
           window: {at: G11, offset_ms: 0, duration_ms: 2000}}
