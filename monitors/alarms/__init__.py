"""Alarms: the envelope and the learned detector fused into debounced alarm events.

fusion.py  Fusion / FusionStream, Alarm events, the setups (envelope, learned, hybrid, ...)
policy.py  AlarmPolicy: per-gesture levels budgeted on false alarms, hysteresis, min duration
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "fusion": ["Alarm", "Fusion", "FusionStream", "SetupError", "check_setup"],
        "policy": ["AlarmPolicy"],
    },
)
