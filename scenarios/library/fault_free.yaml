# Fault-free demonstrations only (an empty grid): 48 Raven II Block Transfer demonstrations by
# 2 simulated subjects on their own seed (2; the paper grid uses 0, generalisation.yaml 1),
# for measuring low false-alarm rates: at 0.2 alarms per minute a rate needs many fault-free
# minutes (48 x ~25 s = ~20 min; 0 alarms there bound the rate at 0.15 / min, 95 % upper).
# Written to DIR/demos/*.mcap; keep them out of training.
# Run: twin campaign scenarios/library/fault_free.yaml --out DIR --workers 2
id: fault_free
description: 48 fault-free demonstrations for false-alarm rates (no faults)
seed: 0
demos:
  simulate: {robot: raven2, subjects: 2, demos: 48, seed: 2, rate_hz: 1000}
grid: []
