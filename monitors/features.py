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
    """Streaming twin of `features()`: `step({arm: 19-vector}) -> [F]`; holds the start pose."""

    def __init__(self, config: FeatureConfig | None = None) -> None:
        self.config = config or FeatureConfig()
        self.reset()

    def reset(self) -> None:
        self._origin: dict[str, list[float]] = {}  # each arm's first tool position

    def step(
        self, sample: Mapping[str, np.ndarray], joints: Mapping[str, np.ndarray] | None = None
    ) -> np.ndarray:
        """One sample's [F] features, in Python floats: the same IEEE operations in the same
        order as `features()` (norms as ((x*x + y*y) + z*z), then sqrt), so the same bits,
        several times faster than numpy on one row."""
        c = self.config
        kin = {a: np.asarray(v, dtype=np.float64).reshape(-1) for a, v in sample.items()}
        jt = None if joints is None else {a: np.reshape(v, -1) for a, v in joints.items()}
        _check(kin, jt, c)
        sqrt = math.sqrt
        vals: list[float] = []
        pos = {}
        for arm in c.arms:
            k = kin[arm].tolist()
            p = pos[arm] = k[POS]
            origin = self._origin.setdefault(arm, p)
            vals += k
            if c.derived:
                vx, vy, vz = k[VEL]
                wx, wy, wz = k[OMEGA]
                vals += [sqrt(vx * vx + vy * vy + vz * vz), sqrt(wx * wx + wy * wy + wz * wz)]
                if c.relative_to_start:
                    vals += [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]]
            if c.joints:
                vals += np.asarray(jt[arm], dtype=np.float64)[: c.joints].tolist()
        if c.derived and len(c.arms) == 2:
            a, b = pos[c.arms[0]], pos[c.arms[1]]
            d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
            vals += [*d, sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])]
        x = np.array(vals, dtype=np.float32)  # float64 -> float32 rounding, as astype does
        if not np.isfinite(x).all():
            j = int(np.flatnonzero(~np.isfinite(x))[0])
            raise FeatureError(f"non-finite feature {feature_names(c)[j]!r} at sample 0")
        return x
