"""Causal "since the gesture began" features for erroneous-gesture detection.

Erroneous gestures on real surgical data differ from normal ones mostly in how they unfold
(longer, repeated attempts, more jaw cycles, more path), not in a 0.5 s window of raw poses.
These features summarise the current gesture so far, from the 19 JIGSAWS variables per arm
(`twin.types.Kinematics`) and the current gesture (the truth for perfect boundaries, the
context estimate at run time). Everything that is "since the gesture began" resets when the
gesture label changes; derivatives (acceleration, jerk) use the previous tick of the stream.

Columns (`feature_names()`): elapsed time and its log; per arm: speed, path length, running
mean/max of speed and |jerk|, position relative to the gesture's start (3 + norm), rotation
angle from the start orientation, jaw now / relative to its start / running min and max
relative to the start, jaw open-close cycles (half the reversals with hysteresis), and
trailing windows (clipped to the gesture start) of mean speed and jaw range at several scales;
between the arms: left-minus-right vector, distance and its change since the gesture began;
with `stream=True` (default) also stream-level columns that never reset: log time since the
stream began, gesture segments so far, earlier segments of the current gesture (repeated
attempts), the previous segment's duration and the mean speed since the stream began.
Only differences of positions appear, so the features are translation-invariant.

`gesture_features()` (batch, vectorised) and `GestureFeatureStream.step()` (one tick) give the
same numbers (float32; tested), and no feature at tick t reads tick t + 1 (tested).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from robots.errors import InputError
from twin.kinematics import rotation_angle
from twin.types import GRIP, N_KIN, POS, ROT, VEL

ARMS = ("left", "right")


class GestureFeatureError(InputError):
    """Input the gesture features cannot use: missing arm, wrong width, length mismatch."""


@dataclass(frozen=True)
class GestureFeatureConfig:
    """Sample rate of the stream, window lengths (s) and the jaw-reversal hysteresis (rad)."""

    rate_hz: float = 30.0
    windows_s: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    jaw_hysteresis: float = 0.1
    stream: bool = True  # add the stream-level columns (pace and repeats so far)

    def window_ticks(self) -> list[int]:
        return [max(1, round(w * self.rate_hz)) for w in self.windows_s]


_ARM_COLS = [
    "speed",
    "path",
    "speed_mean",
    "speed_max",
    "jerk_mean",
    "jerk_max",
    "dx0",
    "dy0",
    "dz0",
    "d0",
    "rot0",
    "jaw",
    "jaw_rel",
    "jaw_min_rel",
    "jaw_max_rel",
    "jaw_cycles",
]


# Stream-level columns: log time since the stream began, gesture segments so far, earlier
# segments of the current gesture (repeated attempts), the previous segment's duration, and
# the mean speed of both arms since the stream began (the surgeon's pace).
_STREAM_COLS = ["log_t", "n_segments", "n_same", "prev_dur_s", "pace"]


def feature_names(config: GestureFeatureConfig | None = None) -> list[str]:
    """Column names of `gesture_features(...)`, in order."""
    c = config or GestureFeatureConfig()
    names = ["elapsed_s", "log_elapsed"]
    for arm in ARMS:
        names += [f"{arm}.{n}" for n in _ARM_COLS]
        names += [f"{arm}.speed_w{w:g}" for w in c.windows_s]
        names += [f"{arm}.jaw_range_w{w:g}" for w in c.windows_s]
    names += ["lr.dx", "lr.dy", "lr.dz", "lr.dist", "lr.dist_rel"]
    if c.stream:
        names += _STREAM_COLS
    return names


def _check(arms: Mapping[str, np.ndarray], n: int | None = None) -> None:
    for arm in ARMS:
        if arm not in arms:
            raise GestureFeatureError(f"kinematics lack arm {arm!r} (have {sorted(arms)})")
        a = np.asarray(arms[arm])
        if a.shape[-1] != N_KIN:
            raise GestureFeatureError(f"arm {arm!r}: {a.shape[-1]} variables, expected {N_KIN}")
        if n is not None and len(a) != n:
            raise GestureFeatureError(f"arm {arm!r}: {len(a)} samples, gesture has {n}")


def segment_starts(gesture: np.ndarray) -> np.ndarray:
    """Index of the first tick of the gesture run each tick belongs to."""
    g = np.asarray(gesture)
    n = len(g)
    change = np.ones(n, dtype=bool)
    if n > 1:
        change[1:] = g[1:] != g[:-1]
    idx = np.where(change, np.arange(n), 0)
    return np.maximum.accumulate(idx) if n else idx


def _seg_cummax(x: np.ndarray, bounds: Sequence[tuple[int, int]], op) -> np.ndarray:
    out = np.empty_like(x)
    for s, e in bounds:
        out[s:e] = op.accumulate(x[s:e])
    return out


def _seg_cumsum(x: np.ndarray, bounds: Sequence[tuple[int, int]]) -> np.ndarray:
    out = np.empty_like(x)
    for s, e in bounds:
        out[s:e] = np.cumsum(x[s:e])
    return out


def _window_stats(
    speed: np.ndarray, jaw: np.ndarray, bounds: Sequence[tuple[int, int]], w: int
) -> tuple[np.ndarray, np.ndarray]:
    """Mean speed and jaw range over the last w ticks, clipped to the gesture start."""
    mean = np.empty_like(speed)
    rng = np.empty_like(jaw)
    for s, e in bounds:
        pad = np.full(w - 1, np.nan)
        sv = sliding_window_view(np.concatenate([pad, speed[s:e]]), w)
        jv = sliding_window_view(np.concatenate([pad, jaw[s:e]]), w)
        cnt = np.minimum(np.arange(1, e - s + 1), w)
        mean[s:e] = np.nansum(sv, axis=1) / cnt
        rng[s:e] = np.nanmax(jv, axis=1) - np.nanmin(jv, axis=1)
    return mean, rng


def _jaw_cycles(jaw: np.ndarray, starts: np.ndarray, h: float) -> np.ndarray:
    """Half the number of jaw direction reversals (hysteresis h) since the gesture start."""
    out = np.empty(len(jaw))
    st = _JawCounter(h)
    for i, g in enumerate(jaw.tolist()):
        if starts[i] == i:
            st.reset(g)
        out[i] = st.step(g)
    return out


class _JawCounter:
    """Counts jaw opening/closing reversals larger than the hysteresis."""

    def __init__(self, h: float) -> None:
        self.h = h
        self.reset(0.0)

    def reset(self, g: float) -> None:
        self.dir, self.ext, self.rev = 0, g, 0

    def step(self, g: float) -> float:
        h = self.h
        if self.dir == 0:
            if abs(g - self.ext) >= h:
                self.dir, self.ext = (1 if g > self.ext else -1), g
        elif self.dir * (g - self.ext) > 0:
            self.ext = g
        elif self.dir * (self.ext - g) >= h:
            self.dir, self.ext, self.rev = -self.dir, g, self.rev + 1
        return self.rev / 2.0


def _derivs(k: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed, path increment and |jerk| per tick (first differences on the stream)."""
    v = k[:, VEL]
    speed = np.sqrt(np.sum(v * v, axis=1))
    dp = np.zeros(len(k))
    acc = np.zeros_like(v)
    if len(k) > 1:
        d = np.diff(k[:, POS], axis=0)
        dp[1:] = np.sqrt(np.sum(d * d, axis=1))
        acc[1:] = (v[1:] - v[:-1]) * rate
    jerk = np.zeros_like(v)
    if len(k) > 1:
        jerk[1:] = (acc[1:] - acc[:-1]) * rate
    return speed, dp, np.sqrt(np.sum(jerk * jerk, axis=1))


