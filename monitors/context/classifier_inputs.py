"""Per-frame features for the context estimator, computed in one place for training and use.

The input is the twin's common feature space (`twin.types.Kinematics`: 19 JIGSAWS variables
per arm) plus, optionally, joint positions. Every feature depends only on the current and
earlier samples (causal), so the batch function `features()` and the streaming
`FeatureStream.step()` give the same numbers. `feature_names(config)` lists the columns.

Derived features (option `derived`): tool speed and angular speed norms per arm, the
position relative to the arm's first sample (`relative_to_start`: removes the set-up offset
between trials) and the left-minus-right tool vector with its length.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit

from robots.errors import InputError
from twin.types import KIN_NAMES, N_KIN, OMEGA, POS, VEL, Kinematics


class FeatureError(InputError):
    """Input the feature function cannot use: a missing arm, wrong widths, non-finite values."""


@dataclass(frozen=True)
class FeatureConfig:
    """Which features to compute. `joints` = joint count per arm to append (0 = none)."""

    arms: tuple[str, ...] = ("left", "right")
    derived: bool = True
    relative_to_start: bool = True
    joints: int = 0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["arms"] = list(self.arms)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FeatureConfig:
        d = dict(d)
        d["arms"] = tuple(d.get("arms", ("left", "right")))
        return cls(**d)


def feature_names(config: FeatureConfig | None = None) -> list[str]:
    """Column names of `features(..., config)`, in order."""
    c = config or FeatureConfig()
    names: list[str] = []
    for arm in c.arms:
        names += [f"{arm}.{n}" for n in KIN_NAMES]
        if c.derived:
            names += [f"{arm}.speed", f"{arm}.ang_speed"]
            if c.relative_to_start:
                names += [f"{arm}.dx0", f"{arm}.dy0", f"{arm}.dz0"]
        names += [f"{arm}.q{j + 1}" for j in range(c.joints)]
    if c.derived and len(c.arms) == 2:
        a, b = c.arms
        names += [f"{a}-{b}.dx", f"{a}-{b}.dy", f"{a}-{b}.dz", f"{a}-{b}.dist"]
    return names


def _arm_block(
    k: np.ndarray, origin: np.ndarray, c: FeatureConfig, q: np.ndarray | None
) -> list[np.ndarray]:
    """Feature columns of one arm; `k` [N, 19], `origin` [3] = the arm's first position."""
    cols = [k]
    if c.derived:
        cols.append(np.linalg.norm(k[:, VEL], axis=1, keepdims=True))
        cols.append(np.linalg.norm(k[:, OMEGA], axis=1, keepdims=True))
        if c.relative_to_start:
            cols.append(k[:, POS] - origin)
    if c.joints:
        cols.append(q[:, : c.joints])
    return cols


def _check(
    kin: Mapping[str, np.ndarray], joints: Mapping[str, np.ndarray] | None, c: FeatureConfig
) -> None:
    for arm in c.arms:
        if arm not in kin:
            raise FeatureError(f"kinematics lack arm {arm!r} (have {sorted(kin)})")
        if kin[arm].shape[-1] != N_KIN:
            raise FeatureError(f"arm {arm!r}: {kin[arm].shape[-1]} variables, expected {N_KIN}")
        if c.joints:
            if joints is None or arm not in joints:
                raise FeatureError(f"config asks for {c.joints} joints but arm {arm!r} has none")
            if joints[arm].shape[-1] < c.joints:
                raise FeatureError(
                    f"arm {arm!r}: {joints[arm].shape[-1]} joints, config asks for {c.joints}"
                )


