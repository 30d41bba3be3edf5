# The small campaign `twin demo` runs: 6 fault-free Raven II Block Transfer demonstrations by
# 2 subjects at 1 kHz and 24 injected runs, a few of each kind of the paper grid
# (paper_grid.yaml): grasper faults that drop the block while carrying, that keep the jaw
# from opening at release, and that stay harmless, each with a Cartesian deviation.
id: demo_campaign
description: small grasper x Cartesian campaign for the end-to-end demo
seed: 0
runs: 24
demos:
  simulate: {robot: raven2, subjects: 2, demos: 6, seed: 0, rate_hz: 1000}
anchors:
  gw_mid: &gw_mid {start: 0.55, end: 0.70}
  gw_late: &gw_late {start: 0.65, end: 0.90}
  cw_mid: &cw_mid {start: 0.50, end: 0.60}
  cw_late: &cw_late {start: 0.70, end: 0.90}
grid:
  - name: block-drop while carrying
    columns: {grasper target S' (rad): 1.1-1.6, grasper window: 0.55-0.70}
    product:
      - - {id: "g1.1-1.6@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [1.1, 1.6], theta: 0.001}}
      - - {id: "c3-6mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: {offset: [0.003, 0.006]}}
  - name: dropoff failure at release
    columns: {grasper target S' (rad): 0.3-0.8, grasper window: 0.65-0.90}
    product:
      - - {id: "g0.3-0.8@0.65", target: grasper_angle, arm: transfer, window: *gw_late, value: {ramp: [0.3, 0.8], theta: 0.001}}
      - - {id: "c3-6mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: {offset: [0.003, 0.006]}}
  - name: harmless mid-carry fault
    columns: {grasper target S' (rad): 0.3-0.6, grasper window: 0.55-0.70}
    product:
      - - {id: "g0.3-0.6@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.3, 0.6], theta: 0.001}}
      - - {id: "c6-65mm@0.50", target: cartesian, arm: transfer, window: *cw_mid, value: {offset: [0.006, 0.065]}}
  - name: S' 0.9-1.0 either way
    columns: {grasper target S' (rad): 0.9-1.0, grasper window: 0.55-0.70}
    product:
      - - {id: "g0.9-1.0@0.55", target: grasper_angle, arm: transfer, window: *gw_mid, value: {ramp: [0.9, 1.0], theta: 0.001}}
      - - {id: "c6-65mm@0.70", target: cartesian, arm: transfer, window: *cw_late, value: {offset: [0.006, 0.065]}}