def gesture_features(
    arms: Mapping[str, np.ndarray],
    gesture: np.ndarray,
    config: GestureFeatureConfig | None = None,
) -> np.ndarray:
    """[N, F] float32 features of a whole stream: `arms` {arm: [N, 19]}, `gesture` [N] labels."""
    c = config or GestureFeatureConfig()
    gesture = np.asarray(gesture)
    n = len(gesture)
    _check(arms, n)
    starts = segment_starts(gesture)
    firsts = np.flatnonzero(starts == np.arange(n))
    bounds = list(zip(firsts.tolist(), np.append(firsts[1:], n).tolist(), strict=True))
    count = np.arange(n) - starts + 1.0
    elapsed = count / c.rate_hz
    cols = [elapsed, np.log(elapsed)]
    pos = {}
    for arm in ARMS:
        k = np.asarray(arms[arm], dtype=np.float64)
        pos[arm] = k[:, POS]
        speed, dp, jerk = _derivs(k, c.rate_hz)
        dp = dp.copy()
        dp[firsts] = 0.0  # the path of a gesture starts at its first tick
        rel = k[:, POS] - k[starts][:, POS]
        jaw = k[:, GRIP]
        jaw0 = jaw[starts]
        cols += [
            speed,
            _seg_cumsum(dp, bounds),
            _seg_cumsum(speed, bounds) / count,
            _seg_cummax(speed, bounds, np.maximum),
            _seg_cumsum(jerk, bounds) / count,
            _seg_cummax(jerk, bounds, np.maximum),
            *rel.T,
            np.sqrt(np.sum(rel * rel, axis=1)),
            rotation_angle(k[starts][:, ROT].reshape(-1, 3, 3), k[:, ROT].reshape(-1, 3, 3)),
            jaw,
            jaw - jaw0,
            _seg_cummax(jaw, bounds, np.minimum) - jaw0,
            _seg_cummax(jaw, bounds, np.maximum) - jaw0,
            _jaw_cycles(jaw, starts, c.jaw_hysteresis),
        ]
        stats = [_window_stats(speed, jaw, bounds, w) for w in c.window_ticks()]
        cols += [m for m, _ in stats] + [r for _, r in stats]
    d = pos["left"] - pos["right"]
    dist = np.sqrt(np.sum(d * d, axis=1))
    cols += [*d.T, dist, dist - dist[starts]]
    if c.stream:
        cols += _stream_cols(arms, gesture, firsts, bounds, c.rate_hz)
    return np.stack(cols, axis=1).astype(np.float32)


