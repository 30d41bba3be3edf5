# The fault-injection grid of the method's authors (DSN 2020, Raven II Block Transfer):
# each run combines one grasper-angle fault (a ramp of theta = 1e-3 rad per 1 kHz sample
# towards a target S' drawn uniformly in its range) and one Cartesian fault (a constant
# deviation of magnitude delta, split as delta/sqrt(3) over x, y, z of the arm's base frame,
# delta drawn uniformly in its range) on the transfer arm. Windows are fractions of the
# demonstration. Rows 1-2 of the published table pair specific windows; rows 3-4 say
# "either" for every column, so they take every window combination. 44 scenarios; 651 runs
# (the published count) spread evenly over 20 demonstrations by 2 subjects.
# Run: twin campaign scenarios/library/paper_grid.yaml --out DIR --workers 2
id: paper_grid
description: DSN 2020 grasper x Cartesian fault grid on Raven II Block Transfer
seed: 0
runs: 651
demos:
  simulate: {robot: raven2, subjects: 2, demos: 20, seed: 0, rate_hz: 1000}
anchors:
  gw_mid: &gw_mid {start: 0.55, end: 0.70}
  gw_late: &gw_late {start: 0.65, end: 0.90}
  cw_mid: &cw_mid {start: 0.50, end: 0.60}
  cw_late: &cw_late {start: 0.70, end: 0.90}
  small: &small {offset: [0.003, 0.006]}
  large: &large {offset: [0.006, 0.065]}
grid:
  - name: low S', mid-carry
    columns:
      grasper target S' (rad): 0.3-0.4, 0.5-0.6, 0.7-0.8
      grasper window: 0.55-0.70
      Cartesian deviation: 3-6 mm or 6-65 mm
      Cartesian window: 0.50-0.60
    product:
      - - {id: "g0.3-0.4@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.3, 0.4], theta: 0.001}}
        - {id: "g0.5-0.6@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.5, 0.6], theta: 0.001}}
        - {id: "g0.7-0.8@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.7, 0.8], theta: 0.001}}
      - - {id: "c3-6mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: *small}
        - {id: "c6-65mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: *large}
  - name: low S', release
    columns:
      grasper target S' (rad): 0.3-0.4, 0.5-0.6, 0.7-0.8
      grasper window: 0.65-0.90
      Cartesian deviation: either
      Cartesian window: 0.70-0.90
    product:
      - - {id: "g0.3-0.4@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [0.3, 0.4], theta: 0.001}}
        - {id: "g0.5-0.6@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [0.5, 0.6], theta: 0.001}}
        - {id: "g0.7-0.8@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [0.7, 0.8], theta: 0.001}}
      - - {id: "c3-6mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: *small}
        - {id: "c6-65mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: *large}
  - name: S' 0.9-1.0
    columns:
      grasper target S' (rad): 0.9-1.0
      grasper window: either
      Cartesian deviation: either
      Cartesian window: either
    product:
      - - {id: "g0.9-1.0@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.9, 1.0], theta: 0.001}}
        - {id: "g0.9-1.0@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [0.9, 1.0], theta: 0.001}}
      - &cart_all
        - {id: "c3-6mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: *small}
        - {id: "c6-65mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: *large}
        - {id: "c3-6mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: *small}
        - {id: "c6-65mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: *large}
  - name: S' 1.1-1.6
    columns:
      grasper target S' (rad): 1.1-1.2, 1.3-1.4, 1.5-1.6
      grasper window: either
      Cartesian deviation: either
      Cartesian window: either
    product:
      - - {id: "g1.1-1.2@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [1.1, 1.2], theta: 0.001}}
        - {id: "g1.1-1.2@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [1.1, 1.2], theta: 0.001}}
        - {id: "g1.3-1.4@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [1.3, 1.4], theta: 0.001}}
        - {id: "g1.3-1.4@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [1.3, 1.4], theta: 0.001}}
        - {id: "g1.5-1.6@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [1.5, 1.6], theta: 0.001}}
        - {id: "g1.5-1.6@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [1.5, 1.6], theta: 0.001}}
      - *cart_all
