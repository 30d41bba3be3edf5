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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit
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


# Per-arm state of the compiled stream step (columns of `GestureFeatureStream._arms`): the
# gesture's start pose and jaw, running sums/extremes, the jaw counter, the previous tick's
# position / velocity / acceleration (kept across gestures) and the window rings' fill/head.
_P0, _R0, _JAW0, _JMIN, _JMAX, _PATH, _SSUM, _JSUM, _SMAX, _JKMAX = (
    0, 3, 12, 13, 14, 15, 16, 17, 18, 19)  # fmt: skip
_JDIR, _JEXT, _JREV, _HAS_PREV, _PP, _PV, _PA, _RN, _RH, _N_STATE = (
    20, 21, 22, 23, 24, 27, 30, 33, 34, 35)  # fmt: skip


class GestureFeatureStream:
    """Streaming twin of `gesture_features()`: `step({arm: 19-vector}, gesture) -> [F]`.

    The gesture bookkeeping (segments, repeats) stays in Python; the per-tick arithmetic of
    both arms is one compiled call (`_gesture_step`) on state arrays, the same float64
    operations as the batch columns (float32 out)."""

    def __init__(self, config: GestureFeatureConfig | None = None) -> None:
        self.config = config or GestureFeatureConfig()
        c = self.config
        self._ws = np.array(c.window_ticks(), dtype=np.int64)
        self._n = len(feature_names(c))
        self.reset()

    def reset(self) -> None:
        """Forget the stream (a new recording starts)."""
        self._gesture: str | None = None
        self._count = self._n_seg = 0
        self._seen: dict[str, int] = {}
        self._prev_dur = 0.0
        self._arms = np.zeros((2, _N_STATE))
        self._rings = np.zeros((2, 2, int(self._ws.max())))  # [arm, speed | jaw, tick]
        self._stream = np.zeros(3)  # distance at the gesture start, ticks, summed speed

    def step(self, sample: Mapping[str, np.ndarray], gesture: str) -> np.ndarray:
        """Features of one tick; a gesture different from the last tick's starts a new one."""
        kl, kr = (_kin_row(sample, a) for a in ARMS)
        c = self.config
        new = gesture != self._gesture
        if new:
            if self._gesture is not None:
                self._seen[self._gesture] = self._seen.get(self._gesture, 0) + 1
            self._prev_dur = self._count / c.rate_hz
            self._n_seg += 1
            self._gesture, self._count = gesture, 0
        self._count += 1
        out = np.empty(self._n, dtype=np.float32)
        _gesture_step(kl, kr, new, self._count, c.rate_hz, c.jaw_hysteresis, self._ws,
                      self._arms, self._rings, self._stream, c.stream, float(self._n_seg),
                      float(self._seen.get(gesture, 0)), self._prev_dur, out)  # fmt: skip
        return out


def _kin_row(sample: Mapping[str, np.ndarray], arm: str) -> np.ndarray:
    if arm not in sample:
        raise GestureFeatureError(f"kinematics lack arm {arm!r} (have {sorted(sample)})")
    k = np.asarray(sample[arm], dtype=np.float64).reshape(-1)
    if k.shape[0] != N_KIN:
        raise GestureFeatureError(f"arm {arm!r}: {k.shape[0]} variables, expected {N_KIN}")
    return k


@njit(cache=True)
def _gesture_step(kl, kr, new, count, rate, hyst, ws, arms, rings, stream, with_stream,
                  n_seg, seen, prev_dur, out):  # fmt: skip
    """One tick of both arms into `out` [F]; updates the state arrays in place."""
    elapsed = count / rate
    out[0], out[1] = elapsed, math.log(elapsed)
    j = 2
    for a in range(2):
        j = _arm_step(kl if a == 0 else kr, new, count, rate, hyst, ws, arms[a], rings[a], out, j)
    d0, d1, d2 = kl[0] - kr[0], kl[1] - kr[1], kl[2] - kr[2]
    dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if new:
        stream[0] = dist
    out[j], out[j + 1], out[j + 2], out[j + 3], out[j + 4] = d0, d1, d2, dist, dist - stream[0]
    if with_stream:
        stream[1] += 1.0
        for k in (kl, kr):
            stream[2] += math.sqrt(k[12] * k[12] + k[13] * k[13] + k[14] * k[14])
        n = stream[1]
        out[j + 5], out[j + 6], out[j + 7] = math.log(n / rate), n_seg, seen
        out[j + 8], out[j + 9] = prev_dur, stream[2] / n


