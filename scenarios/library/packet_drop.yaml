# Half the joint-state packets lost (removed from the stream) from 40 % to 45 % of the run.
id: packet_drop
description: packet loss on the joint-state stream
faults:
  - target: drop
    window: {start: 0.40, end: 0.45}
    probability: 0.5
