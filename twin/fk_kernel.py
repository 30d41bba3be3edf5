"""The twin's compiled per-sample kernel: chain FK, tool velocities and the 19 variables.

One arm's tool frame is a fixed product of transforms (`twin.fk.ChainFK`, read off the
Pinocchio model): placement_1 * motion_1(q) * ... * placement_n * motion_n(q) * frame. The
kernels here evaluate that product in scalar code (numba, `cache=True`), then the causal
backward-difference velocities over the previous sample, and write the 19 JIGSAWS variables
(`twin.types` layout) in place. `twin_step` is one sample of every arm (the streaming path),
`twin_run` a whole recording of one arm (the batch path); both call the same `_arm_row`, so
streaming and batch give the same bits (tested), and Pinocchio stays the source of truth (the
tests check the kernel against `pinocchio.forwardKinematics` on random configurations).

Packed chain constants (`pack_chains`): `joints` [A, J + 1, 15] per joint its placement's
rotation (9, row-major), translation (3) and unit axis (3), the last row the tool frame's
placement; `spec` [A, J, 2] per joint its kind (0 none, 1 revolute, 2 prismatic) and the
column of q it reads. An arm with no joints in `spec` has the pose `joints[a, J]` (how an arm
whose chain cannot be compiled gets its pose from Pinocchio each sample).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from twin.fk import ChainFK

REVOLUTE, PRISMATIC = 1, 2
# twin_step's return codes below zero (>= 1: that arm, 1-based, has a non-finite value)
BAD_TIME, TIME_BACK = -1, -2


def pack_chains(chains: Sequence[ChainFK | None]) -> tuple[np.ndarray, np.ndarray]:
    """(joints, spec) of the arms' chains (None: an arm whose pose the caller supplies)."""
    J = max([len(c.chain) for c in chains if c is not None], default=0)
    joints = np.zeros((len(chains), J + 1, 15))
    spec = np.zeros((len(chains), max(J, 1), 2), dtype=np.int64)
    for a, c in enumerate(chains):
        joints[a, J, :9] = np.eye(3).reshape(9)
        if c is None:
            continue
        for j, (placement, kind, axis, col) in enumerate(c.chain):
            joints[a, j, :9] = placement[:3, :3].reshape(9)
            joints[a, j, 9:12] = placement[:3, 3]
            joints[a, j, 12:15] = axis
            spec[a, j] = (REVOLUTE if kind == "R" else PRISMATIC), col
        joints[a, J, :9] = c.frame_placement[:3, :3].reshape(9)
        joints[a, J, 9:12] = c.frame_placement[:3, 3]
    return joints, spec


@njit(cache=True)
def _rotate(T, b00, b01, b02, b10, b11, b12, b20, b21, b22):  # pragma: no cover - compiled
    """The rotation part of T times the rotation b (row-major), as a 9-tuple."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = (
        T[0],
        T[1],
        T[2],
        T[3],
        T[4],
        T[5],
        T[6],
        T[7],
        T[8],
    )
    return (
        a00 * b00 + a01 * b10 + a02 * b20,
        a00 * b01 + a01 * b11 + a02 * b21,
        a00 * b02 + a01 * b12 + a02 * b22,
        a10 * b00 + a11 * b10 + a12 * b20,
        a10 * b01 + a11 * b11 + a12 * b21,
        a10 * b02 + a11 * b12 + a12 * b22,
        a20 * b00 + a21 * b10 + a22 * b20,
        a20 * b01 + a21 * b11 + a22 * b21,
        a20 * b02 + a21 * b12 + a22 * b22,
    )


@njit(cache=True)
def _translate(T, x, y, z):  # pragma: no cover - compiled
    """T applied to the point (x, y, z)."""
    return (
        T[0] * x + T[1] * y + T[2] * z + T[9],
        T[3] * x + T[4] * y + T[5] * z + T[10],
        T[6] * x + T[7] * y + T[8] * z + T[11],
    )


@njit(cache=True)
def _compose(T, c):  # pragma: no cover - compiled
    """T * placement, T and the placement as 12-tuples (rotation row-major, translation)."""
    r = _rotate(T, c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8])
    return r + _translate(T, c[9], c[10], c[11])


@njit(cache=True)
def _motion(T, kind, x, y, z, v):  # pragma: no cover - compiled
    """T * the joint's motion: rotation by v about (x, y, z), or translation v along it."""
    if kind == PRISMATIC:
        return (T[0], T[1], T[2], T[3], T[4], T[5], T[6], T[7], T[8]) + _translate(
            T, v * x, v * y, v * z
        )
    s, c = math.sin(v), math.cos(v)
    k = 1.0 - c  # Rodrigues: c I + s [axis]x + (1 - c) axis axis^T
    r = _rotate(
        T,
        c + k * x * x, k * x * y - s * z, k * x * z + s * y,
        k * y * x + s * z, c + k * y * y, k * y * z - s * x,
        k * z * x - s * y, k * z * y + s * x, c + k * z * z,
    )  # fmt: skip
    return r + (T[9], T[10], T[11])