def _stream_cols(
    arms: Mapping[str, np.ndarray],
    gesture: np.ndarray,
    firsts: np.ndarray,
    bounds: Sequence[tuple[int, int]],
    rate: float,
) -> list[np.ndarray]:
    n = len(gesture)
    seg_no = np.zeros(n)
    same = np.zeros(n)
    prev = np.zeros(n)
    seen: dict[str, int] = {}
    for j, (s, e) in enumerate(bounds):
        g = str(gesture[s])
        seg_no[s:e], same[s:e] = j + 1, seen.get(g, 0)
        seen[g] = seen.get(g, 0) + 1
        prev[s:e] = 0.0 if j == 0 else (bounds[j - 1][1] - bounds[j - 1][0]) / rate
    speed = sum(np.sqrt(np.sum(np.asarray(arms[a])[:, VEL] ** 2, axis=1)) for a in ARMS)
    ticks = np.arange(1, n + 1)
    return [np.log(ticks / rate), seg_no, same, prev, np.cumsum(speed) / ticks]


class _ArmState:
    """Per-arm running state of the current gesture."""

    def __init__(self, k: list[float], max_w: int, h: float) -> None:
        self.p0 = k[POS]
        self.r0 = np.array(k[ROT])
        self.jaw0 = self.jmin = self.jmax = k[GRIP]
        self.path = self.speed_sum = self.jerk_sum = 0.0
        self.speed_max = self.jerk_max = -math.inf
        self.speeds: deque[float] = deque(maxlen=max_w)
        self.jaws: deque[float] = deque(maxlen=max_w)
        self.cycles = _JawCounter(h)
        self.cycles.reset(k[GRIP])