def features(
    kin: Kinematics,
    config: FeatureConfig | None = None,
    joints: Mapping[str, np.ndarray] | None = None,
) -> np.ndarray:
    """[N, F] float32 features of a whole trial (F = len(feature_names(config)))."""
    c = config or FeatureConfig()
    _check(kin.arms, joints, c)
    cols: list[np.ndarray] = []
    for arm in c.arms:
        k = np.asarray(kin.arms[arm], dtype=np.float64)
        origin = k[0, POS] if len(k) else np.zeros(3)
        q = None if not c.joints else np.asarray(joints[arm], dtype=np.float64)
        cols += _arm_block(k, origin, c, q)
    if c.derived and len(c.arms) == 2:
        d = kin.arms[c.arms[0]][:, POS] - kin.arms[c.arms[1]][:, POS]
        cols += [d, np.linalg.norm(d, axis=1, keepdims=True)]
    x = np.concatenate(cols, axis=1).astype(np.float32)
    bad = ~np.isfinite(x)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise FeatureError(f"non-finite feature {feature_names(c)[j]!r} at sample {i}")
    return x


class FeatureStream:
    """Streaming twin of `features()`: `step({arm: 19-vector}) -> [F]`; holds the start pose.

    One compiled call per sample (`_feature_row`) with the same IEEE operations in the same
    order as `features()` (norms as ((x*x + y*y) + z*z), then sqrt; float64 -> float32), so
    the same bits."""

    def __init__(self, config: FeatureConfig | None = None) -> None:
        self.config = config or FeatureConfig()
        c = self.config
        self._n = len(feature_names(c))
        self._kin = np.zeros((len(c.arms), N_KIN))
        self._joints = np.zeros((len(c.arms), c.joints))
        self.reset()

    def reset(self) -> None:
        self._origin = np.zeros((len(self.config.arms), 3))  # each arm's first tool position
        self._started = False

    def step(
        self, sample: Mapping[str, np.ndarray], joints: Mapping[str, np.ndarray] | None = None
    ) -> np.ndarray:
        """One sample's [F] float32 features."""
        c = self.config
        for i, arm in enumerate(c.arms):
            k = sample.get(arm)
            q = None if not c.joints or joints is None else joints.get(arm)
            if k is None or np.size(k) != N_KIN or (c.joints and np.size(q) < c.joints):
                _check(_rows(sample), None if joints is None else _rows(joints), c)  # raises
            self._kin[i] = np.reshape(k, -1)
            if c.joints:
                self._joints[i] = np.reshape(q, -1)[: c.joints]
        x = np.empty(self._n, dtype=np.float32)
        bad = _feature_row(self._kin, self._joints, self._origin, not self._started, c.derived,
                           c.relative_to_start, x)  # fmt: skip
        self._started = True
        if bad >= 0:
            raise FeatureError(f"non-finite feature {feature_names(c)[bad]!r} at sample 0")
        return x


def _rows(d: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {a: np.reshape(v, -1) for a, v in d.items()}


@njit(cache=True)
def _feature_row(kin, joints, origin, first, derived, relative, out):
    """`features()` of one sample into `out` (arms in rows of `kin`; `origin` is set at the
    first sample); the index of the first non-finite feature, or -1."""
    j = 0
    for a in range(kin.shape[0]):
        k = kin[a]
        if first:
            origin[a] = k[0:3]
        out[j : j + 19] = k
        j += 19
        if derived:
            out[j] = math.sqrt(k[12] * k[12] + k[13] * k[13] + k[14] * k[14])
            out[j + 1] = math.sqrt(k[15] * k[15] + k[16] * k[16] + k[17] * k[17])
            j += 2
            if relative:
                for i in range(3):
                    out[j + i] = k[i] - origin[a, i]
                j += 3
        out[j : j + joints.shape[1]] = joints[a]
        j += joints.shape[1]
    if derived and kin.shape[0] == 2:
        d0, d1, d2 = kin[0, 0] - kin[1, 0], kin[0, 1] - kin[1, 1], kin[0, 2] - kin[1, 2]
        out[j], out[j + 1], out[j + 2] = d0, d1, d2
        out[j + 3] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    for i in range(out.shape[0]):
        if not np.isfinite(out[i]):
            return i
    return -1