@njit(cache=True)
def _pose(q, joints, spec):  # pragma: no cover - compiled
    """The tool pose of one arm as a 12-tuple."""
    T = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    for j in range(spec.shape[0]):
        kind = spec[j, 0]
        if kind == 0:
            break
        c = joints[j]
        T = _compose(T, c)
        T = _motion(T, kind, c[12], c[13], c[14], q[spec[j, 1]])
    return _compose(T, joints[joints.shape[0] - 1])


@njit(cache=True)
def log3(r00, r01, r02, r10, r11, r12, r20, r21, r22):  # pragma: no cover - compiled
    """Rotation vector of a rotation matrix (the SO(3) log), accurate near 0 and pi."""
    vx, vy, vz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    s = math.sqrt(vx * vx + vy * vy + vz * vz)
    c = 0.5 * (r00 + r11 + r22 - 1.0)
    theta = math.atan2(s, c)
    if c < -0.99:  # near pi the skew part loses the axis: read it off the symmetric part
        k = 1.0 - c
        d0, d1, d2 = (r00 - c) / k, (r11 - c) / k, (r22 - c) / k
        if d0 >= d1 and d0 >= d2:
            x = math.sqrt(max(d0, 0.0))
            y, z = 0.5 * (r01 + r10) / (k * x), 0.5 * (r02 + r20) / (k * x)
        elif d1 >= d2:
            y = math.sqrt(max(d1, 0.0))
            x, z = 0.5 * (r01 + r10) / (k * y), 0.5 * (r12 + r21) / (k * y)
        else:
            z = math.sqrt(max(d2, 0.0))
            x, y = 0.5 * (r02 + r20) / (k * z), 0.5 * (r12 + r21) / (k * z)
        n = math.sqrt(x * x + y * y + z * z)
        if x * vx + y * vy + z * vz < 0.0:  # the skew part still has the axis' sign
            n = -n
        return theta * x / n, theta * y / n, theta * z / n
    scale = 1.0 + theta * theta / 6.0 if s < 1e-8 else theta / s
    return vx * scale, vy * scale, vz * scale


@njit(cache=True)
def _arm_row(q, jaw, dt, first, joints, spec, prev, out):  # pragma: no cover - compiled
    """One arm's 19 variables into `out` (which may be `prev`, the previous sample's row)."""
    T = _pose(q, joints, spec)
    if first:
        v0 = v1 = v2 = w0 = w1 = w2 = 0.0
    else:
        v0, v1, v2 = (T[9] - prev[0]) / dt, (T[10] - prev[1]) / dt, (T[11] - prev[2]) / dt
        p00, p01, p02, p10, p11, p12, p20, p21, p22 = (
            prev[3], prev[4], prev[5], prev[6], prev[7], prev[8], prev[9], prev[10], prev[11]
        )  # fmt: skip
        e0, e1, e2 = log3(  # R prev_R^T
            T[0] * p00 + T[1] * p01 + T[2] * p02,
            T[0] * p10 + T[1] * p11 + T[2] * p12,
            T[0] * p20 + T[1] * p21 + T[2] * p22,
            T[3] * p00 + T[4] * p01 + T[5] * p02,
            T[3] * p10 + T[4] * p11 + T[5] * p12,
            T[3] * p20 + T[4] * p21 + T[5] * p22,
            T[6] * p00 + T[7] * p01 + T[8] * p02,
            T[6] * p10 + T[7] * p11 + T[8] * p12,
            T[6] * p20 + T[7] * p21 + T[8] * p22,
        )
        w0, w1, w2 = e0 / dt, e1 / dt, e2 / dt
    out[0], out[1], out[2] = T[9], T[10], T[11]
    for i in range(9):
        out[3 + i] = T[i]
    out[12], out[13], out[14], out[15], out[16], out[17] = v0, v1, v2, w0, w1, w2
    out[18] = jaw


@njit(cache=True)
def twin_step(t, Q, J, K, clock, joints, spec):  # pragma: no cover - compiled
    """One sample of every arm: Q [A, nq] joints, J [A] jaws, K [A, 19] the previous sample's
    variables in, this one's out; clock [2] (previous time, samples so far). Returns 0, or a
    code saying what was wrong (then nothing was changed): BAD_TIME, TIME_BACK, or a + 1
    for arm a's non-finite joint value or jaw."""
    if not math.isfinite(t):
        return BAD_TIME
    n = clock[1]
    if n > 0 and not t > clock[0]:
        return TIME_BACK
    for a in range(Q.shape[0]):
        if not math.isfinite(J[a]):
            return a + 1
        for j in range(Q.shape[1]):
            if not math.isfinite(Q[a, j]):
                return a + 1
    dt = t - clock[0]
    for a in range(Q.shape[0]):
        _arm_row(Q[a], J[a], dt, n == 0, joints[a], spec[a], K[a], K[a])
    clock[0] = t
    clock[1] = n + 1
    return 0


@njit(cache=True)
def twin_run(t, Q, jaw, joints, spec, out):  # pragma: no cover - compiled
    """A whole recording of one arm (validated by the caller): t [N], Q [N, nq], jaw [N] ->
    out [N, 19], sample by sample as `twin_step` does it."""
    for i in range(t.shape[0]):
        dt = t[i] - t[i - 1] if i > 0 else 0.0
        _arm_row(Q[i], jaw[i], dt, i == 0, joints, spec, out[max(i - 1, 0)], out[i])
