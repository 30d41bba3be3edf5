"""The monitor's data types: its configuration, one input sample, the per-sample output, the
offline run, and the model clock (`tick_mask`). `monitors.monitor` and `monitors.trace` share
them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from monitors.alarms.fusion import Alarm, check_setup
from monitors.context.classifier_inputs import FeatureConfig

TICK_EPS = 1e-9  # keeps t = k / rate exactly on tick k despite float rounding


@dataclass
class MonitorConfig:
    """Everything that shapes a monitor, saved in monitor.json."""

    setup: str = "hybrid"
    robots: dict[str, str] | None = None  # arm -> robot; None = kinematics-level input
    arms: tuple[str, ...] = ("left", "right")
    input_rate_hz: float = 1000.0
    model_rate_hz: float = 50.0
    features: dict = field(default_factory=lambda: FeatureConfig().to_dict())
    detector_groups: str = "CRGV"
    gestures: tuple[str, ...] = ()
    use_prior: bool = True

    def __post_init__(self) -> None:
        check_setup(self.setup)
        self.arms = tuple(self.arms)
        self.gestures = tuple(self.gestures)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["arms"], d["gestures"] = list(self.arms), list(self.gestures)
        return d


@dataclass
class Sample:
    """One input sample: joints (joint-level logs) or the 19 variables per arm (JIGSAWS)."""

    t: float
    q: dict[str, np.ndarray] | None = None
    jaw: dict[str, float] | None = None
    kin: dict[str, np.ndarray] | None = None
    gesture_truth: str = ""  # used by the perfect-boundaries setup only
    # real recordings (docs/rosbag.md): the robot's own tool pose (4x4) and joint setpoints
    # per arm, and the arms whose jaw is unknown (their jaw rules are skipped)
    pose: dict[str, np.ndarray] | None = None
    setpoint: dict[str, np.ndarray] | None = None
    jaw_unknown: tuple[str, ...] = ()


@dataclass
class MonitorOutput:
    """What the monitor says about one sample."""

    t: float
    tick: bool
    gesture: str
    posterior: np.ndarray | None
    p_unsafe: float
    violations: list  # envelope Verdicts violated at this sample
    alarm: bool
    new_alarms: list[Alarm]
    kin: dict[str, np.ndarray]
    # the model clock ticked here (the tick's inputs are this sample's); `tick` says where
    # its result is handed over (the same sample when ticks run inline: monitors.ticks)
    model_tick: bool = False


@dataclass
class MonitorRun:
    """The offline result over a stream (per input sample unless said otherwise)."""

    t: np.ndarray
    tick: np.ndarray
    gesture: np.ndarray  # the gesture the monitor acted on (estimate, or truth if perfect)
    gesture_estimated: np.ndarray
    posterior: np.ndarray | None  # [n_ticks, C]
    p_unsafe: np.ndarray
    envelope: np.ndarray  # any rule violated
    alarm: np.ndarray
    alarms: list[Alarm]
    compute_s: float = 0.0


def tick_mask(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """The model clock: True where floor((t - t0) * rate) advances (and at sample 0)."""
    if len(t) == 0:
        return np.zeros(0, dtype=bool)
    k = np.floor((np.asarray(t) - t[0]) * rate_hz + TICK_EPS)
    return np.concatenate([[True], np.diff(k) > 0])
