# Gaussian noise (sigma 5 mrad or mm per joint, 20 mrad on the jaw) on the transfer arm in G6.
id: packet_noise
description: noisy joint readings while lifting
faults:
  - target: noise
    arm: transfer
    window: {at: G6}
    sigma: 0.005
    sigma_jaw: 0.02
