"""Core data types that flow through the pipeline: `Trajectory` (joints in) and `Kinematics`.

Both are columnar: one numpy array per quantity, one row per sample. A `Trajectory` is one
demonstration; `Kinematics` holds the 19 JIGSAWS variables per arm, the common feature space
where twin output (from joints) and JIGSAWS recordings (tool poses) meet.

The label vocabulary shared by every layer lives here too: the column layout of the 19
variables, `gesture_array` (gesture labels as a numpy array that never truncates a name),
`gesture_key` (the one gesture sort order: G1 < G2 < ... < G15 < other names), `runs`
(run-length segments of label arrays) and `changes` (where a per-frame value changes).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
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
LABEL_NAMES = ("gesture", "erroneous", "fault", "error_onset", "fault_active", "unsafe")


def gesture_key(g: str) -> tuple[int, str]:
    """Sort key of gesture names: G1, G2, ..., G15 by number, then any other name."""
    return (int(g[1:]), g) if g[:1] == "G" and g[1:].isdigit() else (10**6, g)


def sorted_gestures(names: Iterable[str]) -> list[str]:
    """Distinct non-empty gesture names in `gesture_key` order."""
    return sorted({str(g) for g in names if str(g)}, key=gesture_key)


def gesture_array(values: Iterable[str] | np.ndarray | None, n: int | None = None) -> np.ndarray:
    """Gesture labels as a numpy str array wide enough for every name (never truncates);
    None gives n unlabelled ("") frames."""
    if values is None:
        return np.full(n or 0, "", dtype="<U1")
    a = np.asarray(values if isinstance(values, np.ndarray) else list(values))
    if a.dtype.kind == "U":
        return a.copy()
    return a.astype(str)


def runs(labels: Sequence | np.ndarray, *more: Sequence | np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (end exclusive) of the runs of equal consecutive values; with
    `more` label arrays of the same length, a run ends where any of them changes."""
    a = np.asarray(labels)
    if len(a) == 0:
        return []
    cut = a[1:] != a[:-1]
    for b in more:
        b = np.asarray(b)
        cut = cut | (b[1:] != b[:-1])
    change = np.flatnonzero(cut) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(a)]])
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def changes(values: Sequence) -> list[int]:
    """Indices where a per-frame value starts or changes (0 included when there is a frame);
    values may be any comparable objects (tuples, dicts), not only array elements."""
    return [i for i in range(len(values)) if i == 0 or values[i] != values[i - 1]]


def true_runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the True runs of a flag array (end exclusive)."""
    d = np.diff(np.concatenate([[0], np.asarray(flags).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


class TwinInputError(InputError):
    """Input the twin cannot use: wrong joint count, non-finite values, time not increasing.

    The message names the arm and the sample index.
    """


@dataclass(frozen=True)
class ArmJoints:
    """One arm's joint stream: `q` [N, nq] in the robot's own convention, `jaw` [N] (rad).

    `jaw_known` False: the recording has no jaw measurement (e.g. a dVRK bag without a jaw
    topic); `jaw` then holds a placeholder (0.0) and jaw rules and jaw features must skip it.
    Optional robot data of real recordings (docs/rosbag.md), NaN where the sample has none:
    `measured_pose` [N, 4, 4] the robot's own tool pose (in its base frame), `setpoint_q`
    [N, nq] its joint setpoints.
    """

    robot: str
    q: np.ndarray
    jaw: np.ndarray
    jaw_known: bool = True
    measured_pose: np.ndarray | None = None
    setpoint_q: np.ndarray | None = None

    def take(self, index: Any) -> ArmJoints:
        """The samples at `index` (a slice, mask or indices), every per-sample field cut."""
        cut = {
            n: (None if getattr(self, n) is None else getattr(self, n)[index])
            for n in ("q", "jaw", "measured_pose", "setpoint_q")
        }
        return replace(self, **cut)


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
            for name, shape in (("measured_pose", (n, 4, 4)), ("setpoint_q", a.q.shape)):
                x = getattr(a, name)
                if x is not None and x.shape != shape:
                    raise TwinInputError(f"arm {arm!r}: {name} {x.shape}, expected {shape}")
        for name in LABEL_NAMES:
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
        arms = {k: a.take(s) for k, a in self.arms.items()}
        cut = {n: (None if getattr(self, n) is None else getattr(self, n)[s]) for n in LABEL_NAMES}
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