@njit(cache=True)
def _arm_step(k, new, n, rate, hyst, ws, st, ring, out, j):
    """One arm's columns from `out[j]` on (see `_ARM_COLS`); returns the next column."""
    jaw = k[18]
    if new:  # the gesture's start: pose, jaw, sums, extremes, jaw counter, windows
        st[_P0 : _P0 + 3], st[_R0 : _R0 + 9] = k[0:3], k[3:12]
        st[_JAW0] = st[_JMIN] = st[_JMAX] = jaw
        st[_PATH] = st[_SSUM] = st[_JSUM] = 0.0
        st[_SMAX] = st[_JKMAX] = -np.inf
        st[_JDIR], st[_JEXT], st[_JREV], st[_RN], st[_RH] = 0.0, jaw, 0.0, 0.0, 0.0
    dp = jerk = 0.0  # path increment and |jerk| from the previous tick (0 at the first)
    acc = np.zeros(3)
    if st[_HAS_PREV]:
        d0, d1, d2 = k[0] - st[_PP], k[1] - st[_PP + 1], k[2] - st[_PP + 2]
        dp = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        for i in range(3):
            acc[i] = (k[12 + i] - st[_PV + i]) * rate
        j0, j1, j2 = [(acc[i] - st[_PA + i]) * rate for i in range(3)]
        jerk = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2)
    st[_HAS_PREV] = 1.0
    st[_PP : _PP + 3], st[_PV : _PV + 3], st[_PA : _PA + 3] = k[0:3], k[12:15], acc
    speed = math.sqrt(k[12] * k[12] + k[13] * k[13] + k[14] * k[14])
    if not new:
        st[_PATH] += dp
    st[_SSUM] += speed
    st[_JSUM] += jerk
    st[_SMAX], st[_JKMAX] = max(st[_SMAX], speed), max(st[_JKMAX], jerk)
    st[_JMIN], st[_JMAX] = min(st[_JMIN], jaw), max(st[_JMAX], jaw)
    size = ring.shape[1]
    head = int(st[_RH])
    ring[0, head], ring[1, head] = speed, jaw
    st[_RH], st[_RN] = (head + 1) % size, min(st[_RN] + 1.0, size)
    r0, r1, r2 = k[0] - st[_P0], k[1] - st[_P0 + 1], k[2] - st[_P0 + 2]
    out[j : j + 6] = [speed, st[_PATH], st[_SSUM] / n, st[_SMAX], st[_JSUM] / n, st[_JKMAX]]
    out[j + 6 : j + 11] = [r0, r1, r2, math.sqrt(r0 * r0 + r1 * r1 + r2 * r2),
                           _rotation_angle(st[_R0 : _R0 + 9], k[3:12])]  # fmt: skip
    jaw0 = st[_JAW0]
    cycles = 0.0 if new else _jaw_counter(st, jaw, hyst)
    out[j + 11 : j + 16] = [jaw, jaw - jaw0, st[_JMIN] - jaw0, st[_JMAX] - jaw0, cycles]
    j += 16
    filled, nw = int(st[_RN]), len(ws)
    for i in range(nw):  # trailing windows, oldest first, clipped to the gesture start
        m = min(ws[i], filled)
        s, lo, hi = 0.0, np.inf, -np.inf
        for b in range(m - 1, -1, -1):
            idx = (head - b) % size
            s += ring[0, idx]
            lo, hi = min(lo, ring[1, idx]), max(hi, ring[1, idx])
        out[j + i], out[j + nw + i] = s / min(ws[i], n), hi - lo
    return j + 2 * nw


@njit(cache=True)
def _jaw_counter(st, g, h):
    """`_JawCounter.step` on the state columns."""
    if st[_JDIR] == 0.0:
        if abs(g - st[_JEXT]) >= h:
            st[_JDIR], st[_JEXT] = (1.0 if g > st[_JEXT] else -1.0), g
    elif st[_JDIR] * (g - st[_JEXT]) > 0:
        st[_JEXT] = g
    elif st[_JDIR] * (st[_JEXT] - g) >= h:
        st[_JDIR], st[_JEXT], st[_JREV] = -st[_JDIR], g, st[_JREV] + 1.0
    return st[_JREV] / 2.0


@njit(cache=True)
def _rotation_angle(ra, rb):
    """`twin.kinematics.rotation_angle` of two row-major 3x3 rotations (9-vectors)."""
    rel = np.zeros((3, 3))
    for i in range(3):
        for k in range(3):
            s = 0.0
            for j in range(3):
                s += ra[3 * j + i] * rb[3 * j + k]
            rel[i, k] = s
    cos = 0.5 * (rel[0, 0] + rel[1, 1] + rel[2, 2] - 1.0)
    v0, v1, v2 = rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]
    return math.atan2(0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2), cos)