class GestureFeatureStream:
    """Streaming twin of `gesture_features()`: `step({arm: 19-vector}, gesture) -> [F]`."""

    def __init__(self, config: GestureFeatureConfig | None = None) -> None:
        self.config = config or GestureFeatureConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new recording starts)."""
        self._gesture: str | None = None
        self._count = 0
        self._prev: dict[str, tuple[list[float], list[float], list[float]]] = {}
        self._arm: dict[str, _ArmState] = {}
        self._dist0 = 0.0
        self._ticks = self._n_seg = 0
        self._seen: dict[str, int] = {}
        self._prev_dur = 0.0
        self._speed_sum = 0.0

    def _diffs(self, arm: str, k: list[float]) -> tuple[float, float]:
        """Path increment and |jerk| from the previous tick (0 at the stream's first)."""
        rate = self.config.rate_hz
        v = k[VEL]
        prev = self._prev.get(arm)
        if prev is None:
            acc = [0.0, 0.0, 0.0]
            dp = jerk = 0.0
        else:
            p, pv, pacc = prev
            acc = [(v[i] - pv[i]) * rate for i in range(3)]
            d = [k[i] - p[i] for i in range(3)]
            dp = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            j = [(acc[i] - pacc[i]) * rate for i in range(3)]
            jerk = math.sqrt(j[0] * j[0] + j[1] * j[1] + j[2] * j[2])
        self._prev[arm] = (k[POS], v, acc)
        return dp, jerk

    def step(self, sample: Mapping[str, np.ndarray], gesture: str) -> np.ndarray:
        """Features of one tick; a gesture different from the last tick's starts a new one."""
        _check({a: np.reshape(v, -1) for a, v in sample.items()})
        c = self.config
        ks = {a: np.asarray(sample[a], dtype=np.float64).reshape(-1).tolist() for a in ARMS}
        new = gesture != self._gesture
        if new:
            if self._gesture is not None:
                self._seen[self._gesture] = self._seen.get(self._gesture, 0) + 1
            self._prev_dur = self._count / c.rate_hz
            self._n_seg += 1
            self._gesture, self._count = gesture, 0
            self._arm = {a: _ArmState(ks[a], max(c.window_ticks()), c.jaw_hysteresis) for a in ARMS}
        self._count += 1
        elapsed = self._count / c.rate_hz
        vals = [elapsed, math.log(elapsed)]
        for arm in ARMS:
            vals += self._arm_values(arm, ks[arm], new)
        d = [ks["left"][i] - ks["right"][i] for i in range(3)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if new:
            self._dist0 = dist
        vals += [*d, dist, dist - self._dist0]
        if c.stream:
            vals += self._stream_values(ks, gesture)
        return np.array(vals, dtype=np.float32)

    def _stream_values(self, ks: Mapping[str, list[float]], gesture: str) -> list[float]:
        self._ticks += 1
        for arm in ARMS:
            vx, vy, vz = ks[arm][VEL]
            self._speed_sum += math.sqrt(vx * vx + vy * vy + vz * vz)
        n, rate = self._ticks, self.config.rate_hz
        seen = float(self._seen.get(gesture, 0))
        return [math.log(n / rate), float(self._n_seg), seen, self._prev_dur, self._speed_sum / n]

    def _arm_values(self, arm: str, k: list[float], new: bool) -> list[float]:
        st, n = self._arm[arm], self._count
        dp, jerk = self._diffs(arm, k)
        vx, vy, vz = k[VEL]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        st.path += 0.0 if new else dp
        st.speed_sum += speed
        st.jerk_sum += jerk
        st.speed_max, st.jerk_max = max(st.speed_max, speed), max(st.jerk_max, jerk)
        jaw = k[GRIP]
        st.jmin, st.jmax = min(st.jmin, jaw), max(st.jmax, jaw)
        st.speeds.append(speed)
        st.jaws.append(jaw)
        rel = [k[i] - st.p0[i] for i in range(3)]
        # the batch path's formula (exact near 0, where arccos is not)
        angle = float(rotation_angle(st.r0.reshape(1, 3, 3), np.reshape(k[ROT], (1, 3, 3)))[0])
        out = [speed, st.path, st.speed_sum / n, st.speed_max, st.jerk_sum / n, st.jerk_max]
        out += [*rel, math.sqrt(rel[0] ** 2 + rel[1] ** 2 + rel[2] ** 2), angle]
        out += [jaw, jaw - st.jaw0, st.jmin - st.jaw0, st.jmax - st.jaw0]
        out.append(0.0 if new else st.cycles.step(jaw))
        speeds, jaws = list(st.speeds), list(st.jaws)
        ws = self.config.window_ticks()
        out += [sum(speeds[-w:]) / min(w, n) for w in ws]
        out += [max(jaws[-w:]) - min(jaws[-w:]) for w in ws]
        return out
