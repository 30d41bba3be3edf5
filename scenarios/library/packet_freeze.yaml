# Stale repeats: the last joint state before the window is repeated for 0.5 s (absolute time).
id: packet_freeze
description: frozen joint-state stream
faults:
  - target: freeze
    window: {start_s: 8.0, end_s: 8.5}
