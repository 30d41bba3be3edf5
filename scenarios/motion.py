"""Motion primitives of the task simulator: minimum-jerk moves, scalar profiles, tremor, drift.

Everything here is an analytic function of time, so a plan can be sampled at any rate (the
IK rate and the output rate sample the same curves):

- `min_jerk(s)`: the minimum-jerk time scaling 10 s^3 - 15 s^4 + 6 s^5 (Flash & Hogan), zero
  velocity and acceleration at both ends.
- `Move`: one rest-to-rest Cartesian move; the position follows a quadratic Bezier curve
  through a via point (path curvature) under the minimum-jerk scaling, the orientation a
  slerp under the same scaling.
- `CartesianPath`: a sequence of moves; between moves the pose is held.
- `Profile`: a scalar (e.g. the grasper opening) through keyframes, minimum-jerk between them.
- `Oscillation`: a sum of sinusoids along random directions: physiological tremor (8-12 Hz)
  and slow drift (well below 1 Hz), both smooth, so they add no jumps to the stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk scaling of a normalised time s (clipped to [0, 1])."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def bezier_control(p0: np.ndarray, p1: np.ndarray, via: np.ndarray) -> np.ndarray:
    """Control point of the quadratic Bezier from p0 to p1 that passes through `via` at s=0.5."""
    return 2.0 * np.asarray(via) - 0.5 * (np.asarray(p0) + np.asarray(p1))


@dataclass(frozen=True)
class Move:
    """Rest-to-rest move from pose (p0, r0) at t0 to (p1, r1) at t1 through a via point."""

    t0: float
    t1: float
    p0: np.ndarray
    p1: np.ndarray
    via: np.ndarray
    r0: Rotation
    r1: Rotation

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, Rotation]:
        s = min_jerk((np.asarray(t) - self.t0) / (self.t1 - self.t0))[:, None]
        c = bezier_control(self.p0, self.p1, self.via)
        p = (1 - s) ** 2 * self.p0 + 2 * s * (1 - s) * c + s**2 * self.p1
        slerp = Slerp([0.0, 1.0], Rotation.concatenate([self.r0, self.r1]))
        return p, slerp(np.clip(s[:, 0], 0.0, 1.0))  # the polynomial can round past 1


class CartesianPath:
    """Consecutive non-overlapping moves; the pose is held before, between and after them."""

    def __init__(self, start: np.ndarray, rotation: Rotation, moves: list[Move]) -> None:
        self.start = np.asarray(start, dtype=float)
        self.rotation = rotation
        self.moves = sorted(moves, key=lambda m: m.t0)
        for a, b in zip(self.moves, self.moves[1:], strict=False):
            if b.t0 < a.t1 - 1e-12:
                raise ValueError(f"moves overlap: [{a.t0}, {a.t1}] and [{b.t0}, {b.t1}]")

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions [N, 3] and rotation matrices [N, 3, 3] at times t (sorted or not)."""
        t = np.asarray(t, dtype=float)
        pos = np.broadcast_to(self.start, (len(t), 3)).copy()
        quat = np.broadcast_to(self.rotation.as_quat(), (len(t), 4)).copy()
        for m in self.moves:
            after = t >= m.t0
            pos[after] = m.p1
            quat[after] = m.r1.as_quat()
            inside = after & (t <= m.t1)
            if inside.any():
                p, r = m.sample(t[inside])
                pos[inside] = p
                quat[inside] = r.as_quat()
        return pos, Rotation.from_quat(quat).as_matrix()


@dataclass(frozen=True)
class Profile:
    """Scalar through keyframes (times increasing), minimum-jerk between consecutive ones."""

    times: tuple[float, ...]
    values: tuple[float, ...]

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        tk, vk = np.asarray(self.times), np.asarray(self.values)
        if np.any(np.diff(tk) <= 0):
            raise ValueError(f"profile keyframe times must increase: {self.times}")
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
        s = min_jerk((t - tk[i]) / (tk[i + 1] - tk[i]))
        out = vk[i] + (vk[i + 1] - vk[i]) * s
        out[t <= tk[0]] = vk[0]
        return out


@dataclass(frozen=True)
class Oscillation:
    """Sum of sinusoids a_k sin(2 pi f_k t + phi_k) along unit directions d_k, with an
    optional slow amplitude modulation (tremor waxes and wanes)."""

    freqs: np.ndarray
    amps: np.ndarray
    phases: np.ndarray
    dirs: np.ndarray  # [K, 3]
    mod_freq: float = 0.0
    mod_depth: float = 0.0
    mod_phase: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        w = np.sin(2 * np.pi * np.outer(t, self.freqs) + self.phases) * self.amps  # [N, K]
        envelope = 1.0 + self.mod_depth * np.sin(2 * np.pi * self.mod_freq * t + self.mod_phase)
        return (w @ self.dirs) * envelope[:, None]


def _unit_vectors(rng: np.random.Generator, k: int) -> np.ndarray:
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def tremor(
    rng: np.random.Generator, amplitude: float, freq_hz: float, spread_hz: float = 1.0
) -> Oscillation:
    """Physiological tremor: three components around freq_hz (kept inside 8-12 Hz) whose
    combined peak amplitude is about `amplitude` (m), modulated slowly by +-30 %."""
    freqs = np.clip(freq_hz + rng.uniform(-spread_hz, spread_hz, 3), 8.0, 12.0)
    amps = amplitude * rng.dirichlet(np.ones(3))
    return Oscillation(
        freqs,
        amps,
        rng.uniform(0, 2 * np.pi, 3),
        _unit_vectors(rng, 3),
        mod_freq=float(rng.uniform(0.1, 0.4)),
        mod_depth=0.3,
        mod_phase=float(rng.uniform(0, 2 * np.pi)),
    )


def drift(
    rng: np.random.Generator, amplitude: float, max_hz: float = 0.3, k: int = 4
) -> Oscillation:
    """Slow wandering of a hand (m): k components at 0.03..max_hz with peak about `amplitude`."""
    freqs = rng.uniform(0.03, max_hz, k)
    amps = amplitude * rng.dirichlet(np.ones(k))
    return Oscillation(freqs, amps, rng.uniform(0, 2 * np.pi, k), _unit_vectors(rng, k))
