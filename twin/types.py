"""Core data types that flow through the pipeline: `Trajectory` (joints in) and `Kinematics`.

Both are columnar: one numpy array per quantity, one row per sample. A `Trajectory` is one
demonstration; `Kinematics` holds the 19 JIGSAWS variables per arm, the common feature space
where twin output (from joints) and JIGSAWS recordings (tool poses) meet.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from robots.errors import InputError

# Column layout of the 19 JIGSAWS kinematic variables (per arm).
POS = slice(0, 3)
ROT = slice(3, 12)  # rotation matrix, row-major
VEL = slice(12, 15)
OMEGA = slice(15, 18)
GRIP = 18
N_KIN = 19
KIN_NAMES = (
    ["x", "y", "z"]
    + [f"R{i}{j}" for i in range(1, 4) for j in range(1, 4)]
    + ["vx", "vy", "vz", "wx", "wy", "wz", "grasper"]
)


# The per-frame label arrays of a Trajectory (each optional, one row per sample).
LABELS = ("gesture", "erroneous", "fault", "error_onset", "fault_active", "unsafe")


class TwinInputError(InputError):
    """Input the twin cannot use: wrong joint count, non-finite values, time not increasing.

    The message names the arm and the sample index.
    """


@dataclass(frozen=True)
class ArmJoints:
    """One arm's joint stream: `q` [N, nq] in the robot's own convention, `jaw` [N] (rad).

    `jaw_known` False: the recording has no jaw measurement (e.g. a dVRK bag without a jaw
    topic); `jaw` then holds a placeholder (0.0) and jaw rules and jaw features must skip it.
    """

    robot: str
    q: np.ndarray
    jaw: np.ndarray
    jaw_known: bool = True


@dataclass(frozen=True)
class Trajectory:
    """One demonstration: timestamps, per-arm joint streams, per-frame labels, metadata.

    Labels are optional: `gesture` ("" = unlabelled), `erroneous`, `fault` (active fault id or
    ""), `error_onset` (the time the error of the erroneous gesture occurs, NaN elsewhere), and
    the causal truth (docs/alarms.md): `fault_active` (an injected fault is active) and `unsafe`
    (from the onset of the fault that leads to an error until the error's gesture ends).
    """

    t: np.ndarray
    arms: Mapping[str, ArmJoints]
    gesture: np.ndarray | None = None
    erroneous: np.ndarray | None = None
    fault: np.ndarray | None = None
    error_onset: np.ndarray | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)
    fault_active: np.ndarray | None = None  # after meta: positional construction keeps working
    unsafe: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        for arm, a in self.arms.items():
            if a.q.ndim != 2 or a.q.shape[0] != n or a.jaw.shape != (n,):
                raise TwinInputError(
                    f"arm {arm!r}: q {a.q.shape} / jaw {a.jaw.shape} do not match {n} samples"
                )
        for name in LABELS:
            v = getattr(self, name)
            if v is not None and len(v) != n:
                raise TwinInputError(f"label {name!r} has {len(v)} rows for {n} samples")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def rate_hz(self) -> float:
        """Nominal sample rate: meta['rate_hz'] when given, else from the median step."""
        if "rate_hz" in self.meta:
            return float(self.meta["rate_hz"])
        return float(1.0 / np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def robots(self) -> dict[str, str]:
        """Robot model name per arm."""
        return {arm: a.robot for arm, a in self.arms.items()}

    def with_labels(self, **labels: Any) -> Trajectory:
        """A copy with some labels (or meta) replaced."""
        return replace(self, **labels)

    def slice(self, start: int, stop: int) -> Trajectory:
        """Samples start..stop-1 as a new Trajectory (labels and meta kept)."""
        s = np.s_[start:stop]
        arms = {k: ArmJoints(a.robot, a.q[s], a.jaw[s], a.jaw_known) for k, a in self.arms.items()}
        cut = {n: (None if getattr(self, n) is None else getattr(self, n)[s]) for n in LABELS}
        return Trajectory(self.t[s], arms, meta=dict(self.meta), **cut)


@dataclass(frozen=True)
class Kinematics:
    """Per-arm [N, 19] JIGSAWS-ordered variables on timestamps `t` [N]."""

    t: np.ndarray
    arms: Mapping[str, np.ndarray]

    def __post_init__(self) -> None:
        for arm, k in self.arms.items():
            if k.shape != (len(self.t), N_KIN):
                raise TwinInputError(
                    f"arm {arm!r}: kinematics {k.shape}, expected ({len(self.t)}, {N_KIN})"
                )

    def __len__(self) -> int:
        return len(self.t)

    def position(self, arm: str) -> np.ndarray:
        return self.arms[arm][:, POS]

    def rotation(self, arm: str) -> np.ndarray:
        """[N, 3, 3] rotation matrices."""
        return self.arms[arm][:, ROT].reshape(-1, 3, 3)

    def grasper(self, arm: str) -> np.ndarray:
        return self.arms[arm][:, GRIP]
