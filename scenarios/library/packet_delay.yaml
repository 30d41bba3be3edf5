# The stream lags by 100 ms for 2 s from 1 s into G5.
id: packet_delay
description: delayed joint-state packets
faults:
  - target: delay
    window: {at: G5, offset_ms: 1000, duration_ms: 2000}
    delay_ms: 100
