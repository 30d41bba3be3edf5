"""The envelope's compiled per-sample kernel: every rule value of one sample and its bound check.

`envelope_step` evaluates one sample of every arm in place (numba, `cache=True`): the joint
rules (position, velocity, lag-h acceleration, grasper range) when the sample has joints, the
kinematic rules (tool speed, jumps, workspace) and the learned rows (grasper, speed,
acceleration, position and grasper change, region distance under the current gesture's
ellipsoid), then counts the rows outside the gesture's check bounds. `envelope_run` loops the
same function over a recording, so `Envelope.stream().step` and `Envelope.run` give the same
bits (tested). The rare rows (pose_consistency, tracking_error of real recordings, arms whose
jaw is unknown) are filled in afterwards by the callers, in Python.

State of one stream (`new_state`): `ring` [2h + 1, A, 2 nq + 8] per recent sample and arm its
joints (nq), its lag-h joint velocity (nq), the tool's velocity, position and grasper (7) and
the sample's time (arm 0's last column); `count` [2]: samples so far, consecutive samples with
joints. `cols` [6]: the lag h and the first columns of the joint positions, velocities,
accelerations, the grasper range and the kinematic rows in one arm's block (`Layout`).
`check` [G, 2, A * B] the lower/upper check bounds per gesture (NaN: disabled), `region`
[G, A, 12] the learned ellipsoids (centroid 3, whitening 3x3 row-major).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# envelope_step's codes below zero (>= 0: the number of rows outside their bounds)
BAD_KIN, TIME_BACK, BAD_JOINTS = -1, -2, -3


def new_state(lag: int, arms: int, nq: int) -> tuple[np.ndarray, np.ndarray]:
    """(ring, count) of a fresh stream."""
    return np.zeros((2 * lag + 1, arms, 2 * nq + 8)), np.zeros(2, dtype=np.int64)


@njit(cache=True, error_model="numpy", inline="always")
def envelope_step(t, K, Q, J, joints, gi, ring, count, cols, check, region, V, viol):  # noqa: PLR0913
    """One sample: K [A, 19], Q [A, nq] and J [A] (read when `joints`), gesture index gi ->
    V [A, B] values and viol [A * B] (outside the bounds). Returns the number of violated
    rows, or a code below zero (then nothing was changed)."""
    A, nq, W = K.shape[0], Q.shape[1], ring.shape[2]
    n, h = count[0], cols[0]
    L2 = 2 * h + 1
    slot, tc = n % L2, W - 1
    if not math.isfinite(t):
        return BAD_KIN
    for a in range(A):
        for j in range(K.shape[1]):
            if not math.isfinite(K[a, j]):
                return BAD_KIN
    if n > 0 and not t > ring[(n - 1) % L2, 0, tc]:
        return TIME_BACK
    if joints:
        for a in range(A):
            for j in range(nq):
                if not math.isfinite(Q[a, j]):
                    return BAD_JOINTS
    ring[slot, 0, tc] = t
    for a in range(A):
        for b in range(V.shape[1]):
            V[a, b] = np.nan
    if joints:
        _joint_rows(t, Q, J, n, count[1], h, ring, cols, V)
        count[1] += 1
    else:
        count[1] = 0
    _kin_rows(t, K, n, h, ring, cols[5], region[gi], V)
    count[0] = n + 1
    B, out = V.shape[1], 0
    for a in range(A):
        for b in range(B):
            v, r = V[a, b], a * B + b
            bad = v < check[gi, 0, r] or v > check[gi, 1, r]  # NaN bounds (disabled): never
            viol[r] = bad
            out += bad
    return out


@njit(cache=True, error_model="numpy", inline="always")
def _joint_rows(t, Q, J, n, k, h, ring, cols, V):  # pragma: no cover - compiled
    """Joint position, velocity (over the previous sample), lag-h acceleration (a second
    difference of lag-h velocities) and grasper range; k samples with joints before this."""
    L2, nq, tc = 2 * h + 1, Q.shape[1], ring.shape[2] - 1
    slot, p, i1, i2 = n % L2, (n - 1) % L2, (n - h) % L2, (n - 2 * h) % L2
    jp, jv, ja = cols[1], cols[2], cols[3]
    for a in range(Q.shape[0]):
        for j in range(nq):
            q = Q[a, j]
            ring[slot, a, j] = q
            V[a, jp + j] = q
            if k >= 1:
                V[a, jv + j] = (q - ring[p, a, j]) / (t - ring[p, 0, tc])
            if k >= h:
                # kept: h samples later it is the older one of the second difference
                v1 = (q - ring[i1, a, j]) / (t - ring[i1, 0, tc])
                ring[slot, a, nq + j] = v1
                if k >= 2 * h:
                    v0 = ring[i1, a, nq + j]
                    V[a, ja + j] = (v1 - v0) / (0.5 * (t - ring[i2, 0, tc]))
        V[a, cols[4]] = J[a]


@njit(cache=True, error_model="numpy", inline="always")
def _kin_rows(t, K, n, h, ring, k0, geo, V):  # pragma: no cover - compiled
    """Tool speed, position and grasper jumps, workspace x y z, then the learned rows
    (indexed element by element: no array views in the loop)."""
    L2, c = 2 * h + 1, ring.shape[2] - 8  # c: the tool's columns in the ring
    slot, p, old = n % L2, (n - 1) % L2, (n - h) % L2
    nan = np.nan
    for a in range(K.shape[0]):
        x, y, z, vx, vy, vz, g = K[a, 0], K[a, 1], K[a, 2], K[a, 12], K[a, 13], K[a, 14], K[a, 18]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        step = dg = acc = nan
        if n >= 1:
            dx, dy, dz = x - ring[p, a, c + 3], y - ring[p, a, c + 4], z - ring[p, a, c + 5]
            step = math.sqrt(dx * dx + dy * dy + dz * dz)
            dg = abs(g - ring[p, a, c + 6])
        if n >= h + 1:
            dx, dy, dz = vx - ring[old, a, c], vy - ring[old, a, c + 1], vz - ring[old, a, c + 2]
            acc = math.sqrt(dx * dx + dy * dy + dz * dz) / (t - ring[old, 0, c + 7])
        ring[slot, a, c], ring[slot, a, c + 1], ring[slot, a, c + 2] = vx, vy, vz
        ring[slot, a, c + 3], ring[slot, a, c + 4], ring[slot, a, c + 5] = x, y, z
        ring[slot, a, c + 6] = g
        d0, d1, d2 = x - geo[a, 0], y - geo[a, 1], z - geo[a, 2]
        z0 = geo[a, 3] * d0 + geo[a, 4] * d1 + geo[a, 5] * d2
        z1 = geo[a, 6] * d0 + geo[a, 7] * d1 + geo[a, 8] * d2
        z2 = geo[a, 9] * d0 + geo[a, 10] * d1 + geo[a, 11] * d2
        region = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
        # tool speed, jump position, jump grasper, workspace x y z, then the learned rows
        V[a, k0], V[a, k0 + 1], V[a, k0 + 2] = speed, step, dg
        V[a, k0 + 3], V[a, k0 + 4], V[a, k0 + 5] = x, y, z
        V[a, k0 + 6], V[a, k0 + 7], V[a, k0 + 8] = g, speed, acc
        V[a, k0 + 9], V[a, k0 + 10], V[a, k0 + 11] = step, dg, region


@njit(cache=True, error_model="numpy")
def envelope_run(t, K, Q, J, joints, gidx, ring, count, cols, check, region, V, viol):  # noqa: PLR0913
    """A whole recording: K [N, A, 19], Q [N, A, nq], J [N, A], gidx [N] -> V [N, A, B],
    viol [N, A * B]. Returns (-1, 0), or (the first sample that failed, its code)."""
    for i in range(t.shape[0]):
        code = envelope_step(
            t[i],
            K[i],
            Q[i],
            J[i],
            joints,
            gidx[i],
            ring,
            count,
            cols,
            check,
            region,
            V[i],
            viol[i],
        )
        if code < 0:
            return i, code
    return -1, 0
